"""Process plumbing every rig process shares (the loop, the virtual rig, calibration, the TUI):
free loopback ports, real-time settings, stop signals taken by a sigwait thread, child processes."""
