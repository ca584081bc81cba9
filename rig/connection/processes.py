"""Child processes of a run: started in their own session, dying with their parent
(PR_SET_PDEATHSIG), optionally SCHED_FIFO or with SIGINT/SIGTERM blocked from exec on, and stopped
with a timeout (SIGTERM, then SIGKILL)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _child_preexec(fifo_priority: int = 0, block_signals: bool = False) -> Callable[[], None]:
    """Runs in the child between fork and exec: die with the parent; optional SCHED_FIFO;
    optionally SIGINT/SIGTERM blocked from exec on (the loop takes them in a sigwait thread,
    :class:`rig.run.safety.SignalWaiter`; every thread its imports start inherits the mask)."""

    def preexec() -> None:  # pragma: no cover - runs in the child
        with contextlib.suppress(Exception):
            import ctypes

            ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        if block_signals:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        if fifo_priority > 0:
            with contextlib.suppress(Exception):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))

    return preexec


class ManagedProcess:
    """A child process in its own session, dying with us, stopped with a timeout."""

    def __init__(
        self,
        name: str,
        cmd: list[str],
        log_path: Path | None,
        fifo_priority: int = 0,
        block_signals: bool = False,
        **popen: Any,
    ) -> None:
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        # 2x2 linear algebra: no BLAS worker threads (they spin after a call, at the child's
        # real-time priority once it has one)
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=popen.pop("stdout", self._log),
            stderr=popen.pop("stderr", self._log),
            start_new_session=True,
            preexec_fn=_child_preexec(fifo_priority, block_signals)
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

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, wait, SIGKILL, wait. Returns the exit code."""
        try:
            if self.proc.poll() is None:
                self.signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    self.signal(signal.SIGKILL)
                    self.proc.wait(timeout_s)
        finally:
            if self._log is not subprocess.DEVNULL:
                with contextlib.suppress(Exception):
                    self._log.close()
        return self.proc.returncode
