"""``rig recover``: a killed run's log made complete again, the original kept.

Logs are written by the real :class:`rig.run.runlog.RunLogWriter`; a torn tail is what a write
cut short leaves (the bytes of a later flush, cut part way). Every result is read with the
stock ``mcap`` reader.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from rig.cli import app
from rig.run.record import RecordLayout
from rig.run.runlog import RunLogWriter

LAYOUT = RecordLayout(("cycle", "t", "measurement.F1", "state.x1", "timing.lateness_us"))


def _rows(n: int, k0: int = 0) -> np.ndarray:
    k = np.arange(k0, k0 + n, dtype=float)
    return np.column_stack([k, k * 4e-3, -3.0 + 0 * k, 0.01 * k, 5.0 + 0 * k])


def _stock(path: Path) -> tuple[int, list[dict], bool]:
    """Cycle count, events and whether there is a summary, by the stock reader."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary() is not None
        cycles, events = 0, []
        for _, ch, msg in reader.iter_messages():
            if ch.topic == "/rig/cycle":
                cycles += 1
            elif ch.topic == "/rig/events":
                events.append(json.loads(msg.data))
    return cycles, events, summary


def _killed_log(run_dir: Path, *, torn: bool, stop: bool = False) -> int:
    """A log as a killed writer leaves it (never closed); returns the rows flushed. ``torn``:
    the last flush's write cut part way."""
    run_dir.mkdir()
    path = run_dir / "run.mcap"
    w = RunLogWriter(path, LAYOUT, flush_interval_s=1e9)
    w.write_config("[run]\nrate_hz = 250.0\n", "sha256:abc")
    w.event("start", "loop started", t=0.0, cycle=0, timing="lockstep")
    w.write_rows(_rows(300))
    if stop:
        w.event("stop", "SIGTERM received", t=1.2, reason="signal", outputs_zeroed=True)
    w.flush()
    flushed = path.read_bytes()
    w.write_rows(_rows(300, k0=300))
    w.flush()
    if torn:  # cut 100 bytes into the second flush's chunk (it overwrote the 50-byte end)
        path.write_bytes(path.read_bytes()[: len(flushed) + 50])
    return 300 if torn else 600


def test_recover_a_torn_log(tmp_path: Path):
    run = tmp_path / "run"
    rows = _killed_log(run, torn=True)
    (run / "run.mcap.reserve").write_bytes(bytes(4096))  # left by the killed writer
    torn = (run / "run.mcap").read_bytes()
    with pytest.raises(Exception):  # noqa: B017 - whatever the stock reader makes of it
        _stock(run / "run.mcap")
    r = CliRunner().invoke(app, ["recover", str(run)])
    assert r.exit_code == 0, r.output
    assert f"recovered {run / 'run.mcap'}: {rows} cycle rows, 1 event," in r.output
    assert "last t = 1.196 s" in r.output and "torn tail of" in r.output
    assert f"original kept as {run / 'run.mcap.orig'}" in r.output
    assert "stop reason: none logged: the run was killed" in r.output
    assert "removed" in r.output and not (run / "run.mcap.reserve").exists()
    assert (run / "run.mcap.orig").read_bytes() == torn  # nothing recorded is destroyed
    cycles, events, summary = _stock(run / "run.mcap")
    assert cycles == rows and summary and [e["kind"] for e in events] == ["start"]
    with open(run / "run.mcap", "rb") as fh:
        s = make_reader(fh).get_summary()
    assert s.statistics.message_count == rows + 2  # + the config and the start event
    assert {c.topic for c in s.channels.values()} == {"/rig/cycle", "/rig/events", "/rig/config"}
    m = json.loads((run / "metrics.json").read_text())
    assert m["stop_reason"] == "killed" and m["cycles"] == rows
    assert m["log_complete"] is False and m["recovered_from"] == "run.mcap.orig"
    assert m["calibration_hash"] == "sha256:abc"
    # again: the file is complete now, nothing is touched
    before = (run / "run.mcap").read_bytes()
    r = CliRunner().invoke(app, ["recover", str(run)])
    assert r.exit_code == 0 and "nothing to recover" in r.output
    assert "metrics.json left as it is" in r.output
    assert (run / "run.mcap").read_bytes() == before and not (run / "run.mcap.orig-1").exists()


def test_recover_a_log_killed_between_flushes_keeps_every_row_and_the_stop(tmp_path: Path):
    run = tmp_path / "run"
    rows = _killed_log(run, torn=False, stop=True)
    assert _stock(run / "run.mcap")[:1] == (rows,)  # readable as it is already
    (run / "run.mcap.orig").write_bytes(b"an older original")
    r = CliRunner().invoke(app, ["recover", str(run / "run.mcap")])
    assert r.exit_code == 0, r.output
    assert "torn tail" not in r.output
    assert "stop reason: signal: SIGTERM received" in r.output
    assert (run / "run.mcap.orig").read_bytes() == b"an older original"  # not overwritten
    assert f"original kept as {run / 'run.mcap.orig-1'}" in r.output
    cycles, events, summary = _stock(run / "run.mcap")
    assert cycles == rows and summary and events[-1]["kind"] == "stop"
    assert json.loads((run / "metrics.json").read_text())["stop_reason"] == "signal"


def test_recover_without_a_log(tmp_path: Path):
    r = CliRunner().invoke(app, ["recover", str(tmp_path)])
    assert r.exit_code == 2 and "no run.mcap" in r.output


def test_recover_a_log_named_by_its_file_says_where_its_report_went(tmp_path: Path):
    """A killed log under another name: its metrics go to NAME.report/, and the command said to
    make the figures is one that reads the same log."""
    _killed_log(tmp_path / "run", torn=False, stop=True)
    mix = tmp_path / "mix"
    mix.mkdir()
    (mix / "other.mcap").write_bytes((tmp_path / "run" / "run.mcap").read_bytes())
    r = CliRunner().invoke(app, ["recover", str(mix / "other.mcap")])
    assert r.exit_code == 0, r.output
    report = mix / "other.report"
    assert f"wrote {report / 'metrics.json'} (`rig report {mix / 'other.mcap'}`" in r.output
    assert (report / "metrics.json").exists() and not (mix / "metrics.json").exists()
    r = CliRunner().invoke(app, ["report", str(mix / "other.mcap"), "--no-figures"])
    assert r.exit_code == 0, r.output


def test_recover_a_run_killed_before_its_loop_ran(tmp_path: Path):
    """``--overwrite`` set the old run aside, and the new one was killed before its first
    cycle: there is nothing to make metrics of, and the old run is pointed to."""
    run = tmp_path / "run"
    (run / ".previous-run").mkdir(parents=True)
    (run / ".previous-run" / "run.mcap").write_bytes(b"the old run")
    w = RunLogWriter(run / "run.mcap", LAYOUT, flush_interval_s=1e9)
    w.write_config("[run]\nrate_hz = 250.0\n", "sha256:abc")
    w.flush()  # killed here: never closed
    r = CliRunner().invoke(app, ["recover", str(run)])
    assert r.exit_code == 0, r.output
    assert "0 cycle rows" in r.output
    assert "no metrics.json: the log holds no cycle" in r.output
    assert not (run / "metrics.json").exists()
    assert f"{run / '.previous-run'} holds the run an --overwrite set aside" in r.output
