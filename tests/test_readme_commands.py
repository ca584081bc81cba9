"""Every command in README.md's shell code blocks is run here (issue 13, "Keep the README honest").

The README is parsed, not copied: each fenced block without a language (or ``sh``/``bash``/
``console``) is split into its commands (backslash continuations joined, trailing ``# ...``
comments and indentation dropped, whitespace folded). :func:`test_every_readme_command_is_run_here`
fails when a command is neither run by a test below (:data:`COVERED`, filled as the scenario
functions declare what they run) nor in :data:`SKIPPED` with its reason -- so a command added to
the README without a test fails the suite, and so does a test of a command the README no longer
has.

The commands run as the README writes them, in a temporary directory that looks like the
repository's root (``.venv``, ``rig``, ``virtual_hw``, ``benchmarks`` are symlinks to it; the
repository's ``.venv/bin`` leads PATH), through ``bash -c``, shortened where needed by options
*appended* to them (the last occurrence of an option wins): short durations (``--duration
0.5``), ``--no-telemetry`` (the default telemetry port 7447 is shared by every run on this
host), ``--no-figures`` where another command draws them, fewer signals for ``rig calibrate``,
a coarse grid for ``rig simulate appB``. The README's fixed multicast group/port and TCP ports
are replaced by free ones, and ``0.0.0.0`` by ``127.0.0.1`` (nothing listens beyond loopback);
``runs/<run>`` is a run directory made here; ``...`` in the message-authentication example is
the rig address of the example above it. A real-time run on a shared 2-core machine may stop
safely (exit 1) instead of ending normally: then the test asserts that it stopped with a
reason and its outputs at 0 V; every other command must exit 0 and leave what the README says
it leaves. Every process started here is stopped (SIGTERM, timeout, SIGKILL), also on failure.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from drivers.backends.carrier import free_udp_multicast_config
from drivers.host.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
VENV_BIN = ROOT / ".venv" / "bin"

#: README commands not run here, each with the reason (kept short)
SKIPPED: dict[str, str] = {
    "make test": "it is this suite (lint + pytest); CI runs it as .ci/run",
    ".venv/bin/rig calibrate --connect --can-channel 239.74.163.7 --can-port 43113 --operator "
    "console": "a person answers its prompts at a real rig; the scripted operator and the "
    "procedures are run above and in tests/calibration",
    ".venv/bin/rig tui": "a full-screen interactive app; tests/rig/tui drive it headless "
    "(textual Pilot), E-STOP included",
    # a study starts a Dask cluster and runs many lockstep runs (--quick: ~20-40 s);
    # tests/rig/studies/test_sweep.py runs studies locally, resumed after a SIGKILL, and on a
    # scheduler with two worker processes
    ".venv/bin/rig sweep rig/studies/stiffness_rate.toml --quick": "tests/rig/studies",
    ".venv/bin/rig sweep rig/studies/stiffness_rate.toml": "tests/rig/studies",
    ".venv/bin/rig sweep rig/studies/delay.toml -o studies/delay": "tests/rig/studies",
    ".venv/bin/rig sweep --resume studies/delay": "tests/rig/studies (a killed study resumed)",
    ".venv/bin/dask scheduler --host 127.0.0.1 --port 8786 &": "the scheduler + workers set-up "
    "is tests/rig/studies/test_sweep.py::test_the_same_study_on_a_scheduler_and_two_worker_"
    "processes (free ports, its own processes)",
    ".venv/bin/dask worker tcp://127.0.0.1:8786 --nworkers 2 --nthreads 1 &": "as above",
    ".venv/bin/rig sweep rig/studies/stiffness_rate.toml --scheduler tcp://127.0.0.1:8786": "as "
    "above",
}

#: README commands a scenario below runs (filled by :func:`runs`)
COVERED: dict[str, str] = {}

#: (wall-clock s, command) of every command run, printed at the end (``-s``); never asserted
TIMES: list[tuple[float, str]] = []

SHELL_LANGS = {"", "sh", "bash", "shell", "console"}
_FENCE = re.compile(r"^( *)```([^\n`]*)\n(.*?)^\1```[ \t]*$", re.M | re.S)


# --------------------------------------------------------------------------------------------
# the README's commands
# --------------------------------------------------------------------------------------------


def _strip_comment(line: str) -> str:
    """``line`` without a trailing shell comment (a ``#`` outside quotes, at the start or after
    whitespace)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line.rstrip()


