"""A snippet run twice in fresh interpreters on one empty numba cache: the compiled kernels'
one-line notice shows on the cold run only (drivers.host.kernels.compile_once)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def stderr_cold_then_warm(code: str, tmp_path: Path) -> tuple[str, str]:
    """stderr of ``code`` (logging at WARNING) on a cold numba cache, then on the warm one."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    setup = "import logging; logging.basicConfig(level=logging.WARNING);"
    out = []
    for _ in range(2):
        r = subprocess.run(
            [sys.executable, "-c", setup + code],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        out.append(r.stderr)
    return out[0], out[1]
