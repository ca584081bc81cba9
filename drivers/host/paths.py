"""Whether a file can be written where a command is told to write it, asked before any work;
and a file written whole or not at all."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any


def replace_file(path: Path | str, write: Callable[[Path], Any]) -> Path:
    """``write(tmp)`` to a hidden file beside ``path`` (``.NAME.PID.tmp``: a writer that goes by
    the suffix must be told the format), then rename it to ``path``: never a partial file under
    the name asked for (a disk that fills part way leaves the old file, or none). An
    :class:`OSError` is raised with ``path`` as its filename, the temporary file removed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.filename != str(path):
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    return path


def why_unwritable(path: Path | str) -> str | None:
    """Why the file ``path`` cannot be written (None if it can): it is a directory; its directory
    does not exist, is not a directory or is not writable; it exists and is not writable.
    Nothing is created here."""
    p = Path(path)
    parent = p.parent
    if p.is_dir():
        return f"cannot write {p}: it is a directory"
    if not parent.exists():
        return f"cannot write {p}: the directory {parent} does not exist"
    if not parent.is_dir():
        return f"cannot write {p}: {parent} is not a directory"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot write {p}: the directory {parent} is not writable"
    if p.exists() and not os.access(p, os.W_OK):
        return f"cannot write {p}: the file is not writable"
    return None


def why_no_directory(path: Path | str) -> str | None:
    """Why the directory ``path`` cannot be written into or made with its parents (None if it
    can): it exists and is not a directory or not writable, or its nearest existing ancestor
    is not a writable directory. Nothing is created here."""
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            return f"cannot use {p} as a directory: it is a file"
        if not os.access(p, os.W_OK | os.X_OK):
            return f"cannot write into {p}: the directory is not writable"
        return None
    above = p.parent
    while not above.exists() and above != above.parent:
        above = above.parent
    if not above.is_dir():
        return f"cannot make {p}: {above} is not a directory"
    if not os.access(above, os.W_OK | os.X_OK):
        return f"cannot make {p}: the directory {above} is not writable"
    return None
