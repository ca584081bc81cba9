"""Safety across processes: every way out leaves the rig at 0 V.

The virtual rig is a separate ``virtual-hw`` process (udp_multicast, its own group/port); the
loop is ``rig run`` (loop in its own process); the rig side is checked with the ``read_da``
maintenance op. Where the point is that the *loop* zeroed the outputs, the rig's watchdog is set
to 60 s so it cannot be what zeroed them. Every process is stopped by the ``processes``
fixture of ``conftest.py`` (terminate, wait, kill), also when a test fails.
"""

from __future__ import annotations

import signal
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from loop_fakes import RigRun, VirtualHw, kill_pid, read_json

from rig.run.runlog_reader import read_run

pytestmark = pytest.mark.slow

# a circle in free space (never reaches the wall): the arm moves, the torques are not zero
MOVING = [
    "--set", "trajectory.kind=expression",
    "--set", "x1=-0.10 - 0.02*cos(2*pi*t/2)",
    "--set", "x2=-0.21 + 0.02*sin(2*pi*t/2)",
    # it starts 50 mm from where the rig's arm is: a start these tests mean (not the point)
    "--set", "safety.start_distance_max_m=0.1",
]  # fmt: skip
COMMON = ["--no-telemetry", "--quiet", "--no-figures", "--rate", "250"]
# where the point is not the missed-sample limit: a loaded CI machine may drop a few samples
ROBUST = ["--set", "max_missed=500"]


def _vh(processes, tmp_path, watchdog_ms: float, mode: str = "realtime") -> VirtualHw:
    vh = VirtualHw(tmp_path / "vh.log", mode=mode, watchdog_ms=watchdog_ms)
    processes.add(vh)
    vh.wait_ready()
    return vh


def _run(processes, args: list[str]) -> RigRun:
    run = RigRun(args)
    processes.add(run)
    return run


def _moving(vh: VirtualHw, run: RigRun, timeout: float = 30.0) -> bool:
    """Wait until the loop drives the rig (its DA outputs, read on the rig's side, are not ~0 V),
    so that 0 V after the stop means something. Polled: no guess at how long start-up takes.
    False if the run ended first (it stopped safely on its own)."""
    deadline = time.monotonic() + timeout
    while True:
        da = vh.read_da()
        if max(abs(v) for v in da) > 0.005:
            return True
        if run.proc.poll() is not None:
            return False
        assert time.monotonic() < deadline, (
            f"outputs still ~0 V {timeout} s after start: {da}\n{run.text()}\n"
            f"{vh.log.read_text()[-3000:]}"
        )
        time.sleep(0.1)


def _driving_run(processes, tmp_path, watchdog_ms: float) -> tuple[VirtualHw, RigRun, Path]:
    """A real-time ``rig run --connect`` moving in free space, once it drives the rig. A run
    that stopped safely on its own before that (a real-time run on a machine that did not keep
    time) is said in a warning and started once more; the second time it is a failure."""
    for attempt in range(2):
        where = tmp_path / f"try{attempt}"
        where.mkdir()
        vh = _vh(processes, where, watchdog_ms)
        out = where / "run"
        args = ["--connect", *vh.run_args, "--duration", "120", *COMMON, *ROBUST, *MOVING]
        run = _run(processes, [*args, "--out", str(out)])
        run.wait_for("loop started")
        if _moving(vh, run):
            return vh, run, out
        text = f"{run.text()}\n{vh.log.read_text()[-3000:]}"
        assert attempt == 0, f"the run ended before it drove the rig:\n{text}"
        warnings.warn(f"the run ended before it drove the rig, once more:\n{text}", stacklevel=2)
        processes.stop(run)
        processes.stop(vh)
    raise AssertionError("unreachable")


def _stop_event(out) -> dict:
    run = read_run(out)
    stops = [e for e in run.events if e["kind"] == "stop"]
    assert stops, "no stop event in the log"
    return stops[-1]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.realtime
def test_signal_leaves_the_rig_at_zero_volts(processes, tmp_path, sig):
    vh, run, out = _driving_run(processes, tmp_path, 60000)
    run.signal(sig)
    code = run.wait(30)
    assert code == 1, run.text()
    assert vh.read_da() == [0.0, 0.0]  # the rig's side; its watchdog (60 s) did not do it
    m = read_json(out / "metrics.json")
    assert m["stop_reason"] == "signal" and m["outputs_zeroed"] is True
    ev = _stop_event(out)
    assert signal.Signals(sig).name in ev["message"]
    assert "stopped (signal)" in run.text()  # printed