def shell_blocks(text: str) -> list[str]:
    """The bodies of the fenced code blocks of ``text`` that hold shell commands."""
    return [m.group(3) for m in _FENCE.finditer(text) if m.group(2).strip() in SHELL_LANGS]


def block_with(text: str, needle: str, lang: str | None = None) -> str:
    """The body of the first fenced block of ``text`` (of language ``lang`` if given) that
    contains ``needle``, its indentation removed."""
    for m in _FENCE.finditer(text):
        if (lang is None or m.group(2).strip() == lang) and needle in m.group(3):
            indent = len(m.group(1))
            return "\n".join(ln[indent:] for ln in m.group(3).splitlines()) + "\n"
    raise AssertionError(f"README has no code block with {needle!r}")


def split_commands(block: str) -> list[str]:
    """The commands of a shell block: continuation lines joined, comments dropped, whitespace
    folded to single spaces."""
    out: list[str] = []
    pending = ""
    for raw in block.splitlines():
        line = raw.strip()
        pending = f"{pending} {line}" if pending else line
        if pending.endswith("\\"):
            pending = pending[:-1].rstrip()
            continue
        cmd = " ".join(_strip_comment(pending).split())
        pending = ""
        if cmd:
            out.append(cmd)
    return out


def readme_commands() -> list[str]:
    """Every command of README.md's shell blocks, in order."""
    text = README.read_text(encoding="utf-8")
    return [c for block in shell_blocks(text) for c in split_commands(block)]


def runs(*commands: str):
    """Declare the README commands a scenario runs (checked against the README)."""

    def mark(fn):
        for c in commands:
            assert c not in COVERED, f"{c!r} is run by {COVERED[c]} already"
            COVERED[c] = fn.__name__
        return fn

    return mark


# --------------------------------------------------------------------------------------------
# a directory that looks like the repository's root
# --------------------------------------------------------------------------------------------


class Workspace:
    """A temporary directory with the repository's ``.venv``, ``rig``, ``virtual_hw`` and
    ``benchmarks`` linked in, where README commands run through ``bash -c``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        for name in (".venv", "rig", "virtual_hw", "benchmarks"):
            (path / name).symlink_to(ROOT / name)
        self.env = dict(
            os.environ,
            PATH=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}",
            PYTHONUNBUFFERED="1",
            COLUMNS="200",
        )
        self.env.pop("CAN_CONFIG", None)

    def command(self, cmd: str, *extra: str, subs: dict[str, str] | None = None) -> str:
        """The shell text of README command ``cmd`` with ``subs`` applied and ``extra``
        options appended (quoted)."""
        for old, new in (subs or {}).items():
            assert old in cmd, (old, cmd)
            cmd = cmd.replace(old, new)
        return " ".join([cmd, *map(shlex.quote, extra)])

    def run(
        self,
        cmd: str,
        *extra: str,
        subs: dict[str, str] | None = None,
        ok: tuple[int, ...] = (0,),
        timeout: float = 300.0,
        cwd: Path | None = None,
    ) -> subprocess.CompletedProcess:
        """Run README command ``cmd`` (shortened by ``extra``); its exit status must be in
        ``ok``. The process group is killed if it outlasts ``timeout``."""
        text = self.command(cmd, *extra, subs=subs)
        t0 = time.monotonic()
        proc = subprocess.Popen(
            ["bash", "-c", text],
            cwd=cwd or self.path,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        try:
            out, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
            raise AssertionError(f"{text}\n  did not finish within {timeout} s:\n{out}") from None
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        assert proc.returncode in ok, f"{text}\n  exit {proc.returncode}:\n{out}"
        TIMES.append((time.monotonic() - t0, text))
        return subprocess.CompletedProcess(text, proc.returncode, out, "")

    def start(self, processes, cmd: str, *extra: str, subs: dict[str, str] | None = None):
        """Start README command ``cmd`` in the background (its output in a log file); returns
        (process, log path). Stopped by the ``processes`` fixture whatever happens."""
        text = self.command(cmd, *extra, subs=subs)
        log = self.path / f"bg-{len(list(self.path.glob('bg-*.log')))}.log"
        fh = open(log, "w")  # noqa: SIM115 - closed with the process below
        proc = processes.start(
            ["bash", "-c", f"exec {text}"],
            cwd=self.path,
            env=self.env,
            stdout=fh,
            stderr=subprocess.STDOUT,
            timeout_s=10.0,
        )
        fh.close()
        return proc, log

    def wait_for(self, proc, log: Path, text: str, timeout: float = 120.0) -> str:
        """Wait until ``log`` says ``text`` (the process must still be running)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            said = log.read_text(errors="replace")
            if text in said:
                return said
            assert proc.poll() is None, f"exited {proc.returncode} before {text!r}:\n{said}"
            time.sleep(0.1)
        raise AssertionError(f"no {text!r} within {timeout} s:\n{log.read_text()}")

    def new_run_dirs(self, before: set[str]) -> list[Path]:
        runs_dir = self.path / "runs"
        if not runs_dir.is_dir():
            return []
        return sorted(p for p in runs_dir.iterdir() if p.name not in before)

    def runs_now(self) -> set[str]:
        runs_dir = self.path / "runs"
        return {p.name for p in runs_dir.iterdir()} if runs_dir.is_dir() else set()


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    yield Workspace(tmp_path_factory.mktemp("readme"))
    for seconds, text in sorted(TIMES, reverse=True):
        print(f"{seconds:6.1f} s  {text}")


