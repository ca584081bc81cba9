"""The ``rig`` command: one Typer application, each sub-command registered by its own module.

Each module in :data:`COMMAND_MODULES` exposes ``register(app: typer.Typer) -> None`` and keeps its
heavy imports (Pinocchio, Zenoh, textual, matplotlib) inside the command functions, so that
``rig --help`` stays fast. The application follows the conventions ``virtual-hw`` shares
(:mod:`drivers.host.cli`): plain help with units as written and named metavars, ``--version``,
shell completion (``rig --install-completion``), usage errors of three lines with exit status 2,
no wrapping when the output is not a terminal, progress bars with an ETA on stderr.
"""

from __future__ import annotations

import importlib

from drivers.host.cli import typer_app, version_option

COMMAND_MODULES: list[str] = [
    "rig.cli.simulate",
    "calibration.cli",
    "rig.cli.tui",
    "rig.cli.run",
    "rig.cli.virtual_hw",
    "rig.cli.sweep",
]

app = typer_app(
    "rig",
    help="Compliant-motion HIL rig: Lanzon's adaptive sliding-mode force/trajectory controller."
    "\n\nEvery command explains its options with --help (or -h); units are SI, in square "
    "brackets.",
    no_args_is_help=True,
)


#: ``rig --version``
Version = version_option("rig")


@app.callback()
def _root(version: Version = False) -> None:
    """Compliant-motion HIL rig (the help text is the application's ``help``)."""


for _module in COMMAND_MODULES:
    importlib.import_module(_module).register(app)


def main() -> None:
    """Console-script entry point: output that survives a reader going away
    (:func:`drivers.host.cli.survive_closed_pipes`); its exit skips the final collection over
    the heap (:func:`drivers.host.processes.skip_exit_collection`)."""
    from drivers.host.cli import survive_closed_pipes
    from drivers.host.processes import skip_exit_collection

    survive_closed_pipes()  # `rig run | head`: the run goes on, its report is written
    try:
        app(prog_name="rig")
    finally:
        skip_exit_collection()


if __name__ == "__main__":
    main()
