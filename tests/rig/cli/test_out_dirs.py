"""An output directory that cannot be made (a file in the way, /proc) is refused in one line,
exit status 2, by every command that writes one: never a traceback, nothing run or written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def rig(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rig.cli", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["run", "--backend", "sim", "--mode", "lockstep", "--duration", "1", "--out", "{f}/sub"],
         "run refused: --out {f}/sub: {f} is not a directory"),
        (["run", "--backend", "sim", "--mode", "lockstep", "--duration", "1", "--out", "/proc/x"],
         "run refused: --out /proc/x: cannot be created"),
        (["simulate", "ch4", "--out", "/proc/x"], "--out /proc/x: cannot be created"),
        (["simulate", "ch4", "--out", "{f}/sub"], "--out {f}/sub: {f} is not a directory"),
        (["sweep", str(ROOT / "rig/studies/delay.toml"), "-o", "{f}"],
         "study refused: -o {f}: exists and is not a directory"),
        (["sweep", str(ROOT / "rig/studies/delay.toml"), "-o", "/proc/x"],
         "study refused: -o /proc/x: cannot be created"),
    ],
)  # fmt: skip
def test_an_output_directory_that_cannot_be_made_is_refused_in_one_line(tmp_path, argv, said):
    f = tmp_path / "a_file"
    f.write_text("not a directory\n")
    r = rig(*(a.format(f=f) for a in argv), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert said.format(f=f) in " ".join(r.stderr.split()), r.stderr
    assert "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing else written