def free_udp() -> dict[str, str]:
    """The README's fixed udp_multicast group and port replaced by free ones."""
    free = free_udp_multicast_config()
    return {"239.74.163.7": free["channel"], "43113": str(free["port"])}


def assert_run(run_dir: Path, out: str) -> dict:
    """A run directory with its log and metrics; a run that did not end normally stopped
    safely with a reason (outputs at 0 V). Returns its metrics."""
    assert (run_dir / "run.mcap").is_file(), out
    m = json.loads((run_dir / "metrics.json").read_text())
    if m["stop_reason"] != "end":  # a real-time run on a shared machine: a safe stop
        assert m["stop_reason"] not in (None, "exception", "killed"), (m, out)
        assert m.get("outputs_zeroed") is True, (m, out)
        assert m.get("stop_message"), m
    else:
        assert m["cycles"] > 0, m
    return m


def run_ok(ws: Workspace, cmd: str, *extra: str, realtime: bool, **kw) -> dict:
    """A ``rig run`` README command in a new ``runs/<timestamp>`` directory (or its own
    ``--out``): exit 0, or 1 after a safe stop in real time. Returns its metrics."""
    before = ws.runs_now()
    r = ws.run(cmd, *extra, ok=(0, 1) if realtime else (0,), **kw)
    out_dir = re.search(r"run directory: (\S+)", r.stdout)
    assert out_dir, r.stdout
    run_dir = ws.path / out_dir.group(1)
    if "--out" not in cmd:
        assert run_dir in ws.new_run_dirs(before), (run_dir, r.stdout)
    m = assert_run(run_dir, r.stdout)
    assert r.returncode == (0 if m["stop_reason"] == "end" else 1), r.stdout
    return m


#: a short run; the virtual rig may take long to answer on a loaded machine (its first start in
#: a fresh checkout compiles its kernel), so the wait for its first sample is 60 s (default 20)
RUN_SHORT = ("--duration", "0.5", "--no-telemetry", "--no-figures", "--quiet",
             "--set", "backend.startup_timeout_s=60")  # fmt: skip


