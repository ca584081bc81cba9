"""``rig simulate SCENARIO``: run a thesis reproduction from its TOML defaults plus overrides."""

from __future__ import annotations

import importlib
import json
from importlib import resources
from pathlib import Path
from typing import Annotated

import typer

from drivers.host.cli import out_dir_option
from rig.thesis import SCENARIOS


def _default_config_path(module) -> Path:
    return Path(str(resources.files("rig") / "scenarios" / module.DEFAULT_CONFIG))


def simulate(
    scenario: Annotated[
        str, typer.Argument(metavar="SCENARIO", help=f"One of: {', '.join(SCENARIOS)}.")
    ],
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            metavar="FILE",
            help="TOML file replacing the defaults (rig/scenarios/SCENARIO.toml).",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Override one parameter (repeatable), e.g. lambda=20.",
        ),
    ] = None,
    stage: Annotated[
        int | None,
        typer.Option(
            "--stage",
            metavar="[1|2|3]",
            help="ch3 only: Section 3.1, 3.2 or 3.3 (default: the config's stage, 3 in "
            "rig/scenarios/ch3.toml).",
        ),
    ] = None,
    out: out_dir_option("Output directory (default out/SCENARIO).") = None,
) -> None:
    """Reproduce a result of the thesis: appB (Appendix B), ch3 (Chapter 3), ch4 (Section 4.3).

    Writes metrics.json, the resolved config.toml and the figures to --out and prints a summary;
    a progress bar with its ETA (the simulation, then each figure) goes to stderr. An earlier
    simulation's files there are replaced (a simulation is remade from its config.toml); a
    directory holding a recorded run (run.mcap) is refused, exit status 2.
    """
    from rich.markup import escape

    from drivers.host.cli import ProgressBar, stderr_console
    from rig.config import ConfigError, apply_overrides, dump_toml, read_toml, validate
    from rig.errors import RunDirectoryError
    from rig.run.run_dir import make_out_dir

    console = stderr_console()
    if scenario not in SCENARIOS:
        console.print(
            f"[red]config error:[/] unknown scenario '{scenario}'; choose one of "
            f"{', '.join(SCENARIOS)}"
        )
        raise typer.Exit(2)
    module = importlib.import_module(SCENARIOS[scenario])
    overrides = list(set_ or [])
    if stage is not None:
        if "stage" not in module.Config.model_fields:
            console.print(
                f"[red]config error:[/] --stage is for ch3 only (Sections 3.1-3.3), not {scenario}"
            )
            raise typer.Exit(2)
        overrides.append(f"stage={stage}")
    try:
        path = config if config is not None else _default_config_path(module)
        data = read_toml(path)
        cfg = validate(module.Config, apply_overrides(module.Config, data, overrides))
    except ConfigError as err:
        console.print(f"[red]config error:[/] {err}")
        raise typer.Exit(2) from None
    out_dir = (
        out
        if out is not None
        else Path("out") / (scenario if stage is None else f"{scenario}-stage{stage}")
    )
    if out_dir.exists() and not out_dir.is_dir():
        console.print(f"[red]config error:[/] --out {out_dir} exists and is not a directory")
        raise typer.Exit(2)
    if (out_dir / "run.mcap").exists():
        console.print(
            f"[red]config error:[/] --out {out_dir} holds a recorded run (run.mcap): a "
            "simulation never writes over a run's config.toml, metrics.json and figures; choose "
            "another directory"
        )
        raise typer.Exit(2)
    try:
        make_out_dir(out_dir)
    except RunDirectoryError as err:
        console.print(
            f"[red]config error:[/] --out {escape(str(out_dir))}: {escape(str(err))}",
            highlight=False,
        )
        raise typer.Exit(2) from None
    if (out_dir / "metrics.json").exists():  # an earlier simulation: none of its figures stays
        for old in out_dir.glob("fig*.png"):
            old.unlink(missing_ok=True)
    try:
        (out_dir / "config.toml").write_text(dump_toml(cfg))
        with ProgressBar(scenario, total=1.0, console=console, transient=True) as bar:

            def report(fraction: float, description: str = scenario) -> None:
                bar.update(fraction, description=description)

            metrics = module.run(cfg, out_dir, report)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    except OSError as exc:  # a full disk, a directory made read-only meanwhile
        what = exc.filename or out_dir
        console.print(
            f"[red]simulation failed:[/] cannot write {escape(str(what))}: "
            f"{escape(exc.strerror or str(exc))}",
            highlight=False,
        )
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        console.print(
            f"simulation interrupted: {escape(str(out_dir))} is incomplete", highlight=False
        )
        raise typer.Exit(130) from None
    typer.echo(module.summary(metrics))
    typer.echo(f"wrote {out_dir}/metrics.json and figures")


def register(app: typer.Typer) -> None:
    """Add ``simulate`` to the ``rig`` application."""
    app.command("simulate")(simulate)
