"""Process plumbing every rig process shares (the loop, the virtual rig, calibration, the TUI):
free loopback ports, real-time settings, stop signals taken by a sigwait thread, child processes,
and the command-line conventions of ``rig`` and ``virtual-hw`` (``cli``: Typer settings, version,
progress bars, the defaults both command lines share), and what the compiled numba kernels share
(``kernels``: compile once with a notice, their source run interpreted)."""
