"""Which run log a command reads, and where its outputs may go.

``rig report``, ``rig export`` and ``rig recover`` take a run directory (its ``run.mcap``) or a
log file by name, and read exactly that: ``rig export mix/realtime_run.mcap`` reads
``realtime_run.mcap``, never the ``run.mcap`` beside it. A path that is not a run log is refused
with :class:`rig.errors.RunLogError` naming it and saying why -- no such file or directory, a
directory without ``run.mcap``, a file that cannot be read, a file that is not an MCAP file (it
does not begin with the MCAP magic), an MCAP file that holds no rig run, the log of a run that
is still recording (its ``rig run`` holds the directory: :func:`rig.run.run_dir.hold_run_dir`)
-- never with a traceback. Output paths are checked the same way before anything is written.
"""

from __future__ import annotations

import os
from pathlib import Path

from drivers.host.paths import why_unwritable
from rig.errors import RunLogError
from rig.run.run_dir import recording_now
from rig.run.runlog import CONFIG_TOPIC, CYCLE_TOPIC
from rig.run.runlog_reader import RunData, read_run

#: the 8 bytes every MCAP file begins with (MCAP spec, "Magic")
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: the log's file name in a run directory
RUN_LOG = "run.mcap"


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def run_log_path(path: Path | str) -> Path:
    """The run log ``path`` names: ``path/run.mcap`` for a directory, else the file itself,
    checked to exist, to be readable and to begin with the MCAP magic. Raises
    :class:`rig.errors.RunLogError` otherwise (the message names the path)."""
    p = Path(path)
    if p.is_dir():
        log = p / RUN_LOG
        if not log.exists():
            raise RunLogError(f"no {RUN_LOG} in {p} (give the run directory or its log file)")
    elif p.exists():
        log = p
    else:
        raise RunLogError(f"{p}: no such file or directory")
    if log.is_dir():
        raise RunLogError(f"{log} is a directory, not a run log")
    try:
        with open(log, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RunLogError(f"cannot read {log}: {_why(exc)}") from None
    if not head:
        raise RunLogError(f"{log} is empty: not an MCAP file")
    if head != MCAP_MAGIC:
        raise RunLogError(f"{log} is not an MCAP file (it does not begin with the MCAP magic)")
    who = recording_now(log.parent)
    if who is not None:
        raise RunLogError(
            f"{log} is being recorded now by {who}: wait for the run to end (it writes its own "
            "metrics.json and figures; rig recover is for a run whose process was killed)"
        )
    return log


def read_run_log(path: Path | str) -> tuple[Path, RunData]:
    """:func:`run_log_path` and the run it holds (:func:`rig.run.runlog_reader.read_run`, which
    reads a killed run's log up to its last flush). An MCAP file with neither a ``/rig/config``
    nor a ``/rig/cycle`` channel, or one that cannot be read past its header, is not a rig run:
    :class:`rig.errors.RunLogError`."""
    log = run_log_path(path)
    try:
        run = read_run(log)
    except OSError as exc:
        raise RunLogError(f"cannot read {log}: {_why(exc)}") from None
    except ValueError as exc:  # a message that is not the JSON the rig writes
        raise RunLogError(f"{log} is unreadable as a rig run log: {exc}") from None
    if run.config_toml is None and not run.columns and not run.events:
        raise RunLogError(
            f"{log} holds no rig run (an MCAP file without the {CONFIG_TOPIC} and "
            f"{CYCLE_TOPIC} channels, or nothing readable after its header)"
        )
    return log, run


def output_file(path: Path | str, default_name: str) -> Path:
    """The file an output goes to: ``path`` itself, or ``path/default_name`` if ``path`` is an
    existing directory. Its directory must exist and be writable, and the file must not be a
    directory: :class:`rig.errors.RunLogError` otherwise (nothing is created here). A ``path``
    that ends in a separator (``out/``) names a directory, which must exist."""
    p = Path(path)
    if str(path).endswith(("/", os.sep)) and not p.is_dir():
        raise RunLogError(f"cannot write into {path}: no such directory")
    if p.is_dir():
        p = p / default_name
    why = why_unwritable(p)
    if why is not None:
        raise RunLogError(why)
    return p


def output_dir(path: Path | str) -> Path:
    """A directory outputs go to, created (with its parents) if missing; one that cannot be
    made, or a file in the way, is :class:`rig.errors.RunLogError`."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise RunLogError(f"cannot write into {p}: it is a file, not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunLogError(f"cannot make the directory {p}: {_why(exc)}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise RunLogError(f"cannot write into {p}: the directory is not writable")
    return p


__all__ = ["MCAP_MAGIC", "RUN_LOG", "output_dir", "output_file", "read_run_log", "run_log_path"]
