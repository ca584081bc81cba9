"""A disk that fills up during a real ``rig run``: the run stops through the loop's safe stop.

The runs are lockstep (the rig process advances one period per request): what fills the disk
does not depend on the clock, and a real-time run on a loaded 2-core machine could stop safely
on a limit before its disk is full (lost ticks while the rig holds the last command: seen in CI).

The run directory is on a small tmpfs mounted in a private mount namespace: a holder process
(``unshare -m``, as root) mounts it and sleeps; ``rig run`` enters that namespace with
``nsenter -m``; the test reads what is left through ``/proc/<holder>/root``. The virtual rig is
a separate process (watchdog 60 s, so 0 V on its side afterwards is the loop's doing). Every
process is stopped by the ``processes`` fixture with a timeout, also when a test fails.
"""

from __future__ import annotations

import contextlib
import errno
import json
import time
from pathlib import Path

import pytest
from loop_fakes import (
    VirtualHw,
    inside_namespace,
    rig_run_in_namespace,
    small_disk,
    stock_messages,
)

pytestmark = pytest.mark.slow

#: a 2 cm circle in free motion from where a fresh virtual rig's tip rests, x = (-0.07, -0.21) m
MOVING = [
    "--set", "trajectory.kind=expression",
    "--set", "x1=-0.09 + 0.02*cos(2*pi*t/2)",
    "--set", "x2=-0.21 + 0.02*sin(2*pi*t/2)",
    "--set", "max_missed=500",
]  # fmt: skip
COMMON = ["--no-telemetry", "--quiet", "--rate", "250", "--duration", "120", "--mode", "lockstep"]


def _check_stopped_on_recording_failure(
    out: Path, text: str, code: int, min_cycles: int = 100
) -> list:
    """What every disk-full run must leave: exit 3, the reason on the console and in the
    log's last chunk, a file the stock reader reads, metrics. ``min_cycles``: the records a
    disk of that size holds before it is full (a disk filled mid-run by another writer holds
    as many as the loop made before: any number, on a slow machine few)."""
    assert code == 3, text
    reason = "recording failed: No space left on device"
    assert reason in text
    assert f"stopped (recording_failed): {reason} (DA outputs 0 V)" in text
    messages = stock_messages(out / "run.mcap")
    cycles = [m for topic, m in messages if topic == "/rig/cycle"]
    stops = [m for topic, m in messages if topic == "/rig/events" and m["kind"] == "stop"]
    assert len(cycles) > min_cycles
    assert stops and stops[-1]["message"] == reason, stops
    assert stops[-1]["data"]["reason"] == "recording_failed"
    assert stops[-1]["data"]["outputs_zeroed"] is True
    m = json.loads((out / "metrics.json").read_text())
    assert m["stop_reason"] == "recording_failed" and m["outputs_zeroed"] is True
    assert m["recording_failed"] == reason and m["log_complete"] is False
    # a record per tick: the cycles and the ticks without a sample (valid = 0)
    assert m["rows_recorded"] == len(cycles) <= m["cycles"] + m["missed_samples"]
    assert m["recorded_until_s"] == pytest.approx(cycles[-1]["t"])
    assert not (out / "run.mcap.reserve").exists()
    return cycles


@pytest.mark.parametrize("in_process", [False, True], ids=["loop-process", "in-process"])
def test_run_fills_a_300k_disk_and_stops_safely(processes, tmp_path, in_process):
    mnt = tmp_path / "small"
    holder = small_disk(processes, mnt, "300k")
    vh = VirtualHw(tmp_path / "vh.log", mode="lockstep", watchdog_ms=60000)
    processes.add(vh)
    vh.wait_ready()
    out = mnt / "run"
    args = ["--connect", *vh.run_args, *COMMON, *MOVING, "--out", str(out)]
    run = rig_run_in_namespace(processes, holder, [*args, "--in-process"] if in_process else args)
    text, _ = run.communicate(timeout=90)
    cycles = _check_stopped_on_recording_failure(
        inside_namespace(holder, out), text, run.returncode
    )
    assert cycles[-1]["t"] < 60  # it did not run on to its end
    assert vh.read_da() == [0.0, 0.0]


