"""Run log: MCAP written incrementally, read back complete, truncated and after a SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from rig.run.runlog import CYCLE_TOPIC, LogPump, RecordLayout, RecordRing, RunLogWriter
from rig.run.runlog_reader import read_run

LAYOUT = RecordLayout(("cycle", "t", "measurement.F1", "state.x1", "timing.lateness_us"))


def _rows(n: int, t0: float = 0.0) -> np.ndarray:
    k = np.arange(n, dtype=float)
    return np.column_stack([k, t0 + k * 1e-3, -3.0 + 0 * k, 0.01 * k, 5.0 + 0 * k])


def test_layout_message_and_schema():
    msg = LAYOUT.to_message(np.array([1.0, 0.5, np.nan, 0.1, np.inf]))
    assert msg == {
        "cycle": 1.0,
        "t": 0.5,
        "measurement": {"F1": None},
        "state": {"x1": 0.1},
        "timing": {"lateness_us": None},
    }
    schema = LAYOUT.json_schema()
    assert set(schema["properties"]) == {"cycle", "t", "measurement", "state", "timing"}
    json.dumps(msg)  # standard JSON (no NaN)
    with pytest.raises(ValueError, match="duplicate"):
        RecordLayout(("a", "a"))


def test_write_and_read_back_complete(tmp_path: Path):
    path = tmp_path / "run.mcap"
    w = RunLogWriter(path, LAYOUT)
    w.write_config("[run]\nrate_hz = 1000\n", "abc123", info={"rt": {"mlockall": "ok"}})
    w.event("start", "run started", t=0.0, cycle=0)
    w.write_rows(_rows(500))
    w.event("stop", "end of run", t=0.499, cycle=499, reason="end")
    w.close()
    run = read_run(tmp_path)
    assert run.complete
    assert len(run) == 500
    np.testing.assert_allclose(run.col("t"), np.arange(500) * 1e-3)
    np.testing.assert_allclose(run.col("F1"), -3.0)
    assert run.calibration_hash == "abc123"
    assert "rate_hz = 1000" in run.config_toml
    assert run.info["rt"]["mlockall"] == "ok"
    assert run.stop_event["data"]["reason"] == "end"
    assert list(run.layout) == list(LAYOUT.names)


def test_mcap_standard_reader_sees_json_channels(tmp_path: Path):
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    w = RunLogWriter(path, LAYOUT)
    w.write_rows(_rows(10))
    w.close()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert topics[CYCLE_TOPIC].message_encoding == "json"
        assert summary.schemas[topics[CYCLE_TOPIC].schema_id].encoding == "jsonschema"
        msgs = list(reader.iter_messages(topics=[CYCLE_TOPIC]))
    assert len(msgs) == 10


def test_truncated_file_reads_up_to_last_flush(tmp_path: Path):
    path = tmp_path / "run.mcap"
    w = RunLogWriter(path, LAYOUT, flush_interval_s=1e9)
    w.write_rows(_rows(300))
    w.flush()
    flushed = path.stat().st_size
    w.write_rows(_rows(300, t0=0.3))
    w.flush()
    w.write_rows(_rows(50, t0=0.6))  # not flushed: in the open chunk
    data = path.read_bytes()
    # cut anywhere after the first flush: every record of the first 300 must still read
    for cut in (flushed, flushed + 7, len(data) - 3, len(data)):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        run = read_run(p)
        assert not run.complete
        assert len(run) >= 300
        np.testing.assert_allclose(run.col("t")[:300], np.arange(300) * 1e-3)
    w.close()


def test_ring_roundtrip_and_wraparound(tmp_path: Path):
    ring = RecordRing.create(LAYOUT.width, capacity=8, directory=str(tmp_path))
    other = RecordRing.attach(ring.path)
    try:
        got = []
        for i in range(20):
            assert ring.put(_rows(1, t0=i)[0])
            if i % 3 == 2:
                got.append(other.take())
        got.append(other.take())
        allrows = np.concatenate(got)
        np.testing.assert_allclose(allrows[:, 1], np.arange(20))
        # full ring: non-blocking put drops and counts
        for i in range(8):
            assert ring.put(_rows(1, t0=i)[0])
        assert not ring.put(_rows(1)[0])
        assert other.overflows == 1
        ring.mark_closed()
        assert other.closed
    finally:
        other.close()
        ring.close()
    assert not Path(ring.path).exists()


def test_pump_thread_drains_ring(tmp_path: Path):
    ring = RecordRing.create(LAYOUT.width, capacity=64, directory=str(tmp_path))
    w = RunLogWriter(tmp_path / "run.mcap", LAYOUT)
    seen = []
    pump = LogPump(ring, w, on_rows=lambda r: seen.append(len(r)), poll_s=0.001)
    pump.start()
    try:
        for row in _rows(1000):
            ring.put(row, block=True)
    finally:
        pump.stop()
        w.close()
        ring.close()
    assert sum(seen) == 1000
    assert len(read_run(tmp_path)) == 1000


_WRITER_SCRIPT = textwrap.dedent(
    """
    import os, sys, time
    import numpy as np
    from rig.run.record import RecordLayout
    from rig.run.runlog import RunLogWriter
    layout = RecordLayout(("cycle", "t", "timing.wall_s"))
    w = RunLogWriter(sys.argv[1], layout, flush_interval_s=float(sys.argv[2]))
    w.write_config("x = 1\\n", None)
    # every row handed to the writer, noted with an unbuffered write (survives SIGKILL)
    produced = os.open(sys.argv[3], os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    k = 0
    t0 = time.monotonic()
    print("ready", flush=True)
    while True:
        now = time.monotonic() - t0
        wall = time.time()
        w.write_rows(np.array([[k, k * 1e-3, wall]]))
        os.write(produced, f"{k} {wall!r}\\n".encode())
        k += 1
        time.sleep(0.001)
    """
)


def test_sigkill_loses_at_most_one_second(tmp_path: Path, processes):
    flush_s = 0.5  # the default; the requirement is <= 1 s
    path = tmp_path / "run.mcap"
    produced = tmp_path / "produced.txt"
    proc = processes.start(
        [sys.executable, "-c", _WRITER_SCRIPT, str(path), str(flush_s), str(produced)],
        stdout=subprocess.PIPE,
        text=True,
        stop_signal=signal.SIGKILL,  # if the test fails before its own kill
    )
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(2.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(5)
    run = read_run(path)
    assert not run.complete
    assert len(run) > 0
    # lost = what the writer had been given but not yet put on disk, by the writer's own clock
    # (not the wall clock at the kill: a writer descheduled for a while before it produced
    # nothing meanwhile, and so lost nothing)
    last_k, last_produced = produced.read_text().splitlines()[-1].split()
    last_wall = float(run.col("wall_s")[-1])
    lost = float(last_produced) - last_wall
    assert lost <= 1.0 + 0.05, f"lost {lost:.3f} s (rows {int(run.col('cycle')[-1])}..{last_k})"
    assert run.config_toml == "x = 1\n"


def test_encoded_rows_are_the_json_of_to_message():
    import json

    import numpy as np

    from rig.run.record import RecordLayout

    layout = RecordLayout(("cycle", "t", "a.x", "a.y", "b.z"))
    rows = np.array([[0.0, 0.001, 1e-300, -2.5, np.nan], [1.0, 0.002, np.inf, 3.0, 1 / 3]])
    for row, data in zip(rows, layout.encode_rows(rows), strict=True):
        assert json.loads(data) == layout.to_message(row)
    assert json.loads(layout.encode_rows(rows)[1])["b"]["z"] == 1 / 3  # round trip, exactly


@pytest.mark.parametrize("in_process", [True, False])
def test_the_stop_event_is_logged_after_every_record(tmp_path: Path, monkeypatch, in_process):
    """A writer that lags the loop (a loaded machine): the stop event still comes after the last
    record in the file, so a log cut short never holds a stop whose records it lacks."""
    from mcap.reader import make_reader
    from typer.testing import CliRunner

    from rig.cli import app

    take = RecordRing.take

    def slow_take(self, max_rows=None):  # at most 8 rows per pass, 2 ms per pass
        time.sleep(0.002)
        return take(self, 8)

    monkeypatch.setattr(RecordRing, "take", slow_take)
    out = tmp_path / "run"
    args = ["run", "--backend", "sim", "--mode", "lockstep", "--duration", "0.6", "--no-telemetry",
            "--quiet", "--no-figures", "--out", str(out)]  # fmt: skip
    r = CliRunner().invoke(app, args + (["--in-process"] if in_process else []))
    assert r.exit_code == 0, r.output
    order = []
    with open(out / "run.mcap", "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic == "/rig/events":
                if json.loads(message.data).get("kind") == "stop":
                    order.append("stop")
            elif channel.topic == CYCLE_TOPIC:
                order.append("row")
    assert order.count("stop") == 1 and order.count("row") == 150
    assert order[-1] == "stop", order[-5:]


def test_a_ring_that_cannot_be_made_leaves_no_file_and_names_itself(tmp_path, monkeypatch):
    """A ring whose file could not take its size (a file-size limit, a full /dev/shm) left an
    empty rig-ring-*.bin behind at every failed start, and the error named no file."""
    import errno

    import rig.run.ring as ring_mod

    def full(fd: int, size: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ring_mod.os, "ftruncate", full)
    with pytest.raises(OSError) as err:
        ring_mod.RecordRing.create(8, capacity=16, directory=str(tmp_path))
    assert err.value.errno == errno.ENOSPC
    assert "the record ring" in str(err.value) and str(tmp_path) in str(err.value)
    assert os.listdir(tmp_path) == []
