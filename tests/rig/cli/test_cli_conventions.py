"""``rig``'s command-line conventions (drivers.host.cli), checked as a user meets them: the command
run as a process with its output piped. Help names values and shows units, a bad value is a
short usage error, ``--version`` and shell completion work, piped messages are not wrapped, and
the options ``rig`` shares with ``virtual-hw`` agree."""

from __future__ import annotations

import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from drivers.host.cli import DEFAULT_SEED, version_text

BIN = Path(sys.executable).parent
RIG = str(BIN / "rig")
COMMANDS = ["simulate", "calibrate", "tui", "run", "report", "recover", "export", "bench", "sweep"]
#: the type labels Typer prints for a value without a metavar ("--rate <float>", "<path>")
TYPE_LABEL = re.compile(r"<(bool|str|int|float|path|list\[[^>]*\]|[a-z]+\|[a-z|]+)>")


def rig(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``rig ARGV`` with stdout and stderr piped (not terminals)."""
    return subprocess.run(
        [RIG, *argv], capture_output=True, text=True, timeout=120, env=env, stdin=subprocess.DEVNULL
    )


def test_version():
    r = rig("--version")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == version_text("rig")
    assert re.fullmatch(r"rig \d+\.\d+\S* \(compliant-rig\)", r.stdout.strip())


def test_shell_completion_is_installed_and_completes():
    """``--install-completion``/``--show-completion`` are offered; the completion protocol the
    installed script uses (bash) completes commands, options and a command's values."""
    assert "--install-completion" in rig("--help").stdout
    env = {**os.environ, "_RIG_COMPLETE": "complete_bash"}
    r = rig(env={**env, "COMP_WORDS": "rig cal", "COMP_CWORD": "1"})
    assert r.stdout.split() == ["calibrate"], r.stderr
    r = rig(env={**env, "COMP_WORDS": "rig run --virtual-c", "COMP_CWORD": "2"})
    assert r.stdout.split() == ["--virtual-config"], r.stderr


def test_units_in_brackets_are_shown_and_piped_help_keeps_whole_lines():
    out = rig("run", "--help").stdout
    # Rich markup used to swallow "[s]" and "[Hz]"
    assert "Run length [s] (default 25)." in out and "Loop rate [Hz] (default 250)." in out
    # a paragraph of the docstring is one line in a pipe (it was cut mid-sentence at 80 columns)
    assert (
        "By default: 25 s at 250 Hz in real time against a virtual rig that this command starts "
        "as its own process over CAN (python-can udp_multicast) and stops afterwards." in out
    )
    bench = rig("bench", "--help").stdout
    assert "--duration S " in bench and "Length of each point [s]." in bench


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["run", "--rate", "x"], "'--rate'"),
        (["run", "--seed", "1.5"], "'--seed'"),
        (["calibrate", "--rate", "fast"], "'--rate'"),
        (["simulate"], "'SCENARIO'"),
        (["run", "--no-such-option"], "--no-such-option"),
        (["bench", "--rates", "a,b"], "'--rates'"),
        (["bench", "--rates", "0"], "'--rates'"),  # doubled for ever, silently
        (["bench", "--transports", "zneoh"], "'--transports'"),  # was measured as udp_multicast
        (["bench", "--duration", "0"], "'--duration'"),  # was a traceback
        (["bench", "--max-rate", "-1"], "'--max-rate'"),
        (["bench", "-o", "/no/such/dir/b.json"], "'--out'"),  # was a traceback at the end
    ],
)
def test_a_bad_value_is_a_three_line_usage_error(argv, named):
    """Exit 2; usage, a hint and the error naming the option (not a Rich box or a dump). In
    this process (the same application); the first case also as a process with pipes."""
    from typer.testing import CliRunner

    from rig.cli import app

    res = CliRunner().invoke(app, argv, prog_name="rig")
    assert res.exit_code == 2, res.stderr
    if argv == ["run", "--rate", "x"]:
        r = rig(*argv)
        assert (r.returncode, r.stderr, r.stdout) == (2, res.stderr, "")
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 3, res.stderr
    assert lines[0].startswith(f"Usage: rig {argv[0]} ")
    assert lines[-1].startswith("Error:") and named in lines[-1], res.stderr
    assert "╭" not in res.stderr and "Traceback" not in res.stderr


