"""The ``rig`` command: one Typer application, each sub-command registered by its own module.

Each module in :data:`COMMAND_MODULES` exposes ``register(app: typer.Typer) -> None`` and keeps its
heavy imports (Pinocchio, Zenoh, textual, matplotlib) inside the command functions, so that
``rig --help`` stays fast.
"""

from __future__ import annotations

import importlib

import typer

COMMAND_MODULES: list[str] = [
    "rig.cli.simulate",
    "calibration.cli",
    "rig.cli.tui",
    "rig.cli.run",
    "rig.cli.virtual_hw",
    "rig.cli.sweep",
]

app = typer.Typer(
    name="rig",
    help="Compliant-motion HIL rig: Lanzon's adaptive sliding-mode force/trajectory controller.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Compliant-motion HIL rig: Lanzon's adaptive sliding-mode force/trajectory controller."""


for _module in COMMAND_MODULES:
    importlib.import_module(_module).register(app)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
