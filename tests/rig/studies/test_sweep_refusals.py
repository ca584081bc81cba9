"""rig sweep as a user meets it: a malformed or silent ``--scheduler`` and a ``--workers`` below 1
are refused in a line (exit 2) before anything is written, and Ctrl-C stops a study on a local
cluster with no worker traceback and no worker process left."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from loop_fakes import ctrl_c, interruptible
from study_texts import small_study

from drivers.host.ports import free_tcp_port
from rig.errors import ConfigError
from rig.studies import sweep as sweep_module
from rig.studies.study import load_study
from rig.studies.sweep import (
    SCHEDULER_CONNECT_TIMEOUT_S,
    check_scheduler_address,
    run_sweep,
)

#: two points of 2 s runs (a study these tests refuse, or interrupt)
SMALL = small_study()


def _study(tmp_path: Path, text: str = SMALL) -> Path:
    p = tmp_path / "study.toml"
    p.write_text(text)
    return p


def _session_pids(sid: int) -> list[int]:
    """The processes still in session ``sid`` (a ``rig sweep`` started in its own session and
    what it started: the local cluster's workers, multiprocessing's resource tracker)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            # the fields after the command name, which is in parentheses
            fields = stat.read_text().rpartition(")")[2].split()
            if int(fields[3]) == sid and fields[0] != "Z":
                pids.append(int(stat.parent.name))
    return pids


def _cmdline(pid: int) -> bytes:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    return b""


def _kill_session(proc: subprocess.Popen) -> None:
    """Kill ``proc``'s whole session (it leads it), whatever state it is in."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(10)


def _sweep(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    """``rig sweep ARGS`` as a process (its own session, output piped); it and everything it
    started are killed when it has not ended within ``timeout_s`` (then the test fails)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "sweep", *args], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"rig sweep {' '.join(args)} did not end within {timeout_s} s")
    finally:
        _kill_session(proc)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _refusal(r: subprocess.CompletedProcess[str]) -> str:
    """The one line of a refused study (exit 2, no traceback, nothing on stdout)."""
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and r.stdout == "", r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


def test_scheduler_addresses():
    for good in ("tcp://127.0.0.1:8786", "tcp://node-3.lab:8786", "tls://[::1]:8786", "h:1"):
        assert check_scheduler_address(good) == good
    bad_ones = ["notanaddress", "tcp://127.0.0.1", "tcp://:8786", "tcp://host:port", "",
                "tcp://host:0", "tcp://host:70000", "http://h:8786", "tcp://::1:8786"]  # fmt: skip
    for bad in bad_ones:
        with pytest.raises(ConfigError, match="is not a scheduler address tcp://HOST:PORT"):
            check_scheduler_address(bad)


@pytest.mark.slow
def test_workers_with_a_scheduler_are_refused_not_ignored(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="--workers sizes the local cluster; with --scheduler"):
        run_sweep(_study(tmp_path), out, scheduler="tcp://127.0.0.1:8786", workers=2)
    assert not out.exists()