def test_disk_taken_by_another_writer_mid_run_stops_safely(processes, tmp_path):
    """The run is moving the arm when another file takes the rest of the disk: the log's next
    write fails, is undone and retried in the reserve, and the loop's safe stop zeroes the
    outputs (the rig's watchdog is 60 s: it is not what zeroed them)."""
    mnt = tmp_path / "small"
    holder = small_disk(processes, mnt, "4m")
    vh = VirtualHw(tmp_path / "vh.log", mode="lockstep", watchdog_ms=60000)
    processes.add(vh)
    vh.wait_ready()
    out = mnt / "run"
    run = rig_run_in_namespace(processes, holder, ["--connect", *vh.run_args, *COMMON, *MOVING,
                                       "--out", str(out)])  # fmt: skip
    mcap = inside_namespace(holder, out / "run.mcap")
    deadline = time.monotonic() + 60
    while max(abs(v) for v in vh.read_da()) < 0.005 or not mcap.exists():
        assert run.poll() is None, run.communicate(timeout=10)[0]
        assert time.monotonic() < deadline, "the loop never drove the rig"
        time.sleep(0.1)
    filler = inside_namespace(holder, mnt / "filler")
    with open(filler, "wb", buffering=0) as fh:  # the rest of the disk, to the last byte
        block = b"\xff" * 4096
        with contextlib.suppress(OSError):
            while True:
                fh.write(block)
        while True:
            try:
                fh.write(b"\xff")
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
                break
    text, _ = run.communicate(timeout=60)
    _check_stopped_on_recording_failure(
        inside_namespace(holder, out), text, run.returncode, min_cycles=0
    )
    assert vh.read_da() == [0.0, 0.0]


def test_a_disk_that_fills_after_a_fast_loop_ended_is_still_a_fault(processes, tmp_path):
    """A lockstep run of the in-process rig outruns its log writer: the disk may fill after the
    loop has ended (stop reason 'end') or before (stopped on it). Either way exit 3, the
    failure among the faults (never 'faults: none'), and no claim that an ended run was
    stopped."""
    mnt = tmp_path / "small"
    holder = small_disk(processes, mnt, "1m")
    out = mnt / "run"
    args = ["--backend", "sim", "--mode", "lockstep", "--duration", "10", "--no-figures",
            "--no-telemetry", "--out", str(out)]  # fmt: skip
    run = rig_run_in_namespace(processes, holder, args)
    text, _ = run.communicate(timeout=90)
    assert run.returncode == 3, text
    m = json.loads((inside_namespace(holder, out) / "metrics.json").read_text())
    reason = "recording failed: No space left on device"
    assert m["stop_reason"] in ("end", "recording_failed"), m
    assert any(reason in f for f in m["faults"]), m["faults"]
    assert "faults             : none" not in text and "stopping the run" not in text
    assert f"{reason} (writing " in text
    assert "the run is stopped if still going" in text or "after the loop had stopped" in text


def test_an_operators_stop_waiting_for_the_drain_keeps_its_reason(tmp_path):
    """The loop's stop event waits for the ring's drain before it is logged; a recording that
    failed in that drain sent the (still exiting) loop a SIGTERM and relabelled the operator's
    SIGINT stop "recording_failed". A stop already said, logged or waiting, stays its own."""
    from rig.run.experiment import load_experiment
    from rig.run.supervise import RunSupervisor

    class Exiting:  # the loop process, its stop said, not yet gone
        def __init__(self) -> None:
            self.signals: list[int] = []

        def poll(self):
            return None

        def signal(self, sig: int) -> None:
            self.signals.append(sig)

    cfg = load_experiment(overrides=["backend.name=sim", "mode=lockstep"])
    sup = RunSupervisor(cfg, tmp_path / "run", status=False, loop_process=True)
    proc = Exiting()
    sup._loop_started, sup.loop_proc = True, proc
    stop = {"kind": "stop", "message": "SIGINT received", "data": {"reason": "signal"}}
    sup._held_stop.append(stop)
    sup._recording_failed("No space left on device")
    assert proc.signals == [] and sup._stopped_for is None
