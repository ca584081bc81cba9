"""Shared fixtures of the results tests: real run logs to export and report."""

from __future__ import annotations

import shutil

import pytest
from typer.testing import CliRunner

from rig.cli import app


def _run(out, duration: float) -> None:
    r = CliRunner().invoke(
        app,
        ["run", "--backend", "sim", "--mode", "lockstep", "--duration", str(duration),
         "--no-telemetry", "--quiet", "--no-figures", "--out", str(out)],
    )  # fmt: skip
    assert r.exit_code == 0, r.output


@pytest.fixture(scope="session")
def mix(tmp_path_factory):
    """``mix/`` holds a 1 s run (run.mcap, 250 cycles) and a 0.3 s run's log as
    ``realtime_run.mcap`` (75 cycles)."""
    base = tmp_path_factory.mktemp("mix")
    _run(base / "mix", 1.0)
    _run(base / "short", 0.3)
    shutil.copy(base / "short" / "run.mcap", base / "mix" / "realtime_run.mcap")
    return base / "mix"