def test_a_malformed_scheduler_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "out"
    line = _refusal(_sweep(str(_study(tmp_path)), "--scheduler", "notanaddress", "-o", str(out)))
    assert line.startswith("study refused:") and "'notanaddress'" in line
    assert "tcp://HOST:PORT" in line
    assert not out.exists()


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_refuses_the_study_and_writes_nothing(
    tmp_path, monkeypatch
):
    """Nothing listens on the port: one line naming the address (exit 2) and no study directory;
    a study given with --resume is left as it was (that one waits 1 s, not the 10 s default)."""
    address = f"tcp://127.0.0.1:{free_tcp_port()}"
    study = _study(tmp_path)
    out = tmp_path / "out"
    line = _refusal(_sweep(str(study), "--scheduler", address, "-o", str(out)))
    assert line == (
        f"study refused: no Dask scheduler answered at {address} within "
        f"{SCHEDULER_CONNECT_TIMEOUT_S:g} s"
    )
    assert not out.exists()
    # a study directory to resume (as run_sweep writes it; no point has run)
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    (resumed / "study.toml").write_text(SMALL)
    ids = [p.id for p in load_study(resumed / "study.toml").points]
    meta = {"name": "small", "quick": False, "keep_logs": False, "base": None, "points": ids}
    (resumed / "study.json").write_text(json.dumps(meta, indent=1))
    before = {p.name: p.read_bytes() for p in resumed.iterdir()}
    monkeypatch.setattr(sweep_module, "SCHEDULER_CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(ConfigError, match=f"no Dask scheduler answered at {address} within 1 s"):
        run_sweep(None, resumed, resume=True, scheduler=address)
    assert {p.name: p.read_bytes() for p in resumed.iterdir()} == before


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["-1", "0"])
def test_workers_below_one_are_refused(tmp_path, workers):
    """A usage error naming --workers (exit 2), before anything is written (-1 used to hang
    with no worker, 0 to mean one per CPU)."""
    out = tmp_path / "out"
    r = _sweep(str(_study(tmp_path)), "--workers", workers, "-o", str(out), timeout_s=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines[-1].startswith("Error:") and "'--workers'" in lines[-1], r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()
    with pytest.raises(ConfigError, match=rf"--workers must be at least 1 \(got {workers}\)"):
        run_sweep(_study(tmp_path), out, workers=int(workers))
    assert not out.exists()


@pytest.mark.slow
def test_ctrl_c_stops_a_study_without_worker_tracebacks_or_processes(tmp_path):
    """SIGINT to the process group (what Ctrl-C at a terminal does) once the study has started:
    exit 130 with the line that says how to go on, no traceback (the workers took the signal
    and died with a KeyboardInterrupt each), and no process of it left."""
    # walls the loop holds on (1e3 and 2e3 N/m): two points of 900 s of rig time, minutes of
    # lockstep here, still running when the interrupt comes however fast the machine (60 s
    # points ended before it in CI)
    slow = small_study("1e3, 2e3", duration_s=900)
    study = _study(tmp_path, slow)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "rig.cli", "sweep", str(study), "-o", str(out), "--workers", "2"]
    # until the study has started: its first progress line
    proc, seen = interruptible(argv, lambda line: line.startswith("points:"))
    try:
        deadline = time.monotonic() + 120
        while len(list((out / "points").glob("*/"))) < 2:  # each worker has begun its point
            assert proc.poll() is None and time.monotonic() < deadline, "no points began"
            time.sleep(0.1)
        workers = [pid for pid in _session_pids(proc.pid) if b"spawn_main" in _cmdline(pid)]
        assert len(workers) == 2, [_cmdline(pid) for pid in _session_pids(proc.pid)]
        for pid in workers:  # a worker that takes SIGINT itself dies (with its traceback)
            os.kill(pid, signal.SIGINT)
        time.sleep(1.0)
        assert set(workers) <= set(_session_pids(proc.pid)), "a worker died of SIGINT"
        rest_out, err = ctrl_c(proc, seen, 90)
        assert rest_out == "", rest_out
        assert proc.returncode == 130, err
        assert f"interrupted: what is done is kept; go on with --resume {out}" in err
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        assert (out / "study.json").is_file()
        deadline = time.monotonic() + 30
        while _session_pids(proc.pid):  # the resource tracker ends once its pipe closes
            assert time.monotonic() < deadline, _session_pids(proc.pid)
            time.sleep(0.1)
    finally:
        _kill_session(proc)


def test_more_samples_than_the_grid_has_are_refused(tmp_path):
    """``samples = 5`` of a 2-point grid ran the 2 points without a word."""
    text = SMALL.replace('name = "small"', 'name = "small"\nsamples = 5')
    with pytest.raises(ConfigError, match=r"samples = 5 is more than its grid's 2 points"):
        load_study(_study(tmp_path, text))
    assert (
        len(
            load_study(
                _study(tmp_path, SMALL.replace('name = "small"', 'name = "small"\nsamples = 1'))
            ).points
        )
        == 1
    )


def test_an_axis_value_given_twice_is_refused(tmp_path):
    """``values = [1e4, 1e4]`` ran the same point twice and kept one row."""
    with pytest.raises(ConfigError, match=r"the value 10000.0 is given twice"):
        load_study(_study(tmp_path, small_study("1e4, 1e4")))
