"""The TUI's ``rig run`` child (rig.tui.runs.RunController): a run that ``rig run`` refuses
leaves no run directory, as a refused ``rig run`` leaves none."""

from __future__ import annotations

from rig.run.run_dir import default_out_dir
from rig.tui.runs import RunController


def test_a_refused_run_leaves_no_run_directory(tmp_path):
    runner = RunController()
    out = default_out_dir(tmp_path / "runs")
    runner.start(["--duration", "-5"], out)
    try:
        assert runner.wait(60) == 2
    finally:
        runner.kill()
    runner._reader.join(10)  # the output read to its end
    assert any("run.duration_s = -5.0" in ln for ln in runner.lines), list(runner.lines)
    assert runner.discard_refused() and not out.exists() and runner.out_dir is None


def test_a_run_that_wrote_something_keeps_its_directory(tmp_path):
    runner = RunController()
    out = default_out_dir(tmp_path / "runs")
    (out / "notes.txt").write_text("an operator's file\n")
    runner.start(["--duration", "-5"], out)
    try:
        assert runner.wait(60) == 2
    finally:
        runner.kill()
    assert not runner.discard_refused() and (out / "notes.txt").is_file()