def parallel(*tasks):
    """Run the independent commands ``tasks`` (callables) two at a time -- this is a 2-core
    machine, and most of a command's time is its interpreter starting -- and return their
    results in order; a failure is raised (after the others have finished)."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = [pool.submit(task) for task in tasks]
        return [f.result() for f in futures]


# --------------------------------------------------------------------------------------------
# the coverage check
# --------------------------------------------------------------------------------------------


def test_every_readme_command_is_run_here():
    commands = readme_commands()
    assert len(commands) > 20, commands  # the parser found the blocks
    missing = [c for c in commands if c not in COVERED and c not in SKIPPED]
    assert not missing, (
        "README commands that no test runs (add them to tests/test_readme_commands.py, "
        f"or to SKIPPED with the reason): {missing}"
    )
    stale = [c for c in [*COVERED, *SKIPPED] if c not in commands]
    assert not stale, f"tests of commands the README no longer has: {stale}"


#: where the repository's own files live: a README path that starts so must exist
REPO_DIRS = (".ci/", "benchmarks/", "calibration/", "docs/", "drivers/", "rig/", "tests/",
             "virtual_hw/")  # fmt: skip


def readme_paths(text: str) -> list[str]:
    """The repository paths README prose names in backticks (outside code blocks): those that
    start with one of :data:`REPO_DIRS`, without placeholders (``<run>``, ``*``), with a
    pytest node id's ``::test`` or a ``:function`` cut off; MCAP topics (``/rig/cycle``) and
    Zenoh keys (``rig/telemetry/...``) are not files."""
    prose = _FENCE.sub("", text)
    out = []
    for span in re.findall(r"`([^`\s]+)`", prose):
        path = span.split(":")[0].rstrip(".,;")  # file.py::test, file.py:function
        if not path.startswith(REPO_DIRS) or any(ch in path for ch in "<>*[]{}=$"):
            continue
        if path.startswith(("rig/telemetry", "rig/rig1/")):  # Zenoh keys
            continue
        out.append(path)
    return sorted(set(out))


def test_every_path_the_readme_names_exists():
    """A README that cites a file (docs/design.md, a test, a study) cites one in the repo."""
    paths = readme_paths(README.read_text(encoding="utf-8"))
    assert "docs/design.md" in paths and len(paths) > 20, paths
    missing = [p for p in paths if not (ROOT / p).exists()]
    assert not missing, f"README names files the repository does not have: {missing}"


def test_the_parser_joins_continuations_and_drops_comments():
    block = 'a --x 1 \\\n    --y "# not a comment"   # a comment\n\n# only a comment\nb &  # bg\n'
    assert split_commands(block) == ['a --x 1 --y "# not a comment"', "b &"]


# --------------------------------------------------------------------------------------------
# the scenarios (in README order)
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
@runs("make run")
def test_make_run(ws):
    """``make run`` is ``rig run $(RUN_ARGS)`` after the set-up; here a short lockstep run on
    the sim backend (``rig run``'s own variants are run below; the venv exists:
    ``-o .venv/.installed`` keeps make from reinstalling it)."""
    out = ws.path / "runs" / "make-run"
    args = " ".join(["--backend", "sim", "--mode", "lockstep", *RUN_SHORT, "--out", str(out)])
    r = ws.run(
        "make run",
        f"RUN_ARGS={args}",
        subs={"make run": f"make -s -C {shlex.quote(str(ROOT))} -o .venv/.installed run"},
    )
    assert assert_run(out, r.stdout)["stop_reason"] == "end"


@pytest.mark.slow
@runs(
    ".venv/bin/rig simulate appB",
    ".venv/bin/rig simulate ch3 --stage 1",
    ".venv/bin/rig simulate ch4",
    ".venv/bin/rig simulate appB --set lambda=20",
)
def test_simulate(ws):
    coarse = ("--set", "zeta_step=0.1", "--set", "wn_step=2.5")
    short = ("--set", "duration=0.5", "--set", "figures=false")
    appb, _, _, _, rho = parallel(
        lambda: ws.run(".venv/bin/rig simulate appB", *coarse, "--out", "out/appB"),
        lambda: ws.run(".venv/bin/rig simulate ch3 --stage 1", *short),
        lambda: ws.run(".venv/bin/rig simulate ch4", *short),
        lambda: ws.run(
            ".venv/bin/rig simulate appB --set lambda=20", *coarse, "--out", "out/appB-20"
        ),
        lambda: ws.run(".venv/bin/rig simulate ch4", "--set", "rho=60", ok=(2,)),  # README's
    )
    assert (ws.path / "out/appB/metrics.json").is_file(), appb.stdout
    assert list((ws.path / "out/appB").glob("*.png")), appb.stdout  # thesis-style figures
    assert (ws.path / "out/ch3-stage1/metrics.json").is_file()
    assert (ws.path / "out/ch4/metrics.json").is_file()
    cfg = (ws.path / "out/appB-20/config.toml").read_text()
    assert "lambda = 20.0" in cfg, cfg
    assert "rho < 2 lambda" in rho.stdout or "2*lambda" in rho.stdout, rho.stdout


@pytest.mark.slow
@runs(
    ".venv/bin/rig run",
    ".venv/bin/rig run --rate 1000 --mode lockstep",
    ".venv/bin/rig run --transport zenoh",
    ".venv/bin/rig run --backend sim --mode lockstep",
)
@pytest.mark.realtime
def test_run(ws):
    rt, lockstep, _, sim = parallel(
        lambda: run_ok(ws, ".venv/bin/rig run", *RUN_SHORT, realtime=True),
        lambda: run_ok(
            ws, ".venv/bin/rig run --rate 1000 --mode lockstep", *RUN_SHORT, realtime=False
        ),
        lambda: run_ok(ws, ".venv/bin/rig run --transport zenoh", *RUN_SHORT, realtime=True),
        lambda: run_ok(
            ws, ".venv/bin/rig run --backend sim --mode lockstep", *RUN_SHORT, realtime=False
        ),
    )
    assert rt["mode"] == "realtime", rt
    assert lockstep["stop_reason"] == "end" and lockstep["cycles"] == 500, lockstep
    assert sim["backend"] == "sim" and sim["cycles"] == 125, sim


@pytest.mark.slow
@runs(
    ".venv/bin/rig run --foxglove --mode lockstep --rate 1000",
    ".venv/bin/python benchmarks/mcap_writers.py",
)
def test_foxglove(ws, a_run):
    """The live view on a free port (the README's 8765 may be taken), and the MCAP writers
    benchmark on a finished run."""
    port = str(free_tcp_port())
    before = ws.runs_now()
    live, writers = parallel(
        lambda: ws.run(
            ".venv/bin/rig run --foxglove --mode lockstep --rate 1000",
            *RUN_SHORT,
            "--foxglove-port",
            port,
        ),
        lambda: ws.run(".venv/bin/python benchmarks/mcap_writers.py", str(a_run / "run.mcap")),
    )
    assert f"live view for Foxglove: ws://127.0.0.1:{port}" in live.stdout, live.stdout
    (run_dir,) = ws.new_run_dirs(before)
    assert assert_run(run_dir, live.stdout)["cycles"] == 500
    assert "foxglove" in writers.stdout.lower() and "mcap" in writers.stdout, writers.stdout


@pytest.mark.slow
@runs(
    ".venv/bin/virtual-hw --transport can --can-interface udp_multicast --can-channel "
    "239.74.163.7 --can-port 43113 --rt-priority 50",
    ".venv/bin/rig run --connect --can-channel 239.74.163.7 --can-port 43113",
)
@pytest.mark.realtime
def test_a_rig_already_running(ws, processes):
    subs = free_udp()
    rig, log = ws.start(
        processes,
        ".venv/bin/virtual-hw --transport can --can-interface udp_multicast --can-channel "
        "239.74.163.7 --can-port 43113 --rt-priority 50",
        subs=subs,
    )
    ws.wait_for(rig, log, "serving on")
    run_ok(
        ws,
        ".venv/bin/rig run --connect --can-channel 239.74.163.7 --can-port 43113",
        *RUN_SHORT,
        subs=subs,
        realtime=True,
    )
    assert processes.stop(rig) == 0
    assert "outputs 0 V" in log.read_text()


@pytest.mark.slow
@runs(
    ".venv/bin/rig calibrate --out cal.toml",
    ".venv/bin/rig calibrate --backend sim --signals q1,q2,F1",
    ".venv/bin/rig calibrate --backend sim --virtual-config virtual_hw/rig_off_nominal.toml "
    "--out cal.toml",
    ".venv/bin/rig run --backend sim --mode lockstep --rate 1000 --virtual-config "
    "virtual_hw/rig_off_nominal.toml --calibration cal.toml",
    ".venv/bin/rig run --calibration cal.toml --set F_d=-2.5 --out runs/today",
    ".venv/bin/rig calibrate --set F1.repeats=100 --set tau1.contacts=80 --tacho-method pot",
)
@pytest.mark.realtime
def test_calibrate_then_run(ws):
    """Calibrations with fewer signals (the procedures are the same), then the runs that use
    the file; the procedure-parameter example passes its own tolerance check."""
    _, _, params = parallel(
        lambda: ws.run(
            ".venv/bin/rig calibrate --out cal.toml", "--signals", "q1", "--out", "cal-q1.toml"
        ),
        lambda: ws.run(".venv/bin/rig calibrate --backend sim --signals q1,q2,F1", "--quiet"),
        # the procedure-parameter example, on the gauge (the signal whose tolerance it is
        # about: 5 x 100 + 20 presses give +-0.25 %, within 0.35 %; F1.repeats=20 was refused)
        lambda: ws.run(
            ".venv/bin/rig calibrate --set F1.repeats=100 --set tau1.contacts=80 --tacho-method "
            "pot",
            *("--backend", "sim", "--signals", "F1", "--out", "params.toml"),
        ),
    )
    assert "q1" in (ws.path / "cal-q1.toml").read_text()
    assert (ws.path / "calibration.toml").is_file()
    assert "521 points" in params.stdout and (ws.path / "params.toml").is_file(), params.stdout
    ws.run(
        ".venv/bin/rig calibrate --backend sim --virtual-config virtual_hw/rig_off_nominal.toml "
        "--out cal.toml",
        *("--signals", "q1,q2", "--quiet"),
    )
    assert (ws.path / "cal.toml.report.json").is_file()
    m, _ = parallel(
        lambda: run_ok(
            ws,
            ".venv/bin/rig run --backend sim --mode lockstep --rate 1000 --virtual-config "
            "virtual_hw/rig_off_nominal.toml --calibration cal.toml",
            *RUN_SHORT,
            realtime=False,
        ),
        lambda: run_ok(
            ws,
            ".venv/bin/rig run --calibration cal.toml --set F_d=-2.5 --out runs/today",
            *RUN_SHORT,
            # "cal.toml of this rig": the default rig's (the off-nominal rig's is refused here)
            subs={"cal.toml": "cal-q1.toml"},
            realtime=True,
        ),
    )
    assert str(m.get("calibration_hash", "")).startswith("sha256:"), m
    assert (ws.path / "runs/today/config.toml").read_text().count("F_d = -2.5") == 1


@pytest.fixture(scope="module")
def a_run(ws) -> Path:
    """A finished run directory for ``runs/<run>`` (sim backend, lockstep, 1 s)."""
    out = ws.path / "runs" / "for-report"
    r = ws.run(
        ".venv/bin/rig run --backend sim --mode lockstep",
        "--duration",
        "1",
        "--no-telemetry",
        "--no-figures",
        "--quiet",
        "--out",
        str(out),
    )
    assert_run(out, r.stdout)
    return out


@pytest.mark.slow
@runs(
    ".venv/bin/rig report runs/<run>",
    ".venv/bin/rig recover runs/<run>",
    ".venv/bin/rig export runs/<run> --format csv",
    ".venv/bin/rig bench",
)
def test_report_recover_export_bench(ws, a_run):
    sub = {"runs/<run>": str(a_run)}
    (a_run / "metrics.json").unlink()
    # recover: a killed run's log (cut mid-file, as a SIGKILL between flushes leaves it)
    killed = a_run.parent / "killed"
    killed.mkdir()
    data = (a_run / "run.mcap").read_bytes()
    (killed / "run.mcap").write_bytes(data[: len(data) * 2 // 3])
    short = ("--rates", "250", "--transports", "sim", "--duration", "0.2", "--max-rate", "250")
    _, recovered, _, bench = parallel(
        lambda: ws.run(".venv/bin/rig report runs/<run>", subs=sub),
        lambda: ws.run(".venv/bin/rig recover runs/<run>", subs={"runs/<run>": str(killed)}),
        lambda: ws.run(".venv/bin/rig export runs/<run> --format csv", subs=sub),
        lambda: ws.run(".venv/bin/rig bench", *short),
    )
    assert json.loads((a_run / "metrics.json").read_text())["cycles"] == 250
    assert (a_run / "fig5_5.png").is_file() and (a_run / "fig5_6.png").is_file()
    assert "recovered" in recovered.stdout, recovered.stdout
    assert (killed / "run.mcap.orig").is_file()
    assert json.loads((killed / "metrics.json").read_text())["stop_reason"] == "killed"
    rows = (a_run / "run.csv").read_text().splitlines()
    assert len(rows) == 1 + 250 and "measurement.F1" in rows[0]
    assert "250" in bench.stdout and "sim" in bench.stdout, bench.stdout


@pytest.mark.slow
@runs(
    ".venv/bin/virtual-hw --transport zenoh --endpoint tcp/127.0.0.1:7448 --mode lockstep --seed 3"
)
def test_virtual_hw_over_zenoh(ws, processes):
    port = str(free_tcp_port())
    rig, log = ws.start(
        processes,
        ".venv/bin/virtual-hw --transport zenoh --endpoint tcp/127.0.0.1:7448 --mode lockstep "
        "--seed 3",
        subs={"7448": port},
    )
    said = ws.wait_for(rig, log, "serving on")
    assert f"tcp/127.0.0.1:{port}" in said and "lockstep" in said and "seed 3" in said
    # the run the text after the block describes drives it (both sides name the rig "virtual")
    out = ws.path / "zenoh-connect-run"
    run = ws.run(
        f"rig run --connect --transport zenoh --endpoint tcp/127.0.0.1:{port} --mode lockstep",
        "--duration", "0.5", "--no-telemetry", "--no-figures", "--quiet", "--out", str(out),
    )  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["stop_reason"] == "end", run.stdout
    assert processes.stop(rig) == 0
    assert "outputs 0 V" in log.read_text()


@pytest.mark.slow
@runs(
    ".venv/bin/python benchmarks/roundtrip.py",
    ".venv/bin/python benchmarks/plant_speed.py",
    ".venv/bin/python benchmarks/udp_multicast_send.py",
)
def test_benchmarks(ws):
    roundtrip, plant, send = parallel(
        lambda: ws.run(
            ".venv/bin/python benchmarks/roundtrip.py",
            *("-n", "30", "--warmup", "5", "--transport", "udp_multicast", "--mode", "lockstep"),
        ),
        lambda: ws.run(".venv/bin/python benchmarks/plant_speed.py", "--seconds", "0.05"),
        lambda: ws.run(
            ".venv/bin/python benchmarks/udp_multicast_send.py", "-n", "50", "--receivers", "0,1"
        ),
    )
    assert "p99" in roundtrip.stdout or "p50" in roundtrip.stdout, roundtrip.stdout
    assert "real-time" in plant.stdout or "x" in plant.stdout, plant.stdout
    rows = [ln.split() for ln in send.stdout.splitlines() if ln.split()[:1] in (["0"], ["1"])]
    assert [r[0] for r in rows] == ["0", "1"] and all(float(x) > 0 for r in rows for x in r[1:])


@pytest.mark.slow
@runs(
    'python -c "import os; print(os.urandom(16).hex())" > auth.key && chmod 600 auth.key',
    ".venv/bin/virtual-hw ... --auth-key auth.key",
    ".venv/bin/rig run --connect ... --auth-key auth.key",
    ".venv/bin/rig calibrate --connect ... --auth-key auth.key",
)
@pytest.mark.realtime
def test_message_authentication(ws, processes):
    ws.run('python -c "import os; print(os.urandom(16).hex())" > auth.key && chmod 600 auth.key')
    key = ws.path / "auth.key"
    assert len(key.read_text().strip()) == 32 and key.stat().st_mode & 0o777 == 0o600
    free = free_udp()
    where = f"--can-channel {free['239.74.163.7']} --can-port {free['43113']}"
    rig, log = ws.start(
        processes,
        ".venv/bin/virtual-hw ... --auth-key auth.key",
        subs={"...": f"--transport can --can-interface udp_multicast {where}"},
    )
    said = ws.wait_for(rig, log, "serving on")
    assert "message authentication on" in said, said
    run_ok(ws, ".venv/bin/rig run --connect ... --auth-key auth.key", *RUN_SHORT,
           subs={"...": where}, realtime=True)  # fmt: skip
    scripted = f"{where} --mode realtime --operator scripted --signals q1 --out auth-cal.toml"
    r = ws.run(".venv/bin/rig calibrate --connect ... --auth-key auth.key", subs={"...": scripted})
    assert (ws.path / "auth-cal.toml").is_file(), r.stdout + r.stderr
    assert processes.stop(rig) == 0
    assert "refused 0" in log.read_text()  # every command frame carried a good MAC


def _openssl_block() -> str:
    return block_with(README.read_text(encoding="utf-8"), "openssl req -x509")


OPENSSL = split_commands(_openssl_block())
TLS_RIG = (
    ".venv/bin/virtual-hw --transport zenoh --endpoint tls/0.0.0.0:7447 --rig-id rig1 "
    "--zenoh-tls-ca ca.pem --zenoh-tls-cert rig.pem --zenoh-tls-key rig.key"
)


@pytest.mark.slow
@runs(
    *OPENSSL,
    f"{TLS_RIG} --zenoh-allow-loop loop1 --zenoh-allow-cn loop1.lab",
    f"{TLS_RIG} --zenoh-config rig-acl.json5",
)
def test_zenoh_across_machines(ws, processes, tmp_path):
    """The certificates as the README makes them (its block run as a script), the rig on a
    TLS endpoint with the ACL flags and with the README's ACL file, and the README's TOML
    section accepted by ``rig run``'s configuration. (The loop side with these certificates:
    tests/drivers/test_zenoh_acl.py.)"""
    from rig.run.experiment import resolve_config

    certs = tmp_path / "certs"
    certs.mkdir()
    r = subprocess.run(
        ["bash", "-e", "-c", _openssl_block()],
        cwd=certs,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    for name in ("ca.pem", "rig.pem", "rig.key", "loop1.pem", "loop1.key"):
        assert (certs / name).is_file(), name
    for name in ("ca.pem", "rig.pem", "rig.key"):
        (ws.path / name).unlink(missing_ok=True)
        (ws.path / name).symlink_to(certs / name)
    text = README.read_text(encoding="utf-8")
    (ws.path / "rig-acl.json5").write_text(block_with(text, "access_control:", "json5"))
    for extra in (
        "--zenoh-allow-loop loop1 --zenoh-allow-cn loop1.lab",
        "--zenoh-config rig-acl.json5",
    ):
        port = str(free_tcp_port())
        rig, log = ws.start(
            processes, f"{TLS_RIG} {extra}", subs={"tls/0.0.0.0:7447": f"tls/127.0.0.1:{port}"}
        )
        said = ws.wait_for(rig, log, "serving on")
        assert f"tls/127.0.0.1:{port}" in said, said
        assert processes.stop(rig) == 0, log.read_text()
    section = ws.path / "loop1.toml"
    # its files where the certificates were made (the README's are the other machine's paths;
    # the configuration checks that they exist and are PEM)
    section.write_text(
        block_with(text, "[backend.options]", "toml").replace("/etc/rig/", f"{certs}/")
    )
    cfg = resolve_config(section)
    assert cfg.backend.transport == "zenoh" and cfg.backend.connect is True
    assert cfg.backend.options["node"] == "loop1" and cfg.run.rig_id == "rig1"
