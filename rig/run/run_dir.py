"""The run directory (``runs/<timestamp>[-N]`` or ``--out DIR``): made new for each run, never
written into when it already holds one, and cleaned of what a run that failed to start wrote
(docs/design.md §7: nothing recorded is lost, nothing half-made is left)."""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import json
import os
import re
from pathlib import Path

from rig.errors import RunDirectoryError

__all__ = [
    "PREVIOUS_RUN_DIR",
    "RUN_EXPORTS",
    "RUN_FILES",
    "claim_out_dir",
    "default_out_dir",
    "dir_listing",
    "directory_refusal",
    "discard_failed_start",
    "drop_previous_run",
    "hold_run_dir",
    "make_out_dir",
    "recording_now",
    "release_run_dir",
    "restore_previous_run",
]


def directory_refusal(path: Path) -> str | None:
    """Why ``path`` cannot be an output directory, found without creating anything (None if
    nothing is in the way): it, or the nearest of its parents that exists, is not a directory.
    The parents that do not exist are created with it (:func:`make_out_dir`)."""
    p = Path(path)
    if p.exists():
        return None if p.is_dir() else "exists and is not a directory"
    above = p.parent
    while not above.exists() and above != above.parent:
        above = above.parent
    return None if above.is_dir() else f"{above} is not a directory"


def make_out_dir(path: Path) -> Path:
    """Create output directory ``path`` and its parents (an existing one is kept);
    :class:`rig.errors.RunDirectoryError` saying why when it cannot be (a file in the way, a
    directory not writable, /proc), not the ``OSError`` of a traceback."""
    p = Path(path)
    why = directory_refusal(p)
    if why is None:
        try:
            p.mkdir(parents=True, exist_ok=True)
            return p
        except OSError as exc:
            why = f"cannot be created ({exc.strerror or exc})"
    raise RunDirectoryError(why)


#: the run directories this process records into, with the descriptor that holds each one's lock
_HELD: dict[Path, int] = {}


def hold_run_dir(out_dir: Path) -> None:
    """Mark ``out_dir`` as recorded into by this process until :func:`release_run_dir`: an
    exclusive ``flock(2)`` on the directory, which the kernel drops when the process ends,
    however it ends (SIGKILL too), so a directory is never taken for a live run's after its
    process died. :class:`rig.errors.RunDirectoryError` when another process holds it (a run
    still recording there); a directory it cannot open (the writes that follow say what is
    wrong with it), or a file system without ``flock``: nothing is held or checked."""
    key = Path(out_dir).resolve()
    if key in _HELD:
        return
    try:
        fd = _locked(key, fcntl.LOCK_EX)
    except BlockingIOError:
        raise RunDirectoryError(
            f"--out {out_dir}: {_recorder(key)} is recording into it now; nothing is "
            "overwritten: wait for that run to end, or choose another directory"
        ) from None
    if fd is not None:
        _HELD[key] = fd


def release_run_dir(out_dir: Path) -> None:
    """The run has ended: drop the lock :func:`hold_run_dir` took (nothing if none)."""
    fd = _HELD.pop(Path(out_dir).resolve(), None)
    if fd is not None:
        os.close(fd)


def recording_now(path: Path) -> str | None:
    """Who is recording into run directory ``path`` now ("rig run (pid N)": another process
    holds its :func:`hold_run_dir` lock), or None (nobody, this process, not a directory)."""
    key = Path(path).resolve()
    if key in _HELD:
        return None
    try:
        fd = _locked(key, fcntl.LOCK_SH)
    except BlockingIOError:
        return _recorder(key)
    if fd is not None:
        os.close(fd)  # and with it the shared lock just taken
    return None


def _locked(directory: Path, op: int) -> int | None:
    """A descriptor of ``directory`` holding ``flock`` ``op`` (without waiting); None where it
    cannot be opened or locked at all; :class:`BlockingIOError` when another process holds
    a lock that conflicts."""
    try:
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, op | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if isinstance(exc, BlockingIOError):
            raise
        return None
    return fd


def _recorder(run_dir: Path) -> str:
    """The process recording into ``run_dir``, as its ``pids.json`` names it."""
    try:
        pid = json.loads((run_dir / "pids.json").read_text())["rig_run"]
    except (OSError, ValueError, KeyError, TypeError):
        return "another rig run"
    return f"rig run (pid {pid})"


def default_out_dir(base: Path = Path("runs")) -> Path:
    """A new, empty run directory ``base/<YYYYmmdd-HHMMSS>[-N]``, created here (atomically:
    two runs started in the same second get different directories); not held: the run that
    records into it holds it (:func:`hold_run_dir`; the TUI makes one for a ``rig run`` child)."""
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base.mkdir(parents=True, exist_ok=True)
    for n in range(1000):
        path = base / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise RunDirectoryError(f"no free run directory name under {base} for {stamp}")


#: the file ``rig export`` writes into a run directory, by format (:mod:`rig.results.export`)
RUN_EXPORTS = {"csv": "run.csv", "parquet": "run.parquet", "control-dat": "control.dat"}
#: the table ``rig report --thesis`` writes into a run directory (:mod:`rig.results.thesis_compare`)
THESIS_COMPARE_FILE = "thesis_compare.json"