@pytest.mark.parametrize(
    "sets, reason",
    [
        (["--set", "controller_exception_at_s=1.0"], "exception"),
        (["--set", "nan_at_s=1.0", "--set", "nan_in=tau"], "non_finite"),
        (["--set", "nan_at_s=1.0", "--set", "nan_in=measurement"], "non_finite"),
    ],
    ids=["controller-exception", "nan-tau", "nan-measurement"],
)
def test_fault_inside_the_loop_leaves_the_rig_at_zero_volts(processes, tmp_path, sets, reason):
    # lockstep: the fault, not this machine's timing, decides where the run stops (in real time
    # a stalled start on a loaded machine can trip a limit before the fault is injected)
    vh = _vh(processes, tmp_path, 60000, mode="lockstep")
    out = tmp_path / "run"
    args = ["--connect", *vh.run_args, "--duration", "30", *COMMON, *ROBUST, *MOVING, *sets]
    run = _run(processes, [*args, "--out", str(out)])
    code = run.wait(60)
    assert code == 1, run.text()
    assert vh.read_da() == [0.0, 0.0]
    m = read_json(out / "metrics.json")
    assert m["stop_reason"] == reason, m
    log = read_run(out)
    # the last commands before the stop were finite and saturated; the faulty one never went out
    da = np.column_stack([log.columns["command.da1"], log.columns["command.da2"]])
    valid = log.columns["valid"] > 0
    assert np.all(np.isfinite(da[valid])) and np.all(np.abs(da[valid]) <= 9.99)
    assert log.columns["t"][valid][-1] < 1.0


@pytest.mark.realtime
def test_killing_the_virtual_rig_stops_the_loop_within_the_missed_sample_limit(processes, tmp_path):
    """By the missed-sample limit at the latest; rig run, which sees its rig exit, stops the
    loop sooner and says that the rig process exited."""
    out = tmp_path / "run"
    run = _run(processes, ["--duration", "120", *COMMON, *MOVING, "--out", str(out)])
    run.wait_for("loop started")
    time.sleep(1.0)
    pids = read_json(out / "pids.json")
    kill_pid(pids["virtual_hw"])
    code = run.wait(30)
    assert code == 1, run.text()
    m = read_json(out / "metrics.json")
    assert m["stop_reason"] == "missed", m
    ev = _stop_event(out)
    assert ev["data"].get("consecutive", 0) <= 20  # the default limit, not more
    assert "the virtual rig process exited (code -9) during the run" in m["stop_message"], m
    # the 0 V command went out, but a dead rig cannot read its outputs back: not confirmed
    assert m["outputs_zeroed"] is False and ev["data"]["outputs_zeroed"] is False, m
    assert "(DA outputs not confirmed; rig watchdog)" in run.text()
    assert "the rig did not confirm its DA outputs at 0 V" in ev["data"]["zero_errors"]


@pytest.mark.realtime
def test_sigkill_of_the_loop_process_rig_watchdog_zeroes_outputs(processes, tmp_path):
    vh, run, out = _driving_run(processes, tmp_path, 250)
    kill_pid(read_json(out / "pids.json")["loop"])
    code = run.wait(30)
    assert code == 1
    deadline = time.monotonic() + 5
    while vh.read_da() != [0.0, 0.0]:
        assert time.monotonic() < deadline, "the rig's watchdog did not zero the outputs"
        time.sleep(0.1)
    assert "TRIPPED" in vh.log.read_text()
    m = read_json(out / "metrics.json")
    assert m["stop_reason"] == "loop_died"


@pytest.mark.parametrize("in_process", [False, True], ids=["loop-process", "in-process"])
@pytest.mark.realtime
def test_sigkill_of_rig_run_log_reads_back(processes, tmp_path, in_process):
    """SIGKILL of ``rig run`` (the log writer): the MCAP reads back to <= 1 s before the kill,
    ``rig report`` and every ``rig export`` format work on it, and the rig ends at 0 V.

    Lockstep: the run must still be going when it is killed 2.5 s in, and a real-time run on a
    loaded 2-core machine may have stopped safely by then (lost ticks, then a limit: seen in CI);
    the kill of a real-time ``rig run`` is in the fault matrix (tests/system)."""
    from typer.testing import CliRunner

    from rig.cli import app

    vh = _vh(processes, tmp_path, 250, mode="lockstep")
    out = tmp_path / "run"
    args = [
        "--connect",
        *vh.run_args,
        "--mode",
        "lockstep",
        "--duration",
        "120",
        *COMMON,
        *ROBUST,
        *MOVING,
        "--out",
        str(out),
    ]
    run = _run(processes, [*args, "--in-process"] if in_process else args)
    run.wait_for("loop started")
    time.sleep(2.5)
    kill_wall = time.time()
    run.signal(signal.SIGKILL)
    run.wait(30)
    deadline = time.monotonic() + 5
    while vh.read_da() != [0.0, 0.0]:  # loop process: PDEATHSIG safe stop; else watchdog
        assert time.monotonic() < deadline
        time.sleep(0.1)
    log = read_run(out)
    # a complete log: rig run closed it, i.e. the run had stopped before the kill (say why)
    assert not log.complete and len(log) > 0, (len(log), log.stop_event)
    lost = kill_wall - log.last_cycle_logged_ns * 1e-9
    assert lost <= 1.0, f"{lost:.3f} s of log lost"
    assert log.config_toml and "rate_hz = 250.0" in log.config_toml
    cli = CliRunner()
    # figures once (they take seconds); the metrics both times
    r = cli.invoke(app, ["report", str(out), *(["--no-figures"] if in_process else [])])
    assert r.exit_code == 0, r.output
    assert "killed" in read_json(out / "metrics.json")["stop_reason"]
    assert in_process or (out / "fig5_6.png").exists()
    for fmt in ("csv", "parquet", "control-dat"):
        r = cli.invoke(app, ["export", str(out), "--format", fmt])
        assert r.exit_code == 0, r.output
    rows = np.loadtxt(out / "control.dat")
    assert rows.shape[1] == 12 and rows.shape[0] == int((log.columns["valid"] > 0).sum())


