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


def test_a_figure_that_cannot_be_written_is_one_line_not_a_traceback(tmp_path):
    """A write that fails midway (a full disk; here a directory in the figure's place, the
    same OSError path) ends ``rig simulate`` and ``rig report --thesis`` with one line naming
    the file, exit status 1: they printed tracebacks."""
    sim = tmp_path / "appB"
    (sim / "fig_B1_cost_vs_zeta.png").mkdir(parents=True)
    r = rig("simulate", "appB", "--out", str(sim), cwd=tmp_path)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert (
        r.stderr.strip()
        .splitlines()[-1]
        .startswith(
            f"simulation failed: cannot write {sim / 'fig_B1_cost_vs_zeta.png'}: Is a directory"
        )
    ), r.stderr

    run = tmp_path / "run"
    r = rig("run", "--backend", "sim", "--mode", "lockstep", "--duration", "1", "--quiet",
            "--no-figures", "--no-telemetry", "--out", str(run), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rep = tmp_path / "rep"
    (rep / "thesis_fig5_5.png").mkdir(parents=True)
    r = rig("report", str(run), "--thesis", "--out", str(rep), cwd=tmp_path)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip() == (
        f"rig report: cannot write {rep / 'thesis_fig5_5.png'}: Is a directory"
    ), r.stderr
