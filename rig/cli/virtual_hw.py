"""``rig virtual-hw ...``: an alias of the ``virtual-hw`` command.

It replaces this process with ``python -m virtual_hw`` and the same arguments (``os.execv``), so
``rig`` never imports ``virtual_hw`` and signals (SIGTERM, Ctrl-C) reach the virtual rig directly.
``rig virtual-hw --help`` shows the virtual rig's own help.
"""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command(
        "virtual-hw",
        context_settings={
            "allow_extra_args": True,
            "ignore_unknown_options": True,
            "help_option_names": [],
        },
        add_help_option=False,
    )
    def virtual_hw(ctx: typer.Context) -> None:
        """Run the virtual rig process (same options as `virtual-hw`; try `--help`)."""
        import os
        import sys

        os.execv(sys.executable, [sys.executable, "-m", "virtual_hw", *ctx.args])
