"""Child processes of a rig process (the loop and the virtual rig of ``rig run``, calibration's and
the TUI's virtual rig, benchmark peers): started in their own session, dying with their parent,
with a signal mask of their own, and always stopped with a timeout (SIGTERM, then SIGKILL).

Never at real-time priority from exec on: a child spends its ~1 s of imports there, which would
starve the other real-time tasks of its CPU and spend that CPU's real-time budget. A child that
needs SCHED_FIFO applies it itself once it is up (``virtual-hw --rt-priority``; the loop's
:func:`rig.run.loop_process.run_loop`; the reasons are in :mod:`drivers.host.realtime`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.host.signals import OPERATOR_STOP_SIGNALS

__all__ = [
    "ManagedProcess",
    "child_preexec",
    "exit_with_parent",
    "log_tail",
    "skip_exit_collection",
    "stop_process",
]

PR_SET_PDEATHSIG = 1


def exit_with_parent() -> None:
    """Linux: SIGTERM this process when its parent goes (``prctl(PR_SET_PDEATHSIG)``); a no-op
    where that is not available."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def skip_exit_collection() -> None:
    """Freeze the heap (``gc.freeze()``) as the process is about to exit: the interpreter's
    teardown then skips its final collection over every object of the start-up (numba, numpy,
    the configuration...), which took ~0.5 s of a 2-vCPU machine after a run, while ``rig run``
    waited for the loop process to end. The exit is otherwise the usual one (atexit handlers,
    flushed streams); the memory goes back to the system with the process."""
    import gc

    gc.freeze()


def child_preexec(
    block_signals: bool = False, die_with_parent: bool = True, cpus: set[int] | None = None
) -> Callable[[], None]:
    """What runs in the child between fork and exec (Linux).

    - ``die_with_parent``: SIGTERM when the parent goes (``prctl(PR_SET_PDEATHSIG)``), so a
      killed ``rig run`` leaves no rig behind. The kernel sends it when the *thread* that started
      the child ends: a child that must outlive a short-lived starting thread (the TUI's virtual
      rig, started from a worker) is started without it.
    - the signal mask, set rather than inherited (a mask survives exec): empty, so a child started
      while its parent's :class:`drivers.host.signals.SignalThread` blocks SIGINT/SIGTERM/SIGHUP
      still gets them; or, with ``block_signals``, those three blocked from exec on, for a child
      that takes them in a sigwait thread of its own (the loop process): every thread its
      imports start inherits the mask, before its own code could block them.
    - ``cpus``: the CPUs the child may run on, set rather than inherited. ``rig run`` moves
      itself off the real-time CPUs before it starts its children; inherited, that would put
      both children's start-up (imports, compiled kernels: ~1.5 s of CPU each) on the one CPU
      left, one after the other. A child that wants CPUs of its own sets them once it is up.
    """
    blocked = set(OPERATOR_STOP_SIGNALS) if block_signals else set()

    def preexec() -> None:  # pragma: no cover - runs in the child
        if die_with_parent:
            exit_with_parent()
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        if cpus:
            os.sched_setaffinity(0, cpus)

    return preexec


def stop_process(
    proc: subprocess.Popen,
    sig: int = signal.SIGTERM,
    timeout_s: float = 5.0,
    kill_timeout_s: float | None = None,
) -> int | None:
    """``sig`` (SIGTERM: the child's orderly stop), wait ``timeout_s``, then SIGKILL and wait
    ``kill_timeout_s`` (default ``timeout_s``). Returns the exit code; never raises for a child
    that is gone already."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            proc.wait(timeout_s if kill_timeout_s is None else kill_timeout_s)
    return proc.returncode


def log_tail(path: Path | None, lines: int = 3) -> list[str]:
    """The last ``lines`` non-empty lines of a process's log file (none without one, or when it
    cannot be read): a child's last words when it exited."""
    if path is None:
        return []
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return []
    return [ln for ln in text.splitlines() if ln.strip()][-lines:]


class ManagedProcess:
    """A child process in its own session (a terminal's Ctrl-C reaches only us: we decide how the
    child stops), dying with us, stopped with a timeout; stdin, stdout and stderr default to
    nothing and ``log_path`` (appended). Other keywords go to ``subprocess.Popen``."""

    def __init__(
        self,
        name: str,
        cmd: list[str],
        log_path: Path | None,
        block_signals: bool = False,
        die_with_parent: bool = True,
        cpus: set[int] | None = None,
        **popen: Any,
    ) -> None:
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
        env = dict(popen.pop("env", None) or os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        # 2x2 linear algebra: no BLAS worker threads (they spin after a call, at the child's
        # real-time priority once it has one)
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        self.proc = subprocess.Popen(
            cmd,
            stdin=popen.pop("stdin", subprocess.DEVNULL),
            stdout=popen.pop("stdout", self._log),
            stderr=popen.pop("stderr", self._log),
            start_new_session=True,
            preexec_fn=child_preexec(block_signals, die_with_parent, cpus)
            if sys.platform.startswith("linux")
            else None,
            env=env,
            **popen,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, wait, SIGKILL, wait (:func:`stop_process`). Returns the exit code."""
        try:
            return stop_process(self.proc, signal.SIGTERM, timeout_s)
        finally:
            if self._log is not subprocess.DEVNULL:
                with contextlib.suppress(Exception):
                    self._log.close()
