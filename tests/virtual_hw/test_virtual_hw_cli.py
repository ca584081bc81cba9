"""The virtual-hw command line (and its `rig virtual-hw` alias), run as a process with pipes the
way a script or CI runs it: the same library and option names as `rig`, plain help with units,
short usage errors, --version and shell completion (drivers.host.cli)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.host.cli import DEFAULT_SEED, version_text
from virtual_hw.cli import parse_args
from virtual_hw.options import Options
from virtual_hw.process import _parse_option

BIN = Path(sys.executable).parent
VHW = str(BIN / "virtual-hw")
#: the type labels Typer prints when an option has no metavar, e.g. "--seed <int>"
TYPE_LABEL = re.compile(r"<(bool|str|int|float|path|list\[[^>]*\]|[a-z]+\|[a-z|]+)>")


def run(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``virtual-hw ARGV`` with stdout and stderr piped (not terminals)."""
    return subprocess.run(
        [VHW, *argv], capture_output=True, text=True, timeout=60, env=env, stdin=subprocess.DEVNULL
    )


def test_options_and_their_defaults_are_rigs():
    from rig.run.experiment import ExperimentConfig

    a = parse_args([])
    assert (a.transport, a.mode, a.endpoint) == ("can", "realtime", "tcp/127.0.0.1:7448")
    # the seed of a virtual rig nobody gave one is rig's: [run] seed (was 0 here, 1 in rig)
    assert a.seed == DEFAULT_SEED == ExperimentConfig().run.seed
    a = parse_args(
        ["--transport", "zenoh", "--mode", "lockstep", "--watchdog-ms", "20", "--rig-id", "r2",
         "--virtual-config", "x.toml", "--zenoh-connect", "tcp/127.0.0.1:9", "--cpus", "0,1"]
    )  # fmt: skip
    assert (a.transport, a.mode, a.watchdog_ms, a.rig_id) == ("zenoh", "lockstep", 20.0, "r2")
    assert (a.virtual_config, a.zenoh_connect, a.cpus) == ("x.toml", ("tcp/127.0.0.1:9",), (0, 1))
    assert _parse_option("port=43117") == ("port", 43117)
    assert _parse_option("fd=false") == ("fd", False)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        _parse_option("nonsense")


def test_the_command_line_rig_builds_is_the_one_virtual_hw_reads(tmp_path):
    """rig run / rig calibrate / the TUI start the rig with virtual_hw_args: every option they
    pass means to virtual-hw what they meant by it."""
    from rig.connection.virtual_rig import virtual_hw_args

    key = tmp_path / "k"
    cmd = virtual_hw_args(
        mode="lockstep", seed=7, watchdog_ms=80.0, transport="can", can_channel="239.1.2.3",
        can_port=43117, rig_id="r9", config="off.toml", rt_priority=40, cpus=[1],
        auth_key=key, extra=["--lease-timeout-s", "0.8"],
    )  # fmt: skip
    assert cmd[1:3] == ["-m", "virtual_hw"]
    a = parse_args(cmd[3:])
    assert a == Options(
        transport="can", can_channel="239.1.2.3", can_port=43117, mode="lockstep", seed=7,
        virtual_config="off.toml", watchdog_ms=80.0, rig_id="r9", auth_key=str(key),
        lease_timeout_s=0.8, rt_priority=40, cpus=(1,),
    )  # fmt: skip
    z = parse_args(
        virtual_hw_args(
            mode="realtime", seed=1, watchdog_ms=50.0, transport="zenoh",
            endpoint="tcp/127.0.0.1:7999",
        )[3:]
    )  # fmt: skip
    assert (z.transport, z.endpoint) == ("zenoh", "tcp/127.0.0.1:7999")


def test_help_is_plain_whole_lines_with_units_and_named_values():
    r = run("--help")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert out.startswith("Usage: virtual-hw [OPTIONS]")
    for opt in ("--transport [can|zenoh]", "--can-interface NAME", "--can-channel CHANNEL",
                "--can-port PORT", "--endpoint ENDPOINT", "--zenoh-connect ENDPOINT",
                "--mode [realtime|lockstep]", "--seed N", "--virtual-config FILE",
                "--watchdog-ms MS", "--rig-id ID", "--auth-key FILE", "--lease-timeout-s S",
                "--zenoh-tls-ca FILE", "--zenoh-allow-loop NODE", "--zenoh-mtls / --no-zenoh-mtls",
                "--version", "--install-completion", "--show-completion"):  # fmt: skip
        assert opt in out, opt
    assert not TYPE_LABEL.search(out), TYPE_LABEL.search(out)
    # argparse's "(default: None)" after our own "(default 50)" is gone; defaults said once
    assert "(default: None)" not in out and "default: None" not in out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.strip().startswith("--")}
    assert "[default: 1]" in lines["--seed"]
    # units as written (Rich markup would eat "[ms]"), and one sentence is one line in a pipe
    assert (
        "Watchdog timeout [ms] (over the config's watchdog.timeout_ms, 50 by default)."
        in (lines["--watchdog-ms"])
    )
    assert (
        "silence [s], and the outputs go to 0 V (over the config's lease.timeout_s, 0.5 by "
        in (lines["--lease-timeout-s"])
    )
    # the hidden old spellings are not offered
    assert "--config " not in out.replace("--zenoh-config", "").replace("--can-config", "")
    assert "  --connect" not in out


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--seed", "x"], "'--seed'"),
        (["--mode", "fast"], "'--mode'"),
        (["--transport", "serial"], "'--transport'"),
        (["--can-port", "70000"], "'--can-port'"),
        (["--cpus", "a,b"], "'--cpus'"),
        (["--can-option", "nonsense"], "'--can-option'"),
        (["--no-such-option"], "--no-such-option"),
    ],
)
def test_a_bad_value_is_a_short_usage_error(argv, named):
    """Exit 2 and three lines naming the option (argparse printed a 16-line usage dump). In
    this process (the same application; a process costs ~1 s); the first case as a process."""
    from typer.testing import CliRunner

    from virtual_hw.cli import app

    r = run(*argv) if argv == ["--seed", "x"] else None
    res = CliRunner().invoke(app, argv, prog_name="virtual-hw")
    assert res.exit_code == 2, res.stderr
    if r is not None:
        assert (r.returncode, r.stderr, r.stdout) == (2, res.stderr, "")
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) <= 3, r.stderr
    assert lines[0] == "Usage: virtual-hw [OPTIONS]"
    assert lines[-1].startswith("Error:") and named in lines[-1], res.stderr
    assert "Traceback" not in res.stderr and res.stdout == ""