def test_a_piped_error_message_is_one_line(tmp_path):
    """rig run's messages on stderr are not wrapped at 80 columns when stderr is a pipe."""
    r = rig("run", "--set", "rho=60", "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    [line] = [ln for ln in r.stderr.splitlines() if "config error" in ln]
    assert len(line) > 80 and "rho" in line and "2*lambda" in line, r.stderr
    assert not (tmp_path / "x").exists()


def test_the_seed_of_a_virtual_rig_is_the_same_everywhere():
    """rig run ([run] seed), rig calibrate, rig tui and virtual-hw start a virtual rig with the
    same seed when none is given (virtual-hw's was 0, rig's 1)."""
    from calibration.cli import calibrate_cmd
    from calibration.session import RigConnection
    from rig.cli.tui import tui_cmd
    from rig.run.experiment import ExperimentConfig
    from virtual_hw.cli import parse_args

    defaults = {
        "rig run": ExperimentConfig().run.seed,
        # rig calibrate, rig tui: not given (None), their RigConnection's (a seed given with
        # --connect is refused)
        "rig calibrate": inspect.signature(calibrate_cmd).parameters["seed"].default
        or RigConnection().seed,
        "rig tui": inspect.signature(tui_cmd).parameters["seed"].default or RigConnection().seed,
        "virtual-hw": parse_args([]).seed,
    }
    assert set(defaults.values()) == {DEFAULT_SEED}, defaults
    help_line = [ln for ln in subprocess.run(
        [str(BIN / "virtual-hw"), "--help"], capture_output=True, text=True, timeout=60
    ).stdout.splitlines() if ln.strip().startswith("--seed")]  # fmt: skip
    assert help_line and f"[default: {DEFAULT_SEED}]" in help_line[0]


def test_a_negative_seed_is_refused_up_front():
    """numpy's SeedSequence takes integers >= 0: rig run and virtual-hw refuse another seed as a
    usage error (exit 2) naming it, before any process starts."""
    for cmd, says in (
        ([str(BIN / "rig"), "run", "--seed", "-1", "-q"], "run.seed = -1"),
        ([str(BIN / "virtual-hw"), "--seed", "-1"], "-1 is not a seed"),
    ):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        assert says in r.stdout + r.stderr and "Traceback" not in r.stderr
    from virtual_hw.rig import VirtualRig

    with pytest.raises(ValueError, match="seed = -1 must be an integer >= 0"):
        VirtualRig(seed=-1)


def test_every_command_names_every_value_in_its_help():
    """In-process over the whole application (a command added later is covered too): every
    help starts with its usage, no option or argument falls back to a type label (Typer's
    "<float>", "<path>"), no "(default: None)"."""
    from rig.cli import app

    root = typer.main.get_command(app)
    ctx = typer.Context(root, info_name="rig")
    assert set(COMMANDS) <= set(root.commands)  # type: ignore[attr-defined]
    bare = {}
    for name, command in root.commands.items():  # type: ignore[attr-defined]
        text = command.get_help(typer.Context(command, info_name=name, parent=ctx))
        assert text.startswith(f"Usage: rig {name} [OPTIONS]"), text
        assert "(default: None)" not in text, name
        found = TYPE_LABEL.findall(text)
        if found:
            bare[name] = found
    assert not bare, bare


def test_simulate_never_writes_into_a_recorded_run(tmp_path):
    """``rig simulate -o DIR`` where DIR holds a run (run.mcap) is refused before anything is
    written: the run's config.toml and metrics.json stay as they were."""
    from typer.testing import CliRunner

    from rig.cli import app

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    for name, text in (("run.mcap", "log"), ("config.toml", "cfg"), ("metrics.json", "{}")):
        (run_dir / name).write_text(text)
    r = CliRunner().invoke(app, ["simulate", "appB", "-o", str(run_dir)])
    assert r.exit_code == 2
    assert "holds a recorded run" in r.output
    assert (run_dir / "config.toml").read_text() == "cfg"
    assert (run_dir / "metrics.json").read_text() == "{}"
    assert sorted(p.name for p in run_dir.iterdir()) == ["config.toml", "metrics.json", "run.mcap"]


def test_a_second_simulation_leaves_none_of_the_first_ones_figures(tmp_path):
    """The README: a second simulation into the same directory replaces the first's files; a
    figure only the first drew (ch3 stage 1's fig3_11.png under stage 3's metrics) stayed."""
    from typer.testing import CliRunner

    from rig.cli import app

    out = tmp_path / "sim"
    out.mkdir()
    (out / "metrics.json").write_text("{}")  # an earlier simulation's
    (out / "fig3_11.png").write_bytes(b"stage 1")
    (out / "notes.txt").write_text("mine")
    r = CliRunner().invoke(app, ["simulate", "appB", "-o", str(out)])
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in out.iterdir())
    assert "fig3_11.png" not in names and "notes.txt" in names
    assert [n for n in names if n.endswith(".png")] == [
        "fig_B1_cost_vs_zeta.png",
        "fig_B2_wn_vs_zeta.png",
    ]


