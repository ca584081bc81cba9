"""Runs from the TUI: ``rig run`` as a child process, its telemetry over Zenoh, past runs.

The control loop never runs in the TUI process (docs/design.md §3): :class:`RunController` starts
``rig run ... --telemetry`` as a child in its own session, and the run's telemetry publisher
*connects* to the endpoint the TUI listens on (:class:`TelemetryListener`, loopback by default),
so the TUI's plots are fed by Zenoh messages and the loop's timing is never touched by the UI.
E-stop (:meth:`RunController.estop`): SIGTERM to the loop process itself (its pid from the run
directory's ``pids.json``); the loop's safety supervisor puts the DA outputs at 0 V on that
signal and logs why it stopped, and ``rig run`` writes the report as after any stop. A run whose
loop has already ended is left to finish its report; one whose loop has not started yet is
abandoned (SIGTERM to ``rig run``). :func:`list_runs` reads past run directories
(``metrics.json``, figures).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: telemetry fields kept per message for the plots
FIELDS = ("t", "x_r", "x", "F1", "F_d", "tau", "u", "k_hat", "rate_hz", "misses", "faults")


class TelemetryListener:
    """A Zenoh session listening on ``endpoint``; runs connect their publishers to it.

    Messages (JSON dicts, ``rig.run.telemetry``) are kept in a bounded deque; :meth:`drain` hands
    the
    new ones to the UI thread.
    """

    def __init__(self, endpoint: str, maxlen: int = 20000) -> None:
        self.endpoint = endpoint
        self._new: deque[dict[str, Any]] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._close = None
        self.count = 0
        self.error: str | None = None

    def start(self) -> bool:
        from rig.run.telemetry import subscribe

        try:
            self._close = subscribe(self.endpoint, self._on, mode="listen")
            return True
        except Exception as exc:
            self.error = f"telemetry listener on {self.endpoint}: {exc}"
            return False

    def _on(self, msg: dict[str, Any]) -> None:
        with self._lock:
            self._new.append(msg)
            self.count += 1

    def drain(self) -> list[dict[str, Any]]:
        with self._lock:
            out = list(self._new)
            self._new.clear()
        return out

    def close(self) -> None:
        if self._close is not None:
            with contextlib.suppress(Exception):
                self._close()
            self._close = None


@dataclass
class RunHistory:
    """Telemetry of the current run, for the plots (bounded)."""

    maxlen: int = 3000
    t: deque = field(default_factory=deque)
    cols: dict[str, deque] = field(default_factory=dict)
    last: dict[str, Any] = field(default_factory=dict)

    def clear(self) -> None:
        self.t.clear()
        self.cols.clear()
        self.last = {}

    def add(self, msg: dict[str, Any]) -> None:
        self.last = msg
        t = msg.get("t")
        if t is None:
            return
        if self.t and t < self.t[-1]:
            self.clear()  # a new run started
        self.t.append(float(t))
        flat = {
            "x_r1": _at(msg.get("x_r"), 0),
            "x_r2": _at(msg.get("x_r"), 1),
            "x1": _at(msg.get("x"), 0),
            "x2": _at(msg.get("x"), 1),
            "F1": msg.get("F1"),
            "F_d": msg.get("F_d"),
            "tau1": _at(msg.get("tau"), 0),
            "tau2": _at(msg.get("tau"), 1),
            "k_hat": msg.get("k_hat"),
        }
        for k, v in flat.items():
            dq = self.cols.setdefault(k, deque())
            dq.append(float("nan") if v is None else float(v))
        if len(self.t) > self.maxlen:
            self.t.popleft()
            for dq in self.cols.values():
                dq.popleft()

    def series(self, name: str) -> list[float]:
        return list(self.cols.get(name, ()))


def _at(v: Any, i: int) -> float | None:
    try:
        return None if v is None else float(v[i])
    except (TypeError, IndexError, ValueError):
        return None


class RunController:
    """One ``rig run`` child at a time (see the module docstring)."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self.out_dir: Path | None = None
        self.cmd: list[str] = []
        self.lines: deque[str] = deque(maxlen=400)
        self.estopped = False
        #: the operator asked for a normal stop (:meth:`stop`)
        self.stopped = False
        #: what the E-STOP signalled (:meth:`estop`): "loop", "run" (before the loop started)
        self.estop_kind: str | None = None
        self.started_at = 0.0
        self._reader: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def start(self, args: list[str], out_dir: Path) -> None:
        if self.running:
            raise RuntimeError("a run is already in progress")
        self.out_dir = Path(out_dir)
        self.cmd = [sys.executable, "-m", "rig.cli", "run", *args, "-o", str(out_dir)]
        self.lines.clear()
        self.estopped = False
        self.stopped = False
        self.estop_kind = None
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env["COLUMNS"] = "100"
        self.proc = subprocess.Popen(
            self.cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env=env,
        )
        self.started_at = time.monotonic()
        self._reader = threading.Thread(target=self._read, name="rig-run-output", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        proc = self.proc
        if proc is None or proc.stdout is None:
            return
        for line in proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def discard_refused(self) -> bool:
        """A run that ``rig run`` refused (exit status 2: its options or configuration) leaves no
        run directory: the empty one made for it is removed (as ``rig run`` removes its own).
        Returns whether it was."""
        out = self.out_dir
        if self.returncode != 2 or out is None:
            return False
        try:
            out.rmdir()  # only an empty directory: a refusal wrote nothing
        except OSError:
            return False
        self.out_dir = None
        return True

    def pids(self) -> dict[str, int | None]:
        if self.out_dir is None:
            return {}
        try:
            return json.loads((self.out_dir / "pids.json").read_text())
        except (OSError, ValueError):
            return {}

    def loop_pid(self) -> int | None:
        """The pid of the run's loop process (from ``pids.json``), None before it started or
        when the loop runs inside ``rig run`` (``--in-process``)."""
        loop = self.pids().get("loop")
        if not loop or self.proc is None or int(loop) == self.proc.pid:
            return None
        return int(loop)

    def loop_alive(self) -> bool | None:
        """Whether the loop process still runs: None while it is not known (not started yet, or
        in ``rig run``'s own process); False once it has exited (a zombie that ``rig run`` has not
        reaped yet counts as exited, as does a pid that now belongs to another parent)."""
        pid = self.loop_pid()
        if pid is None:
            return None
        return _child_running(pid, self.proc.pid if self.proc is not None else None)

    def _signal_run(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)

    def stop(self) -> None:
        """A normal stop: SIGINT (Ctrl-C) to ``rig run``, which forwards it to the loop."""
        if self.running:
            self.stopped = True
        self._signal_run(signal.SIGINT)

    def estop(self) -> str:
        """E-stop. What is signalled depends on how far the run got; returns which:

        - ``"loop"``: the loop process runs: SIGTERM to it (its safety supervisor puts the DA
          outputs at 0 V and logs the stop); ``rig run`` then records the stop and writes the
          run's report as after any stop;
        - ``"ended"``: the loop has already ended (its own stop zeroed the outputs) and ``rig
          run`` is writing the report: nothing is signalled, so the report of a run that ended by
          itself is never lost;
        - ``"run"``: the loop has not started yet: SIGTERM to ``rig run`` (the start is abandoned;
          nothing drove the rig yet);
        - ``"none"``: no run in progress.
        """
        if not self.running:
            return "none"
        alive = self.loop_alive()
        if alive is False:
            return "ended"
        self.estopped = True
        self.estop_kind = "loop" if alive else "run"
        if alive:
            pid = self.loop_pid()
            assert pid is not None
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGTERM)
            return "loop"
        self._signal_run(signal.SIGTERM)
        return "run"

    def wait(self, timeout_s: float) -> int | None:
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def kill(self, timeout_s: float = 5.0) -> None:
        """Make sure the child is gone: a loop that runs gets SIGTERM (its safe stop) and ``rig
        run`` ends the run as after any stop; ``rig run`` gets SIGTERM only if it has not ended
        within ``timeout_s`` (both at once made the loop's stop "SIGTERM received again": rig
        run forwards its own), then SIGKILL."""
        if self.proc is None or self.proc.poll() is not None:
            return
        if self.loop_alive():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(int(self.loop_pid() or 0), signal.SIGTERM)
            if self.wait(timeout_s) is not None:
                return
        self._signal_run(signal.SIGTERM)
        if self.wait(timeout_s) is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.wait(timeout_s)