@pytest.mark.parametrize(
    ("old", "new"),
    [
        (["--config", "rig.toml"], "--virtual-config"),
        (["--connect", "tcp/1.2.3.4:7447"], "--zenoh-connect"),
    ],
)
def test_the_old_spellings_are_refused_naming_the_new_one(old, new):
    r = run(*old)
    assert r.returncode == 2
    assert f"renamed: use {new}" in r.stderr, r.stderr


def test_a_udp_multicast_channel_that_is_no_group_is_refused_as_rig_run_refuses_it():
    """The same check and words as ``rig run --can-channel``, before the bus is opened (python-
    can said only "could not create or configure socket", then warned of an unclosed bus)."""
    r = run("--transport", "can", "--can-channel", "1.2.3.4")
    assert r.returncode == 2, r.stderr
    assert "cannot open the can bus: can_channel = '1.2.3.4' is not a multicast group" in r.stderr
    assert "not properly shut down" not in r.stderr and "Traceback" not in r.stderr


def test_version_and_the_rig_alias():
    r = run("--version")
    assert (r.returncode, r.stdout.strip()) == (0, version_text("virtual-hw"))
    assert re.fullmatch(r"virtual-hw \d+\.\d+\S* \(compliant-rig\)", r.stdout.strip())
    alias = subprocess.run(
        [str(BIN / "rig"), "virtual-hw", "--help"], capture_output=True, text=True, timeout=60
    )
    assert alias.returncode == 0
    assert alias.stdout.startswith("Usage: virtual-hw [OPTIONS]")
    probe = "import sys, rig.cli; print('virtual_hw' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False"


def test_shell_completion_completes_options_and_their_values():
    """What the installed bash completion asks the command (``--show-completion`` prints the
    script that does this)."""
    env = {**os.environ, "_VIRTUAL_HW_COMPLETE": "complete_bash"}
    r = run(env={**env, "COMP_WORDS": "virtual-hw --virt", "COMP_CWORD": "1"})
    assert r.stdout.split() == ["--virtual-config"], r.stderr
    r = run(env={**env, "COMP_WORDS": "virtual-hw --mode ", "COMP_CWORD": "2"})
    assert r.stdout.split() == ["realtime", "lockstep"], r.stderr


@pytest.mark.slow
def test_rig_run_starts_virtual_hw_with_its_virtual_config(tmp_path):
    """rig run --virtual-config FILE starts the virtual-hw process with that file (rig's command
    line for it, --virtual-config now), in lockstep over udp_multicast, and stops it."""
    from loop_fakes import RigRun, read_json

    toml = Path(__file__).parents[2] / "virtual_hw" / "rig_off_nominal.toml"
    out = tmp_path / "run"
    run = RigRun(
        ["--mode", "lockstep", "--duration", "0.2", "--virtual-config", str(toml),
         "--no-telemetry", "--no-figures", "--quiet", "--out", str(out)]
    )  # fmt: skip
    try:
        code = run.wait(180)
    finally:
        run.stop()
    assert code == 0, run.text()
    log = (out / "virtual_hw.log").read_text()
    assert f"configuration: {toml}" in log, log
    assert "mode lockstep" in log and "seed 1" in log and "stopped cleanly" in log, log
    assert read_json(out / "metrics.json")["stop_reason"] == "end"


def test_a_bus_without_a_channel_or_port_is_named_where_it_serves(monkeypatch):
    """``virtual-hw`` with no --can-channel/--can-port served on python-can's defaults and said
    "channel None port None", so nobody could connect to it. It fills in python-can's IPv4
    group and port and names them; a given channel keeps the default port."""
    from can.interfaces.udp_multicast import UdpMulticastBus

    from virtual_hw.process import open_bus

    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    for given, group in ((Options(), UdpMulticastBus.DEFAULT_GROUP_IPv4),
                         (Options(can_channel="239.74.163.9"), "239.74.163.9")):  # fmt: skip
        bus = open_bus(given, "virtual")
        try:
            assert bus.channel_info == f"udp_multicast channel {group} port 43113"
        finally:
            bus.shutdown()