#: what a run, and ``rig export`` of it, write into its directory (beside its figures,
#: ``*.png``): what ``--overwrite`` removes of the run before, so nothing of it mixes with the new
#: one (its logs are appended to, its exports would describe the old run)
RUN_FILES = (
    "run.mcap",
    "config.toml",
    "metrics.json",
    "pids.json",
    "loop.log",
    "virtual_hw.log",
    THESIS_COMPARE_FILE,
    *RUN_EXPORTS.values(),
)


#: the original logs ``rig recover`` keeps beside the one it rewrote: ``run.mcap.orig``,
#: ``run.mcap.orig-1``, ... (rig.results.recover)
_RECOVERED_ORIGINAL = re.compile(r"run\.mcap\.orig(-\d+)?")


def of_the_run(name: str) -> bool:
    """Whether a file of a run directory is the run's: :data:`RUN_FILES`, its figures
    (``*.png``) and the originals ``rig recover`` kept; what ``--overwrite`` sets aside."""
    return name in RUN_FILES or name.endswith(".png") or bool(_RECOVERED_ORIGINAL.fullmatch(name))


#: where ``--overwrite`` keeps the run it replaces until the new one has started (inside the
#: run directory: a rename on the same file system); a run that fails to start puts it back
PREVIOUS_RUN_DIR = ".previous-run"


def claim_out_dir(out_dir: Path, overwrite: bool = False) -> Path:
    """``out_dir`` made ready for a run: created if missing; an existing directory that is not
    empty is refused (:class:`rig.errors.RunDirectoryError`) unless ``overwrite``, which moves
    the run it holds (:data:`RUN_FILES` and the figures) into :data:`PREVIOUS_RUN_DIR` and
    keeps any other file. :func:`drop_previous_run` deletes it once the new run has started,
    :func:`restore_previous_run` puts it back if the new run does not start; a process killed
    in between leaves it there, so the old run is never lost. The directory is held
    (:func:`hold_run_dir`) before anything in it is touched: one that a live run records into
    is refused, with or without ``overwrite``."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise RunDirectoryError(f"--out {out_dir} exists and is not a directory")
    if out_dir.is_dir():
        hold_run_dir(out_dir)
    try:
        if out_dir.is_dir() and any(out_dir.iterdir()):
            if not overwrite:
                raise RunDirectoryError(
                    f"--out {out_dir} already holds a run (or other files); nothing is "
                    "overwritten: choose another directory, or give --overwrite"
                )
            _set_previous_run_aside(out_dir)
        try:
            made = make_out_dir(out_dir)
        except RunDirectoryError as exc:
            raise RunDirectoryError(f"--out {out_dir}: {exc}") from None
        hold_run_dir(made)
    except RunDirectoryError:
        release_run_dir(out_dir)
        raise
    return made


def _set_previous_run_aside(out_dir: Path) -> None:
    """``--overwrite``: the run ``out_dir`` holds into :data:`PREVIOUS_RUN_DIR`."""
    aside = out_dir / PREVIOUS_RUN_DIR
    if aside.exists():
        raise RunDirectoryError(
            f"--overwrite: {aside} holds a run that an earlier --overwrite set aside and "
            "did not finish with (its process was killed); move it or remove it first"
        )
    old = [p for p in out_dir.iterdir() if of_the_run(p.name) and p.is_file()]
    try:
        aside.mkdir()
        for p in old:
            p.rename(aside / p.name)
    except OSError as exc:
        restore_previous_run(out_dir)
        raise RunDirectoryError(f"--overwrite: cannot set the old run aside: {exc}") from exc


def drop_previous_run(out_dir: Path) -> None:
    """The new run has started: delete the run ``--overwrite`` set aside (if any)."""
    import shutil

    aside = Path(out_dir) / PREVIOUS_RUN_DIR
    if aside.is_dir() and not aside.is_symlink():
        shutil.rmtree(aside, ignore_errors=True)


def restore_previous_run(out_dir: Path) -> list[str]:
    """The new run did not start: put back the run ``--overwrite`` set aside, over what the
    failed start wrote under the same names; returns the names put back."""
    aside = Path(out_dir) / PREVIOUS_RUN_DIR
    back: list[str] = []
    if not aside.is_dir() or aside.is_symlink():
        return back
    for p in sorted(aside.iterdir()):
        with contextlib.suppress(OSError):
            p.replace(Path(out_dir) / p.name)
            back.append(p.name)
    with contextlib.suppress(OSError):
        aside.rmdir()
    return back


def dir_listing(out_dir: Path) -> dict[str, int]:
    """The entries of ``out_dir`` with their modification times [ns] ({} if it does not exist):
    what was there before a run, for :func:`discard_failed_start`."""
    try:
        return {p.name: p.lstat().st_mtime_ns for p in Path(out_dir).iterdir()}
    except OSError:
        return {}


def discard_failed_start(out_dir: Path, before: dict[str, int]) -> list[str]:
    """Remove what a run that failed to start (its loop never ran a cycle) wrote into
    ``out_dir``: every entry that is not in ``before`` (:func:`dir_listing` taken before the
    run) or was modified since; then the directory itself if nothing else is left in it. What
    was there before is kept. Returns the names removed (the directory last, as ``"."``)."""
    import shutil

    out_dir = Path(out_dir)
    removed: list[str] = []
    for name, mtime in sorted(dir_listing(out_dir).items()):
        if before.get(name) == mtime:
            continue
        p = out_dir / name
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(name)
    with contextlib.suppress(OSError):
        out_dir.rmdir()  # only if empty
        removed.append(".")
    return removed
