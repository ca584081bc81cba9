"""rig sweep: study files, a study on a local Dask cluster against a plain rig run, the same study
on a separate scheduler and two workers, and a killed study resumed."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
from study_texts import small_study

from drivers.host.ports import free_tcp_port
from rig.errors import ConfigError
from rig.studies.point import DERIVED_METRICS, HOST_METRICS
from rig.studies.study import load_study
from rig.studies.sweep import read_rows, run_sweep

pytestmark = pytest.mark.slow

#: a small study: the 1e4 N/m, 1 kHz point and one more; 2 s runs of the thesis experiment
SMALL = small_study(rates="1000")


def _study(tmp_path: Path, text: str = SMALL, name: str = "study.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _physics(row: dict) -> dict:
    """A row without what measures the host (wall time, scheduling) or names the directory."""
    drop = HOST_METRICS | {"wall_s", "point_id"}
    return {k: v for k, v in row.items() if k not in drop}


def test_bad_studies_are_refused_naming_the_key(tmp_path):
    cases = {
        "unknown key": ("[[axis]]\nkey = 'wall.stifness'\nvalues = [1e4]\n", "wall.stifness"),
        "empty axis": ("[[axis]]\nkey = 'rho'\nvalues = []\n", "values is empty"),
        "rho >= 2 lambda": ("[[axis]]\nkey = 'rho'\nvalues = [10.0, 60.0]\n", "2*lambda"),
        "refused rig value": ("[[axis]]\nkey = 'wall.stiffness'\nvalues = [1e9]\n", "stiffness"),
        "no axis": ("", "no [[axis]]"),
        # recorded in a row but not what ran: one key twice, a key every point runs with
        "one key twice": (
            "[[axis]]\nkey = 'rate_hz'\nvalues = [250]\n"
            "[[axis]]\nkey = 'run.rate_hz'\nvalues = [500]\n",
            "axes 'rate_hz' and 'run.rate_hz' are the same key (run.rate_hz)",
        ),
        "a point's own key": (
            "[[axis]]\nkey = 'run.mode'\nvalues = ['realtime']\n",
            "axis 'run.mode': every point of a study runs with run.mode = lockstep",
        ),
        "a point's own backend": (
            "[[axis]]\nkey = 'backend.name'\nvalues = ['can']\n",
            "runs with backend.name = sim",
        ),
        "a set of a point's own key": (
            "set = ['mode=realtime']\n[[axis]]\nkey = 'rho'\nvalues = [1.0]\n",
            "set 'mode=realtime': every point of a study runs with run.mode = lockstep",
        ),
    }
    for what, (axes, needle) in cases.items():
        path = _study(tmp_path, f"[study]\nname = 'bad'\n{axes}")
        with pytest.raises(ConfigError, match=re.escape(needle)):
            load_study(path)
        out = tmp_path / f"out-{what.replace(' ', '_')}"
        r = subprocess.run(
            [sys.executable, "-m", "rig.cli", "sweep", str(path), "--out", str(out)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 2, (what, r.stdout, r.stderr)
        assert "study refused" in r.stderr and "Traceback" not in r.stderr
        assert not out.exists(), what  # nothing ran


def test_resume_refuses_what_it_would_not_take(tmp_path):
    """--resume DIR goes on with the study DIR was started with: a STUDY, --quick or --out
    given with it were ignored without a word (exit 0); now refused, and nothing runs."""
    done = tmp_path / "done"
    done.mkdir()
    for extra, said in (
        ([str(_study(tmp_path))], "STUDY is not taken with --resume"),
        (["--quick"], "--quick is not taken with --resume"),
        (["--out", str(tmp_path / "elsewhere")], "--out is not taken with --resume"),
    ):
        r = subprocess.run(
            [sys.executable, "-m", "rig.cli", "sweep", "--resume", str(done), *extra],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 2, (extra, r.stdout, r.stderr)
        assert "study refused: " + said in r.stderr, r.stderr
    assert list(done.iterdir()) == [] and not (tmp_path / "elsewhere").exists()


def test_local_study_matches_a_plain_rig_run(tmp_path):
    out = tmp_path / "local"
    res = run_sweep(_study(tmp_path), out, workers=2)
    assert res["ran"] == 2 and res["failed"] == 0
    df = pd.read_parquet(out / "points.parquet")
    assert len(df) == 2 and set(df["param.wall.stiffness"]) == {1e4, 1e5}
    assert (df["stop_reason"] != "").all() and "wall_s" in df and "seed" in df
    assert df["cycles"].dtype.kind == "i"
    # per-axis metrics are lists of floats, not JSON text (pandas reads them as arrays)
    assert [len(v) for v in df["tracking_rms_m"]] == [2, 2]
    assert all(isinstance(float(x), float) for v in df["tracking_rms_m"] for x in v)
    assert (out / "figures" / "force_rms_error_N.png").is_file()
    (row,) = [r for r in res["rows"] if r["param.wall.stiffness"] == 1e4]
    # the same settings through plain `rig run` (its own virtual rig process, udp_multicast):
    # the default rig with the point's wall stiffness (the default rig's is 1e3 N/m, issue 11)
    plain = tmp_path / "plain"
    rig_toml = tmp_path / "wall_1e4.toml"
    rig_toml.write_text("[wall]\nstiffness = 1e4\n")
    for attempt in range(2):
        r = subprocess.run(
            [sys.executable, "-m", "rig.cli", "run", "--mode", "lockstep", "--rate", "1000",
             "--duration", "2", "--seed", "1", "--out", str(plain), "--overwrite",
             "--set", "telemetry.enabled=false", "--virtual-config", str(rig_toml)],
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        m = json.loads((plain / "metrics.json").read_text())
        # a lockstep run over a process repeats its sample when a reply is lost; one whose
        # rig did not answer within the lockstep timeout (a machine loaded past 1 s) says so
        if not m["missed_samples"]:
            break
        assert attempt == 0, m
    impacts = m["force_overshoot_pct_per_impact"]
    assert row["force_overshoot_first_pct"] == impacts[0]
    assert row["force_overshoot_later_pct"] == (max(impacts[1:]) if len(impacts) > 1 else None)
    for k, v in _physics(row).items():
        if k.startswith("param.") or k in ("seed", "backend", "transport", *DERIVED_METRICS):
            continue
        assert m.get(k) == v or json.dumps(m.get(k)) == v, (k, m.get(k), v)


def _dask(processes, *args: str) -> subprocess.Popen:
    return processes.start(
        [sys.executable, "-m", "distributed.cli." + args[0], *args[1:]],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout_s=10.0,
    )  # fmt: skip


def test_the_same_study_on_a_scheduler_and_two_worker_processes(tmp_path, processes):
    """A study sent to a scheduler with no worker says so and waits; the workers that join
    then run it, with the same rows as on a local cluster."""
    port = free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    _dask(processes, "dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
          "--dashboard-address", "127.0.0.1:0")  # fmt: skip
    study = _study(tmp_path)
    notices: list[str] = []
    remote: dict = {}
    sweep = threading.Thread(target=lambda: remote.update(run_sweep(
        study, tmp_path / "remote", scheduler=address, figures=False, on_notice=notices.append,
    )), daemon=True)  # fmt: skip
    sweep.start()
    deadline = time.monotonic() + 60
    while not notices:
        assert sweep.is_alive() and time.monotonic() < deadline, "no notice of the missing worker"
        time.sleep(0.1)
    assert notices == [
        f"the scheduler at {address} has no worker yet: the points wait for one to join "
        f"(dask worker {address})"
    ]
    for _ in range(2):
        _dask(processes, "dask_worker", address, "--nthreads", "1", "--nworkers", "1",
              "--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0")  # fmt: skip
    sweep.join(timeout=300)
    assert not sweep.is_alive(), "the study did not end once the workers joined"
    local = run_sweep(study, tmp_path / "local", workers=1, figures=False)
    assert [_physics(r) for r in remote["rows"]] == [_physics(r) for r in local["rows"]]


def test_a_killed_study_resumes_without_losing_or_repeating_a_point(tmp_path, processes):
    study = _study(tmp_path, SMALL.replace("values = [1000]", "values = [250, 500, 1000]"))
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "rig.cli", "sweep", str(study), "--out", str(out),
           "--workers", "1"]  # fmt: skip
    proc = processes.start(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        while len(list((out / "rows").glob("*.json"))) < 2:
            assert proc.poll() is None and time.monotonic() < deadline, "no rows came"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)  # the rig sweep process itself
        proc.wait(10)
    finally:
        # its local cluster's worker processes are in its session: not left behind
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    before = {f.name: f.read_bytes() for f in (out / "rows").glob("*.json")}
    assert 2 <= len(before) < 6
    r = subprocess.run(
        [sys.executable, "-m", "rig.cli", "sweep", "--resume", str(out), "--workers", "1"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = read_rows(out)
    ids = [row["point_id"] for row in rows]
    assert len(ids) == len(set(ids)) == 6
    for name, data in before.items():  # the finished rows are untouched
        assert (out / "rows" / name).read_bytes() == data
    df = pd.read_parquet(out / "points.parquet")
    assert sorted(df["point_id"]) == sorted(ids)


def _heartbeat_records_kept() -> tuple[bool, bool]:
    """In a worker: would its logger keep the failed-heartbeat record, and another ERROR?"""
    import logging

    from rig.studies.local_worker import HEARTBEAT_FAILED

    log = logging.getLogger("distributed.worker")

    def kept(msg: str) -> bool:
        return bool(log.filter(log.makeRecord(log.name, logging.ERROR, __file__, 0, msg, (), None)))

    return kept(HEARTBEAT_FAILED), kept("Compute Failed")


def test_local_workers_drop_only_the_heartbeat_race_message():
    """The local cluster's workers drop the record of the heartbeat that races the cluster's close
    (it put tracebacks on the terminal of an interrupted study) and keep the others."""
    from dask.distributed import Client

    from rig.studies.sweep import _Interrupts, _local_cluster

    cluster = _local_cluster(1, _Interrupts())
    try:
        with Client(cluster) as client:
            assert list(client.run(_heartbeat_records_kept).values()) == [(False, True)]
    finally:
        cluster.close()


def test_points_parquet_keeps_per_axis_lists_as_lists(tmp_path):
    """A per-axis metric (a list of numbers, NaN or inf as None) is a list<double> column;
    records (a list of dicts) stay JSON text."""
    from rig.studies.point import _scalar
    from rig.studies.sweep import write_points_parquet

    rows = [
        {"point_id": "a", "m": _scalar([1.0, float("nan")]), "r": _scalar([{"axis": 1}])},
        {"point_id": "b", "m": _scalar((2, 3.5)), "r": None},
        {"point_id": "c", "m": None, "r": _scalar([{"axis": 2}])},
    ]
    for row in rows:
        row["lateness_p99_us"] = _scalar(float("nan"))  # none has it: the null type, not text
    import pyarrow.parquet as pq

    table = pq.read_table(write_points_parquet(tmp_path, rows))
    import pyarrow as pa

    m_type = table.schema.field("m").type
    assert pa.types.is_list(m_type) and m_type.value_type == pa.float64()
    assert table.column("m").to_pylist() == [[1.0, None], [2.0, 3.5], None]
    assert pa.types.is_null(table.schema.field("lateness_p99_us").type)
    r = table.column("r").to_pylist()
    assert json.loads(r[0]) == [{"axis": 1}] and r[1] is None


def test_faults_are_json_text_in_every_study_none_or_some(tmp_path):
    """A study where no point had a fault wrote ``faults`` as list<double> (an empty list read
    as a list of numbers), one with faults as JSON text: the column's type changed with the
    results. It is JSON text either way."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from rig.studies.point import _scalar
    from rig.studies.sweep import write_points_parquet

    for faults in ([[], []], [[], ["stop: limit: |F1| = 40.03 N > 40.0 N"]]):
        rows = [{"point_id": str(i), "faults": _scalar(f, "faults")} for i, f in enumerate(faults)]
        out = tmp_path / str(len(faults[1]))
        out.mkdir()
        table = pq.read_table(write_points_parquet(out, rows))
        assert pa.types.is_string(table.schema.field("faults").type)
        assert [json.loads(x) for x in table.column("faults").to_pylist()] == faults
    assert _scalar([], "impact_times_s") == []  # a list of numbers that may be empty stays one
