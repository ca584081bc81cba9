"""``rig sweep``: the points of a study run in parallel on Dask (``dask.distributed``).

By default on a ``LocalCluster`` sized to the machine (one single-threaded worker process per
CPU, on loopback); ``scheduler="tcp://HOST:PORT"`` sends the same study to a running Dask cluster
(``dask scheduler``, ``dask worker tcp://HOST:PORT``) with no change. Dask schedules, retries and
moves the work; this module only submits the points and writes down what comes back.

The study directory::

    study.toml        the study as given (``--resume`` reads it back), and study.json (quick, ids)
    rows/<id>.json    one row per finished point, written atomically as it arrives
    points.parquet    every row (rebuilt from rows/ whenever the study stops)
    points/<id>/      each point's run directory (metrics.json, config.toml; run.mcap if kept)
    figures/          see :mod:`rig.studies.figures`

A killed study resumes with ``resume=True``: the points whose row exists are not run again, so
every point is in points.parquet exactly once and the finished rows are untouched. Ctrl-C
(taken by this process; the local cluster's worker processes never see it) cancels what is
queued, closes the cluster, keeps what is done, and rebuilds points.parquet.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from drivers.host.paths import replace_file
from drivers.host.ports import is_host_port
from rig.errors import ConfigError, RunDirectoryError
from rig.run.run_dir import directory_refusal, make_out_dir
from rig.studies.point import run_point
from rig.studies.study import Study, load_study, rig_data

__all__ = [
    "SCHEDULER_CONNECT_TIMEOUT_S",
    "check_scheduler_address",
    "check_workers",
    "read_rows",
    "run_sweep",
    "write_points_parquet",
]


def _specs(study: Study, out: Path, keep_logs: bool) -> list[dict[str, Any]]:
    specs = []
    for p in study.points:
        rig = rig_data(study.experiment(p), p.rig_overrides) if p.rig_overrides else None
        specs.append({
            "id": p.id, "params": p.params, "base": str(study.base) if study.base else None,
            "sets": [*study.sets, *p.experiment_sets], "rig": rig,
            "dir": str(out / "points" / p.id), "keep_logs": keep_logs,
        })  # fmt: skip
    return specs


def _write_row(out: Path, row: dict[str, Any]) -> None:
    rows = out / "rows"
    rows.mkdir(exist_ok=True)
    text = json.dumps(row, default=str)
    replace_file(rows / f"{row['point_id']}.json", lambda tmp: tmp.write_text(text))


def read_rows(out: Path) -> list[dict[str, Any]]:
    """Every finished point's row, in a stable order (by point id)."""
    return [json.loads(f.read_text()) for f in sorted((out / "rows").glob("*.json"))]