def test_a_stop_message_is_printed_as_text_not_console_markup(tmp_path):
    """A message holding brackets ("u = [nan, -4.2]") is printed whole: it used to be read as a
    Rich markup tag and dropped ("u = ; nothing is sent")."""
    out = tmp_path / "run"
    r = rig("run", "--backend", "sim", "--mode", "lockstep", "--duration", "1", "--no-figures",
            "--set", "nan_at_s=0.3", "--set", "nan_in=u", "--out", str(out))  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    said = r.stdout + r.stderr
    assert re.search(r"stopped \(non_finite\): non-finite controller output u = \[nan, ", said)


def test_a_refused_key_or_value_is_one_short_line(tmp_path):
    """A typo names the keys it is close to (not all ~90 of them), and a section's check names
    its own key without printing the whole section's table."""
    out = str(tmp_path / "x")
    r = rig("run", "--set", "lamda=20", "--out", out)
    assert r.returncode == 2
    assert "unknown key 'lamda' (did you mean lambda?)" in r.stderr and len(r.stderr) < 200
    r = rig("run", "--can-port", "70000", "--out", out)
    assert r.returncode == 2
    assert "backend.can_port = 70000 must be a port" in r.stderr and "{" not in r.stderr
    assert not (tmp_path / "x").exists()
    # a bus option python-can would drop silently (a Zenoh run "with TLS" without it)
    cfg = tmp_path / "tls.toml"
    cfg.write_text('[backend]\ntransport = "zenoh"\n[backend.options]\ntls_certt = "c.pem"\n')
    r = rig("run", "--config", str(cfg), "--out", out)
    assert r.returncode == 2
    assert r.stderr.strip() == (  # the file named: its own value, whatever the options say
        f"config error: {cfg}: backend.options.tls_certt is not an option of the zenoh bus; "
        "did you mean 'tls_cert'?"
    )
    assert not (tmp_path / "x").exists()


def test_real_time_asked_of_the_in_process_rig_is_refused_not_run_lockstep(tmp_path):
    """--backend sim --mode realtime ran lockstep without a word; asked outright (an option,
    --set), it is refused with the ways to have either; not asked, sim runs lockstep."""
    for asked in (["--mode", "realtime"], ["--set", "run.mode=realtime"]):
        r = rig("run", "--backend", "sim", *asked, "--out", str(tmp_path / "x"))
        assert r.returncode == 2, r.stdout + r.stderr
        said = r.stderr.strip()
        assert said.startswith("config error: run.mode = 'realtime' with backend.name = 'sim'")
        assert "--mode lockstep" in said and "timing.pacing=realtime" in said
        assert not (tmp_path / "x").exists()