@pytest.mark.realtime
def test_a_second_run_on_the_same_rig_sends_one_command_per_sample(processes, tmp_path):
    """After a run the rig's watchdog times out on its last 0 V command (tripped). The next
    loop re-arms it, and its first sample is answered by one 0 V command, not two: the second
    was counted by the rig as a bad input ('da_repeated') of a normal run."""
    vh = _vh(processes, tmp_path, 50)
    for i in range(2):
        out = tmp_path / f"run{i}"
        run = _run(processes, ["--connect", *vh.run_args, "--duration", "1", *COMMON, *ROBUST,
                               "--out", str(out)])  # fmt: skip
        run.wait(60)
        m = read_json(out / "metrics.json")
        assert m["rig_rx_errors"] == 0, (m, run.text())
    log = vh.log.read_text()
    assert "TRIPPED -> ARMED" in log  # the second run found the watchdog tripped
    assert "da_repeated" not in log


def test_a_second_rig_on_the_bus_stops_the_run(processes, tmp_path):
    """Two virtual rigs on one udp_multicast group and port (a second virtual-hw started by
    mistake): both answer every request and obey every command. The loop sees a request
    answered twice (or two rigs' heartbeats) and stops (``foreign``; before its first cycle
    when the first requests show it), saying so; each rig logs the other and ends at 0 V."""
    first = _vh(processes, tmp_path, 60000, mode="lockstep")
    second = VirtualHw(tmp_path / "vh2.log", mode="lockstep", watchdog_ms=60000, on=first)
    processes.add(second)
    deadline = time.monotonic() + 30
    while "another rig (instance" not in second.log.read_text():
        assert second.proc.poll() is None and time.monotonic() < deadline, second.log.read_text()
        time.sleep(0.1)
    out = tmp_path / "run"
    run = _run(processes, ["--connect", *first.run_args, "--mode", "lockstep", "--duration",
                           "30", *COMMON, *MOVING, "--out", str(out)])  # fmt: skip
    code = run.wait(60)
    assert code == 1, run.text()
    text = run.text()
    assert "stopped (foreign): two rigs answer on udp_multicast" in text, text
    if (out / "metrics.json").exists():
        assert read_json(out / "metrics.json")["stop_reason"] == "foreign"
    for vh in (first, second):
        processes.stop(vh)
        log = vh.log.read_text()
        assert "another rig (instance" in log, log
        assert "stopping: outputs 0 V" in log, log


def test_a_bench_action_left_on_the_rig_refuses_the_run_saying_how_to_clear_it(processes, tmp_path):
    """A tool held a joint and handed the lease back without releasing it: the arm is clamped,
    and a run must not drive against that. It stops before its first cycle (0 V) and says what
    is on and how to take it off; after a release the same run starts."""
    from drivers.backends import load_backend

    vh = _vh(processes, tmp_path, 60000, mode="lockstep")
    tool = load_backend("can", **vh.backend_opts, mode="lockstep", heartbeat_s=0.0)
    tool.open()
    try:
        tool.maintenance("hold_joint", joint=0, angle=1.0)
    finally:
        tool.close()  # hands the lease back; the clamp stays
    args = ["--connect", *vh.run_args, "--mode", "lockstep", "--duration", "1", *COMMON]
    run = _run(processes, [*args, "--out", str(tmp_path / "run")])
    assert run.wait(60) == 1, run.text()
    assert "stopped (hw_fault): the rig is in bench (maintenance) mode" in run.text()
    assert "release it (the maintenance op 'release'" in run.text()
    assert vh.read_da() == [0.0, 0.0]
    tool = load_backend("can", **vh.backend_opts, mode="lockstep", heartbeat_s=0.0)
    tool.open()
    try:
        tool.maintenance("release")
    finally:
        tool.close()
    run = _run(processes, [*args, "--out", str(tmp_path / "again")])
    assert run.wait(60) == 0, run.text()