def _child_running(pid: int, parent: int | None) -> bool:
    """True if process ``pid`` exists, is not a zombie and (``parent`` given) is ``parent``'s
    child (a reused pid is not the loop). Linux: read from ``/proc/<pid>/stat``."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    # pid (comm) state ppid ...; comm may hold spaces and parentheses: split after the last ")"
    fields = stat[stat.rfind(")") + 2 :].split()
    state, ppid = fields[0], int(fields[1])
    if state in ("Z", "X"):
        return False
    return parent is None or ppid == parent


@dataclass
class RunInfo:
    """A past run directory."""

    path: Path
    name: str
    mtime: float
    metrics: dict[str, Any]
    figures: list[Path]
    stop_reason: str | None
    calibration: str | None


#: how a run stopped on a signal was stopped, by its signal (:meth:`RunController.stop` sends
#: SIGINT, :meth:`RunController.estop` SIGTERM to the loop, as ``kill`` does)
_BY_SIGNAL = {"SIGINT": "SIGINT (Stop)", "SIGTERM": "SIGTERM (E-STOP/kill)"}


def stop_label(metrics: dict[str, Any]) -> str:
    """A run's stop reason as the Runs screen shows it: ``signal`` with its signal and what
    sends it (a Stop and an E-STOP both read "signal"), else the reason."""
    reason = str(metrics.get("stop_reason", "-"))
    if reason == "signal":
        message = str(metrics.get("stop_message", ""))
        for name, what in _BY_SIGNAL.items():
            if message.startswith(name):
                return f"signal {what}"
    return reason


def list_runs(root: Path) -> list[RunInfo]:
    """Run directories under ``root`` (those with a run.mcap or metrics.json), newest first."""
    out: list[RunInfo] = []
    if not root.is_dir():
        return out
    for d in root.iterdir():
        if not d.is_dir():
            continue
        mfile = d / "metrics.json"
        if not (mfile.exists() or (d / "run.mcap").exists()):
            continue
        metrics: dict[str, Any] = {}
        with contextlib.suppress(OSError, ValueError):
            metrics = json.loads(mfile.read_text())
        figs = sorted(p for p in d.rglob("*.png"))
        reason = metrics.get("stop_reason") if isinstance(metrics, dict) else None
        cal = metrics.get("calibration_hash") if isinstance(metrics, dict) else None
        mtime = max((p.stat().st_mtime for p in d.iterdir()), default=d.stat().st_mtime)
        out.append(RunInfo(d, d.name, mtime, metrics, figs, reason, cal))
    out.sort(key=lambda r: r.mtime, reverse=True)
    return out