def write_points_parquet(out: Path, rows: list[dict[str, Any]]) -> Path:
    """``points.parquet`` from the rows (columns: the union of their keys; booleans, integers,
    floats, lists of floats for per-axis metrics, text for anything else; a column no row has
    a value in is of the null type)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    cols = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if not kinds:  # no point has a value (lateness in lockstep): no type to claim
            cols[k] = pa.nulls(len(vals))
        elif kinds <= {bool}:
            cols[k] = pa.array(vals, pa.bool_())
        elif kinds and kinds <= {int}:
            cols[k] = pa.array(vals, pa.int64())
        elif kinds and kinds <= {int, float}:
            cols[k] = pa.array([None if v is None else float(v) for v in vals], pa.float64())
        elif kinds == {list}:  # per-axis metrics: lists of floats (None where not finite)
            cols[k] = pa.array(vals, pa.list_(pa.float64()))
        else:
            cols[k] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    return replace_file(out / "points.parquet", lambda tmp: pq.write_table(pa.table(cols), tmp))


#: how long a ``--scheduler`` has to answer the first connection (Client's ``timeout``)
SCHEDULER_CONNECT_TIMEOUT_S = 10.0


def check_scheduler_address(address: str) -> str:
    """``address`` as given if it is a scheduler address ``tcp://HOST:PORT`` (``tls://`` too;
    no scheme is tcp, as Dask reads it); :class:`ConfigError` naming it otherwise."""
    scheme, sep, loc = address.rpartition("://")
    if (sep and scheme not in ("tcp", "tls")) or not is_host_port(loc):
        raise ConfigError(f"--scheduler {address!r} is not a scheduler address tcp://HOST:PORT")
    return address


def check_workers(workers: int | None) -> int | None:
    """``workers`` if it is None (one per CPU) or >= 1; :class:`ConfigError` otherwise."""
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be at least 1 (got {workers})")
    return workers


class _Interrupts:
    """Ctrl-C (SIGINT) while a study runs, taken only where it is harmless.

    Entered in the main thread whose SIGINT raises KeyboardInterrupt (Python's default), it
    raises KeyboardInterrupt only inside :meth:`allowed` blocks: plain waits (for the local
    cluster to start, for the next point). Anywhere else, e.g. inside a Dask call on this
    thread (one that Ctrl-C interrupts logs a traceback from Dask's event loop), the interrupt
    is held and raised on entering the next allowed block, so closing the cluster after an
    interrupt is not cut short by a second one. Elsewhere (another thread, SIGINT ignored or
    handled by the caller) it changes nothing."""

    def __init__(self) -> None:
        self.pending = False
        self._allowed = False
        self._old: Any = None

    def __enter__(self) -> _Interrupts:
        main = threading.current_thread() is threading.main_thread()
        if main and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None
        if self.pending and exc[0] is None:
            self.pending = False
            raise KeyboardInterrupt

    def _handle(self, signum: int, frame: Any) -> None:
        if self._allowed:
            raise KeyboardInterrupt
        self.pending = True

    @contextlib.contextmanager
    def allowed(self) -> Iterator[None]:
        """A block that Ctrl-C interrupts (a held interrupt is raised on entering it)."""
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt
        self._allowed = True
        try:
            yield
        finally:
            self._allowed = False


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread while the block runs (POSIX), and so in the threads it
    starts and in the processes those spawn."""
    can = hasattr(signal, "pthread_sigmask")
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if can else None
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _local_cluster(n: int, interrupts: _Interrupts) -> Any:
    """A ``LocalCluster`` of ``n`` single-threaded worker processes on loopback whose processes
    never see SIGINT: Ctrl-C at a terminal goes to the whole process group, and a worker it
    reaches dies with a traceback. The cluster is made by a thread started with SIGINT blocked,
    so its event loop thread, the threads that spawn (and respawn) the worker processes and the
    worker processes themselves keep it blocked; this process takes the interrupt and closes
    the cluster. Interrupted while the cluster starts, it waits for the start, closes the
    cluster and raises KeyboardInterrupt (no worker is left running). Each worker runs
    :mod:`rig.studies.local_worker` as it starts (the heartbeat that races the close is not
    logged)."""
    from multiprocessing import resource_tracker

    from dask.distributed import LocalCluster

    made: dict[str, Any] = {}

    def make() -> None:
        try:
            made["cluster"] = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, silence_logs=40, preload=["rig.studies.local_worker"],
            )  # fmt: skip
        except BaseException as exc:
            made["error"] = exc

    # the resource tracker process, started now if it is not running: multiprocessing starts
    # it on first use with SIGINT and SIGTERM blocked, then *unblocks* them in the calling
    # thread (CPython 3.11), which would be the cluster's event loop thread
    resource_tracker.ensure_running()
    with _sigint_blocked():
        thread = threading.Thread(target=make, name="rig sweep: local cluster", daemon=True)
        thread.start()
    try:
        with interrupts.allowed():
            thread.join()
    except KeyboardInterrupt:
        thread.join()
        if "cluster" in made:
            made["cluster"].close()
        raise
    if "error" in made:
        raise made["error"]
    return made["cluster"]


def _client(scheduler: str | None, workers: int | None, interrupts: _Interrupts) -> tuple[Any, Any]:
    """A Dask client of ``scheduler``, or of a new local cluster (returned too, to close).
    :class:`ConfigError` when no scheduler answers at ``scheduler``."""
    from dask.distributed import Client

    if scheduler:
        try:
            with interrupts.allowed():  # a wait of up to the timeout: Ctrl-C stops it
                return Client(scheduler, timeout=f"{SCHEDULER_CONNECT_TIMEOUT_S}s"), None
        except OSError:  # TimeoutError, connection refused, unknown host
            raise ConfigError(
                f"no Dask scheduler answered at {scheduler} within "
                f"{SCHEDULER_CONNECT_TIMEOUT_S:g} s"
            ) from None
    cluster = _local_cluster(workers or os.cpu_count() or 1, interrupts)
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def run_sweep(
    study_path: Path | str | None,
    out: Path,
    *,
    quick: bool = False,
    resume: bool = False,
    scheduler: str | None = None,
    workers: int | None = None,
    keep_logs: bool = False,
    figures: bool = True,
    on_progress: Callable[[int, int, int, int], None] | None = None,
    on_notice: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a study into ``out``; returns {"rows", "done", "failed", "ran", "out"}.

    ``on_progress(done, failed, left, total)`` is called once the study has started and as
    points finish; ``on_notice(text)`` with what the study waits for (a scheduler with no
    worker yet). Everything that can refuse the study does so with :class:`ConfigError`
    before anything is written (a new study leaves no directory, a resumed one is untouched):
    the study, ``out``, ``workers`` (>= 1, and not with ``scheduler``), the form of
    ``scheduler`` and whether a scheduler answers there within
    :data:`SCHEDULER_CONNECT_TIMEOUT_S`."""
    out = Path(out)
    check_workers(workers)
    if scheduler is not None:
        check_scheduler_address(scheduler)
        if workers is not None:
            raise ConfigError(
                "--workers sizes the local cluster; with --scheduler the points run on that "
                "cluster's own workers (dask worker ADDRESS --nworkers N)"
            )
    if resume:
        meta_path = out / "study.json"
        if not meta_path.is_file():
            raise ConfigError(f"{out} is not a study directory (no study.json)")
        meta = json.loads(meta_path.read_text())
        base = Path(meta["base"]) if meta.get("base") else None
        study = load_study(out / "study.toml", quick=meta["quick"], base=base)
        keep_logs = keep_logs or meta.get("keep_logs", False)
    else:
        if study_path is None:
            raise ConfigError("a study file is needed (or --resume DIR)")
        study = load_study(study_path, quick=quick)  # refused here, before anything runs
        why = directory_refusal(out)
        if why is not None:  # refused before any cluster starts
            raise ConfigError(f"-o {out}: {why}")
        if out.exists() and any(out.iterdir()):
            raise ConfigError(f"{out} exists and is not empty (use --resume {out} to go on)")
    done_ids = {r["point_id"] for r in read_rows(out)} if (out / "rows").is_dir() else set()
    specs = [s for s in _specs(study, out, keep_logs) if s["id"] not in done_ids]
    total = len(study.points)
    done = len(done_ids)
    failed = sum(1 for r in read_rows(out) if r.get("stop_reason") == "error") if done else 0
    ran = 0
    with _Interrupts() as interrupts:
        # the cluster first: a scheduler that does not answer refuses the study, nothing written
        client, cluster = _client(scheduler, workers, interrupts) if specs else (None, None)
        futures: list[Any] = []
        try:
            if not resume:
                try:
                    make_out_dir(out)
                except RunDirectoryError as exc:
                    raise ConfigError(f"-o {out}: {exc}") from None
                shutil.copyfile(study.path, out / "study.toml")
                (out / "study.json").write_text(json.dumps({
                    "name": study.name, "quick": quick, "keep_logs": keep_logs,
                    "base": str(study.base.resolve()) if study.base else None,
                    "points": [p.id for p in study.points],
                }, indent=1))  # fmt: skip
            if on_progress:
                on_progress(done, failed, total - done, total)
            if specs:
                from dask.distributed import as_completed

                if cluster is None and on_notice and not client.scheduler_info()["workers"]:
                    on_notice(f"the scheduler at {scheduler} has no worker yet: the points wait "
                              f"for one to join (dask worker {scheduler})")  # fmt: skip

                futures = [client.submit(run_point, s, key=f"point-{s['id']}-{time.time_ns()}",
                                         pure=False) for s in specs]  # fmt: skip
                # the results come with the futures (fetched on the client's event loop), so
                # waiting for the next one is a plain wait, where Ctrl-C is taken
                arrivals = as_completed(futures, with_results=True, raise_errors=False)
                while True:
                    with interrupts.allowed():
                        arrived = next(arrivals, None)
                    if arrived is None:
                        break
                    fut, result = arrived
                    if fut.status == "finished":
                        row = result
                    else:  # the worker itself died: still a row
                        exc = result[1] if isinstance(result, tuple) else result
                        sid = next(s for s in specs if fut.key.startswith(f"point-{s['id']}-"))
                        row = {"point_id": sid["id"], "stop_reason": "error",
                               "stop_message": f"worker: {type(exc).__name__}: {exc}",
                               **{f"param.{k}": v for k, v in sid["params"].items()}}  # fmt: skip
                    _write_row(out, row)
                    ran += 1
                    done += 1
                    failed += row.get("stop_reason") == "error"
                    if on_progress:
                        on_progress(done, failed, total - done, total)
        finally:  # a Ctrl-C meanwhile is held until the cluster is closed
            for f in futures:
                f.cancel()
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
            rows = read_rows(out) if (out / "rows").is_dir() else []
            if rows:
                write_points_parquet(out, rows)
    if figures and rows:
        from rig.studies.figures import study_figures

        study_figures(study, rows, out / "figures")
    return {"rows": rows, "done": done, "failed": failed, "ran": ran, "out": str(out)}
