"""The virtual-hw command line (and its `rig virtual-hw` alias)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from virtual_hw.cli import _parse_option, build_parser

BIN = Path(sys.executable).parent


def test_parser_defaults_and_options():
    a = build_parser().parse_args([])
    assert (a.transport, a.mode, a.seed, a.endpoint) == ("can", "realtime", 0, "tcp/127.0.0.1:7447")
    a = build_parser().parse_args(
        ["--transport", "zenoh", "--mode", "lockstep", "--watchdog-ms", "20", "--rig-id", "r2"]
    )
    assert (a.transport, a.mode, a.watchdog_ms, a.rig_id) == ("zenoh", "lockstep", 20.0, "r2")
    assert _parse_option("port=43117") == ("port", 43117)
    assert _parse_option("fd=false") == ("fd", False)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        _parse_option("nonsense")


def test_help_explains_every_option():
    out = subprocess.run(
        [str(BIN / "virtual-hw"), "--help"], capture_output=True, text=True, timeout=60
    ).stdout
    for opt in (
        "--transport",
        "--can-interface",
        "--can-channel",
        "--can-port",
        "--endpoint",
        "--mode",
        "--seed",
        "--config",
        "--watchdog-ms",
        "--rig-id",
    ):
        assert opt in out


def test_rig_alias_execs_virtual_hw_without_importing_it():
    out = subprocess.run(
        [str(BIN / "rig"), "virtual-hw", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0
    assert "usage: virtual-hw" in out.stdout
    probe = "import sys, rig.cli; print('virtual_hw' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False"