def test_a_sim_runs_resolved_config_says_lockstep_and_runs_again(tmp_path):
    """--backend sim without --mode ran lockstep, but its resolved config said mode =
    'realtime', so ``rig run --config <its config.toml>`` was refused. The resolved config
    says what runs; run again from it, the run is the same."""
    from rig.config import dump_toml
    from rig.run.experiment import resolve_config

    cfg = resolve_config(backend="sim", duration=1.0)
    assert cfg.run.mode == "lockstep"
    again = tmp_path / "config.toml"
    again.write_text(dump_toml(cfg))
    assert resolve_config(again) == cfg
    # the paced in-process rig (rig bench's sim points) keeps the mode it was given
    assert resolve_config(backend="sim", sets=["timing.pacing=realtime"]).run.mode == "realtime"


def test_tui_without_a_terminal_says_so_instead_of_waiting():
    """Piped (CI, a script, ``rig tui < /dev/null``) it drew its screen and waited until
    killed; now one line and exit 2, once its options have been checked as usual."""
    r = rig("tui")
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip() == "rig tui needs a terminal (its stdin and stdout are not one)"
    assert r.stdout == ""


def test_tui_refuses_where_it_could_not_save_before_any_work(tmp_path):
    """Calibrate > Save wrote to --cal-out only at the end of a calibration, and a run made its
    directory under --runs-dir only as it started: a path that cannot be written was found
    after the work. Now one line and exit 2 at once (before the terminal check)."""
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    cases = [
        (["--runs-dir", str(a_file / "runs")], f"--runs-dir: cannot make {a_file / 'runs'}: "),
        (["--cal-out", str(tmp_path)], f"--cal-out: cannot write {tmp_path}: it is a directory"),
        (["--cal-out", str(a_file / "sub" / "cal.toml")], f"--cal-out: cannot make {a_file}"),
    ]
    for args, said in cases:
        r = rig("tui", *args)
        assert r.returncode == 2, r.stdout + r.stderr
        assert r.stderr.strip().startswith(f"config error: {said}"), r.stderr
    # a directory still to be made is fine: the terminal check is what refuses here
    r = rig(
        "tui", "--cal-out", str(tmp_path / "new" / "cal.toml"), "--runs-dir", str(tmp_path / "r")
    )
    assert r.stderr.strip() == "rig tui needs a terminal (its stdin and stdout are not one)"


