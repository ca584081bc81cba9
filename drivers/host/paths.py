"""Whether a file can be written where a command is told to write it, asked before any work."""

from __future__ import annotations

import os
from pathlib import Path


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
