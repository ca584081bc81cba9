"""Progress of long work (``rig calibrate``, ``rig simulate``, ``rig bench``, ``rig sweep``): a
Rich bar with an ETA on stderr when it is a terminal, plain lines when it is a pipe, never on
stdout (drivers.host.cli.ProgressBar)."""

from __future__ import annotations

import io
import os
import pty
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from rich.console import Console

from drivers.host.cli import ProgressBar

BIN = Path(sys.executable).parent
RIG = str(BIN / "rig")
PLAIN_LINE = re.compile(
    r"^.+: (\d+ %|\d+/\d+)(, .+)? \(elapsed \d+:\d\d:\d\d, ETA (\d+:\d\d:\d\d|-:--:--)\)$"
)


def piped(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [RIG, *argv], capture_output=True, text=True, timeout=300, cwd=cwd,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip


def on_a_terminal(*argv: str, cwd: Path, timeout: float = 300) -> tuple[int, str, str]:
    """``rig ARGV`` with stderr on a pseudo-terminal (read as it comes, so the child never blocks
    on it) and stdout on a pipe; returns (exit status, stdout, what the terminal received)."""
    master, slave = pty.openpty()
    env = {**os.environ, "COLUMNS": "120", "TERM": "xterm"}
    proc = subprocess.Popen(
        [RIG, *argv], stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, cwd=cwd,
        env=env,
    )  # fmt: skip
    os.close(slave)
    chunks: list[bytes] = []

    def read() -> None:
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed its end
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        reader.join(10)
        os.close(master)
    return proc.returncode, out.decode(), b"".join(chunks).decode(errors="replace")


def test_plain_progress_lines_and_counts():
    out = io.StringIO()
    console = Console(file=out, width=60)  # not a terminal: plain lines, never wrapped
    assert not console.is_terminal
    with ProgressBar("points", console=console, count=True, plain_interval_s=0.0) as bar:
        bar.update(0, total=10, detail="0 failed, 10 left")
        bar.update(3, detail="1 failed, 7 left")
        bar.print("a message among the lines")
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("points: 0/10, 0 failed, 10 left (elapsed 0:00:00, ETA -:--:--)")
    assert PLAIN_LINE.match(lines[1]) and lines[1].startswith("points: 3/10, 1 failed, 7 left")
    assert lines[2] == "a message among the lines"
    assert re.fullmatch(r"points: finished in \d+:\d\d:\d\d", lines[3])
    assert "\x1b" not in out.getvalue() and "\r" not in out.getvalue()
    out = io.StringIO()  # a resumed study: 40 of 100 done before, 5 more now
    with ProgressBar("points", console=Console(file=out), count=True, plain_interval_s=0.0,
                     done_before=40) as bar:  # fmt: skip
        bar.update(40, total=100)
        assert bar.eta_s() is None  # not 0:00:00: nothing done at this bar's rate yet
        bar._t0 -= 10.0  # 10 s of this bar's work
        bar.update(45)
        assert bar.eta_s() == pytest.approx(10.0 * 55 / 5, rel=0.01)
    assert out.getvalue().splitlines()[0].endswith("ETA -:--:--)")
    quiet = io.StringIO()
    with ProgressBar("x", 1.0, console=Console(file=quiet), enabled=False) as bar:
        bar.update(0.5)
    assert quiet.getvalue() == ""


@pytest.mark.slow
def test_simulate_reports_the_simulation_then_each_figure(tmp_path):
    """It sat at "figures 92 %" while it drew every figure: now each figure is a step."""
    from rig.config import read_toml, validate
    from rig.thesis import chapter3

    path = Path(__file__).parents[3] / "rig" / "scenarios" / chapter3.DEFAULT_CONFIG
    cfg = validate(chapter3.Config, {**read_toml(path), "stage": 1, "duration": 5.0})
    calls: list[tuple[float, str]] = []
    chapter3.run(cfg, tmp_path, lambda f, d: calls.append((f, d)))
    fractions = [f for f, _ in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    figures = [(f, d) for f, d in calls if "figure" in d]
    assert [d.rsplit(" ", 1)[-1] for _, d in figures] == ["(1/3)", "(2/3)", "(3/3)"]
    shares = [f for f, _ in figures]
    assert shares[0] == chapter3.SIMULATION_SHARE and shares == sorted(set(shares))
    assert shares[-1] < 1.0
    assert {p.name for p in tmp_path.glob("*.png")} == {"fig3_11.png", "fig3_12.png", "fig3_13.png"}


def test_simulate_progress_on_a_pipe_is_plain_lines_on_stderr(tmp_path):
    r = piped("simulate", "ch3", "--stage", "1", "--set", "duration=5", "--set", "figures=false",
              "--out", "o", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert lines and PLAIN_LINE.match(lines[0]) and lines[0].startswith("ch3 stage 1: "), lines
    assert re.fullmatch(r"ch3: finished in \d+:\d\d:\d\d", lines[-1]), lines
    assert "\x1b" not in r.stderr and "\r" not in r.stderr
    assert "ETA" not in r.stdout and "wrote o/metrics.json" in r.stdout


def test_calibrate_shows_a_bar_with_eta_on_a_terminal(tmp_path):
    """131 s of calibration used to show nothing: a bar with the signal, its steps, elapsed time
    and ETA, ending at 100 % (the rig time of every planned step is the work)."""
    rc, out, tty = on_a_terminal(
        "calibrate", "--backend", "sim", "--signals", "q1", "--out", "cal.toml", cwd=tmp_path
    )
    assert rc == 0, tty
    assert out.strip() == "cal.toml"  # stdout: only the file written
    assert "━" in tty and "ETA" in tty, tty
    assert re.search(r"calibrate q1 .*step \d/7", tty), tty
    assert "100%" in tty, tty
    assert (tmp_path / "cal.toml").is_file()


def test_calibrate_progress_on_a_pipe(tmp_path):
    r = piped("calibrate", "--backend", "sim", "--signals", "q1", "--out", "cal.toml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    progress = [ln for ln in r.stderr.splitlines() if PLAIN_LINE.match(ln)]
    assert progress and progress[0].startswith("calibrate q1: "), r.stderr
    assert re.match(r"calibrate q1: \d+ %, step 1/7 ", progress[0]), r.stderr
    assert re.search(r"^calibrate: finished in \d+:\d\d:\d\d$", r.stderr, re.M), r.stderr
    assert "\x1b" not in r.stderr and "\r" not in r.stderr


def test_bench_counts_its_measurements():
    """rig bench's bar: what runs now, measurements done of those planned (every doubled rate),
    then done; the plan of the default bench."""
    from rig.results.bench import _plan, run_bench

    calls: list[tuple[int, int, str]] = []
    run_bench([250.0], [], duration_s=0.1, max_rate=250.0, progress=lambda *a: calls.append(a))
    assert calls == [(0, 1, "protocol cost per cycle"), (1, 1, "done")]
    plan = _plan([250.0, 500.0, 1000.0], ["sim", "udp_multicast", "zenoh"], 16000.0,
                 (1000.0,), (1000.0,), (1000.0,))  # fmt: skip
    # sim: ping-pong, 7 rates 250..16000 Hz and their bare sleep loops, the live view at 1 kHz;
    # udp_multicast: ping-pong, 7 rates, the logger-thread, authentication and live-view points
    # at 1 kHz; zenoh: authentication and live view
    assert plan == {"": 1, "sim": 16, "udp_multicast": 11, "zenoh": 10}