@pytest.mark.parametrize(
    "setting, said",
    [
        (
            "trajectory.amp=5.0",
            "trajectory: its start x_r(0) = (-5, -15) m is out of the arm's reach "
            "(virtual_rig.start_at_reference puts the arm there)",
        ),
        (
            "F_d=-3000",
            "controller.F_d = -3000 N is not inside safety.force_max_N = 40 N: the run would "
            "stop on the force limit at contact (F_d is in newtons)",
        ),
        (
            "rate_hz=20000",
            "run.rate_hz = 20000 Hz: its period (50 us) is shorter than the virtual rig's "
            "integration step (100 us, [plant] step_s): its clock would not move between samples",
        ),
        (
            "safety.force_max_N=100",
            "safety.force_max_N = 100 N: the strain gauge (F1) reads -90 .. 89.96 N between the "
            "AD rails, so a reading at a rail would not trip it (scaling: Appendix D's nominal "
            "scaling): a limit must lie inside what its sensor can read",
        ),
        (
            "run.duration_s=0.001",
            "run.duration_s = 0.001 s is shorter than one period (4 ms at 250 Hz): the run would "
            "have no cycle",
        ),
        (
            "wall.stiffness=1e4",
            "unknown key 'wall.stiffness': [wall] is a section of the virtual rig's TOML, not of "
            "the experiment: put it in a TOML given as --virtual-config (virtual_hw/"
            "rig_default.toml lists every key), or vary it in a study (rig sweep)",
        ),
    ],
    ids=[
        "start-pose-out-of-reach",
        "F_d-in-millinewtons",
        "faster-than-the-plant-step",
        "force-limit-beyond-the-gauge",
        "shorter-than-a-period",
        "a-virtual-rig-key",
    ],
)
def test_a_run_that_cannot_work_as_set_is_a_config_error(tmp_path, setting, said):
    """One line, exit 2, before a rig process starts or a run directory is made: a start pose
    x_r(0) out of the arm's reach (it was a ValueError, exit 1 once the rig had started); F_d
    given in millinewtons, -3000 for -3 N (it started, drove the arm into the wall and stopped
    on the force limit at contact); a rate beyond the virtual rig's 10 kHz plant (lockstep at
    20 kHz ended "normally" with every other sample missed); a force limit beyond what the gauge
    can read (it never tripped: a reading ends at the rail)."""
    r = rig("run", "--set", setting, "--out", str(tmp_path / "x"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip() == f"config error: {said}"
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "args, said",
    [
        (["--calibration", "/no/cal.toml"], "backend.calibration: calibration file /no/cal.toml"),
        (["--rate", "0"], "run.rate_hz = 0.0"),
        (["--duration", "-1"], "run.duration_s = -1.0"),
        (["--backend", "nosuch"], "backend.name = 'nosuch' is not an installed I/O backend"),
        (["--virtual-config", "/no/v.toml"], "config file /no/v.toml does not exist"),
        (["--rate", "10"], "run.rate_hz = 10 Hz: its period (100 ms) is not shorter than the"),
    ],
    ids=["calibration", "rate", "duration", "backend", "virtual-config", "watchdog"],
)
def test_tui_refuses_what_a_run_would_be_refused_for_before_it_starts(args, said):
    r = rig("tui", *args)
    assert r.returncode == 2, r.stdout + r.stderr
    assert said in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "args, said",
    [
        (["--transport", "zenoh", "--endpoint", "garbage"], "backend.endpoint = 'garbage' is not"),
        (["--transport", "zenoh", "--endpoint", "tcp/127.0.0.1:99999"], "not a zenoh endpoint"),
        (
            ["--transport", "zenoh", "--endpoint", "tcp/127.0.0.1:0"],
            "endpoint: its port 0 is not one of 1..65535",
        ),
        (["--can-interface", "nosuchif"], "'nosuchif' is not a python-can interface"),
        (["--can-channel", "10.0.0.1"], "can_channel = '10.0.0.1' is not a multicast group"),
    ],
    ids=["endpoint-form", "endpoint-port", "endpoint-port-0", "interface", "channel"],
)
def test_a_carrier_that_cannot_work_is_refused_before_a_rig_starts(tmp_path, args, said):
    """Refused as configuration (exit 2, one line), before the virtual rig is started: they
    used to start it, then fail to open the bus (exit 1, zenoh's source paths in the message)."""
    r = rig("run", *args, "--out", str(tmp_path / "x"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert said in r.stderr and "virtual rig started" not in r.stderr + r.stdout
    assert ".rs:" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_virtual_rig_started_from_a_toml_is_the_rig_it_names(tmp_path):
    """``virtual_hw/rig_off_nominal.toml`` names its rig ``off-nominal``: the rig started with
    it is that rig (run.rig_id follows it), so its calibration file is refused on the default
    rig and taken on that one, unless the run names its rig itself; a rig connected to is not
    started from it: the id stays."""
    from rig.run.experiment import resolve_config

    toml = Path(__file__).parents[3] / "virtual_hw" / "rig_off_nominal.toml"
    assert resolve_config(virtual_config=toml).run.rig_id == "off-nominal"
    assert resolve_config().run.rig_id == "virtual"
    named = resolve_config(virtual_config=toml, sets=["run.rig_id=bench-3"])
    assert named.run.rig_id == "bench-3"
    exp = tmp_path / "exp.toml"  # an experiment file's virtual rig, then --connect: not started
    exp.write_text(f"[virtual_rig]\nconfig = {str(toml)!r}\n")
    connected = resolve_config(exp, connect=True, can_channel="239.1.2.3", can_port=40000)
    assert connected.run.rig_id == "virtual"
    bare = tmp_path / "bare.toml"
    bare.write_text("[wall]\nstiffness = 1e4\n")  # names no rig: the default's name
    assert resolve_config(virtual_config=bare).run.rig_id == "virtual"


def test_a_calibration_of_another_rig_is_refused(tmp_path):
    """A calibration file is of the rig it names (``rig_id``): a run on another rig refuses it
    up front (another rig's constants would scale this rig's sensors), naming both ids and the
    two ways on; said to be that rig (``run.rig_id``), it runs."""
    import datetime as dt

    from drivers.calibration_file import default_calibration, save_calibration

    cal = save_calibration(
        default_calibration(rig_id="arm-2", operator="t", date=dt.date(2026, 1, 1)),
        tmp_path / "cal.toml",
    )
    run = ["run", "--backend", "sim", "--mode", "lockstep", "--duration", "0.2", "--no-figures",
           "--calibration", str(cal)]  # fmt: skip
    r = rig(*run, "--out", str(tmp_path / "a"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "is of rig 'arm-2', this run's rig is 'virtual'" in r.stderr
    assert "--set run.rig_id=arm-2" in r.stderr and not (tmp_path / "a").exists()
    r = rig(*run, "--set", "run.rig_id=arm-2", "--out", str(tmp_path / "b"))
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_reader_that_goes_away_does_not_cut_the_run_short(tmp_path):
    """``rig run ... | head -2``: the first print after the reader left raised BrokenPipeError
    and the run died (exit 1, no metrics.json; in real time the loop was stopped by its parent's
    death). Both streams' readers gone before the first line: the run ends normally, with its
    report written, and the command's status is the run's."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [RIG, "run", "--backend", "sim", "--mode", "lockstep", "--duration", "0.5",
         "--no-figures", "--no-telemetry", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the readers go away at once, as `| head -0` would
    proc.stderr.close()
    try:
        assert proc.wait(timeout=120) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stop_reason"] == "end" and metrics["cycles"] > 0


def test_pipe_safe_stream_points_a_closed_pipe_at_dev_null():
    """The stream under a closed pipe keeps taking text (to /dev/null) and flushing."""
    from drivers.host.cli import _PipeSafeStream

    r, w = os.pipe()
    os.close(r)  # the reader has gone
    raw = open(w, "w", buffering=1)  # noqa: SIM115 - closed below
    try:
        safe = _PipeSafeStream(raw)
        assert safe.write("a line\n") == len("a line\n")
        safe.flush()
        safe.write("more\n")
        safe.flush()
        assert os.path.samestat(os.fstat(w), os.stat(os.devnull))
    finally:
        raw.close()


@pytest.mark.parametrize(
    "args, said",
    [
        (["--backend", "sim", "--transport", "zenoh"], "backend.transport = 'zenoh' is for"),
        (["--backend", "sim", "--connect"], "backend.connect = True is for the can backend"),
        (["--backend", "sim", "--can-channel", "239.1.1.1"], "backend.can_channel = '239.1.1"),
        (["--endpoint", "tcp/127.0.0.1:7000"], "backend.endpoint = 'tcp/127.0.0.1:7000' is a"),
        (["--transport", "zenoh", "--can-port", "4000"], "backend.can_port = 4000 is a CAN"),
        (["--connect"], "backend.connect over udp_multicast needs the rig's group and port"),
        (["--telemetry-endpoint", "garbage"], "telemetry.telemetry_endpoint = 'garbage' is not"),
        (["--connect", "--transport", "zenoh"], "backend.connect over Zenoh needs the rig's"),
        (
            ["--connect", "--transport", "zenoh", "--endpoint", "tcp/127.0.0.1:70", "--seed", "7"],
            "--seed (run.seed) is for a virtual rig started here",
        ),
        (
            ["--connect", "--can-channel", "239.1.1.1", "--can-port", "40000",
             "--virtual-config", "virtual_hw/rig_stiff_wall.toml"],
            "--virtual-config (virtual_rig.config) is for a virtual rig started here",
        ),
        (["--backend", "loopback_daq", "--can-channel", "239.1.1.1"],  # an operator's backend
         "backend.can_channel = '239.1.1.1' is for the can backend: backend.name = 'loopback_da"),
        (["--backend", "loopback_daq", "--seed", "3"], "--seed (run.seed) is for a virtual rig"),
        (["--backend", "sim", "--set", "backend.options={sed=1}"],
         "backend.options.sed is not an option of the sim backend (it takes: config, "),
    ],
)  # fmt: skip
def test_carrier_options_the_run_would_not_use_are_refused(tmp_path, args, said):
    """Options that the backend or transport would not use were ignored (each run exited 0,
    its config.toml saying they applied); a rig to connect to without its address was waited
    for 20 s. Now one line, exit 2, nothing made."""
    r = rig("run", *args, "--out", str(tmp_path / "x"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().startswith(f"config error: {said}"), r.stderr
    assert not (tmp_path / "x").exists()


def test_simulate_names_what_is_wrong_in_one_line(tmp_path):
    """A typo is suggested once ("did you mean lambda or lambda?" listed a key by its full and
    its bare name); --stage with a scenario that has none is said to be ch3's."""
    r = rig("simulate", "appB", "--set", "lamda=3", "--out", str(tmp_path / "a"))
    assert r.returncode == 2 and r.stderr.strip() == (
        "config error: unknown key 'lamda' (did you mean lambda?)"
    ), r.stderr
    r = rig("simulate", "appB", "--stage", "2", "--out", str(tmp_path / "b"))
    said = "--stage is for ch3 only (Sections 3.1-3.3), not appB"
    assert r.returncode == 2 and r.stderr.strip() == f"config error: {said}"
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_connected_rig_that_decided_the_timing_is_what_config_toml_records(processes, tmp_path):
    """--connect to a lockstep rig without --mode: the run is lockstep (the rig decides, and the
    log says so), and the run directory's config.toml says what ran, run.mode = lockstep, not
    the realtime it would have asked for; run again from it, the run is lockstep again. A mode
    named (--mode realtime) is required of the rig: it used to be overridden with a warning,
    and is now refused before the first cycle."""
    from loop_fakes import VirtualHw

    vh = VirtualHw(tmp_path / "vh.log", mode="lockstep", watchdog_ms=60000)
    processes.add(vh)
    vh.wait_ready()
    out = tmp_path / "run"
    r = subprocess.run(
        [RIG, "run", "--connect", *vh.run_args, "--duration", "0.3", "--no-figures",
         "--no-telemetry", "-q", "--out", str(out)],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    said = " ".join(r.stderr.split())
    assert "this run is lockstep, the timing of the rig it connected to" in said, said
    from rig.run.experiment import load_experiment

    assert load_experiment(out / "config.toml").run.mode == "lockstep"
    assert json.loads((out / "metrics.json").read_text())["mode"] == "lockstep"
    again = tmp_path / "again"
    r = subprocess.run(
        [RIG, "run", "--config", str(out / "config.toml"), "--connect", *vh.run_args,
         "--no-figures", "--no-telemetry", "-q", "--out", str(again)],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads((again / "metrics.json").read_text())["mode"] == "lockstep"
    refused = tmp_path / "refused"
    r = subprocess.run(
        [RIG, "run", "--connect", *vh.run_args, "--mode", "realtime", "--duration", "0.3",
         "--no-figures", "--no-telemetry", "-q", "--out", str(refused)],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    said = " ".join(r.stderr.split())
    assert "runs lockstep, this run asks for realtime: give --mode lockstep" in said, said
    assert not refused.exists()


def test_the_virtual_rig_sections_named_in_hints_are_its_configs():
    """The sections the wall.stiffness hint knows are those of virtual_hw.config (no drift)."""
    from rig.connection.virtual_rig import VIRTUAL_RIG_SECTIONS
    from virtual_hw.config import VirtualRigConfig

    sections = {k for k, f in VirtualRigConfig.model_fields.items() if k != "rig_id"}
    assert set(VIRTUAL_RIG_SECTIONS) == sections


def test_the_tui_and_calibrate_name_a_virtual_rig_as_rig_run_does():
    """The TUI's connection (no --rig-id option) names the virtual rig it starts from the TOML
    as rig run does: its saved calibration is then of the rig its runs are on (off-nominal),
    not refused by them as another rig's."""
    from calibration.session import RigConnection

    toml = Path(__file__).parents[3] / "virtual_hw" / "rig_off_nominal.toml"
    assert RigConnection.from_options({"virtual_config": toml}).rig_id == "off-nominal"
    assert RigConnection.from_options({}).rig_id == "virtual"
    assert RigConnection.from_options({"virtual_config": toml, "connect": True}).rig_id == "virtual"
    named = RigConnection.from_options({"virtual_config": toml}, rig_id="bench-2")
    assert named.rig_id == "bench-2"


def test_a_virtual_rig_toml_given_as_the_experiment_says_where_it_goes(tmp_path):
    """``--config virtual_hw/rig_default.toml`` listed eight unknown keys; it is the virtual
    rig's TOML, and the option it belongs to is said."""
    r = rig("run", "--config", "virtual_hw/rig_default.toml", "--out", str(tmp_path / "x"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().startswith(
        "config error: config file virtual_hw/rig_default.toml is a virtual rig's TOML ([plant],"
    ), r.stderr
    assert "give it as --virtual-config virtual_hw/rig_default.toml" in r.stderr
    assert not (tmp_path / "x").exists()


def test_a_start_pose_the_run_would_override_is_refused(tmp_path):
    """A virtual rig TOML with ``[plant] q0`` under ``start_at_reference`` (the default) started
    at x_r(0) without a word; refused, with both ways out; with start_at_reference off, q0."""
    vr = tmp_path / "q0.toml"
    vr.write_text("[plant]\nq0 = [0.9, 1.3]\n")
    r = rig("run", "--virtual-config", str(vr), "--out", str(tmp_path / "x"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "sets [plant] q0, which this run would not use" in r.stderr
    assert "Set virtual_rig.start_at_reference = false to start at q0" in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--connect"], "backend.connect over udp_multicast needs the rig's group and port"),
        (
            ["--connect", "--can-channel", "239.74.163.9", "--can-port", "47001", "--seed", "3"],
            "--seed (run.seed) is for a virtual rig started here",
        ),
        (["--connect", "--transport", "zenoh"], "backend.connect over Zenoh needs the rig's"),
    ],
    ids=["connect-without-address", "connect-with-seed", "zenoh-without-endpoint"],
)
def test_calibrate_refuses_how_it_would_reach_a_rig_as_rig_run_does(tmp_path, args, said):
    """rig calibrate --connect without an address probed the default group for 20 s, and took a
    --seed it could not apply; refused in a line, as by rig run, nothing written."""
    r = rig("calibrate", *args, "--out", str(tmp_path / "cal.toml"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().startswith(f"config error: {said}"), r.stderr
    assert not (tmp_path / "cal.toml").exists()
