"""Stop signals taken by a ``signal.sigwait`` thread instead of a Python-level handler.

The loop process (:class:`rig.run.safety.SignalWaiter`), the virtual rig (``virtual-hw``) and
``rig calibrate`` take SIGINT / SIGTERM (calibration: SIGHUP too) this way. Why not a handler:
a Python-level handler runs in the main thread, which spends its time in ``bus.recv(timeout)``;
with the Zenoh bus that is ``queue.SimpleQueue.get(timeout)``, and on CPython 3.11 a handler run
during that wait can leave it waiting forever (a negative remaining timeout becomes "no
timeout"): the process would never reach its safe stop, or never exit.

How: the signals are blocked (``pthread_sigmask``) and a daemon thread waits for them in
``signal.sigwait``. Start it in the main thread before any other thread exists: a thread inherits
the mask of the thread that starts it, and one that does not block the signals could be the one
the kernel hands them to (a carrier's threads start when its bus opens). A child process inherits
the mask across exec; :class:`drivers.host.processes.ManagedProcess` sets its child's own.

What a signal does is the caller's, through two callbacks (each given the ``signal.Signals``):

* the first signal calls ``on_stop``: ask for an orderly stop (the loop's next cycle check, the
  server's stop, the calibration sampler's next exchange); :attr:`SignalThread.event` is set too;
* a repeated one calls ``on_repeat``: escalate (the loop raises in its main thread, the virtual
  rig exits at once). Without ``on_repeat`` the thread stops waiting after the first signal, so
  a repeated one stays pending until :meth:`SignalThread.close` unblocks it, and then takes its
  usual effect -- after the caller's orderly stop has run.

A child of ``rig run`` dies with it (``PR_SET_PDEATHSIG``, :mod:`drivers.host.processes`): when
a parent with several threads is killed, the kernel sends that signal again each time a thread
the child was handed to ends (prctl(2)), a burst of "repeated" SIGTERMs. Once the parent is gone
(:func:`parent_gone`), a repeated signal is therefore not escalated: the orderly stop (DA 0 V,
the stop logged) runs to its end.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Callable, Iterable

#: the signals that ask a rig process to stop
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: what stops a process an operator runs from a terminal (``rig run``, ``rig calibrate``):
#: Ctrl-C, a kill, and the terminal going away (SIGHUP: a closed window, a lost ssh session)
OPERATOR_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

OnSignal = Callable[[signal.Signals], None]


def parent_gone(parent: int) -> bool:
    """True once the process ``parent`` (pid) is no longer this one's live parent: this process
    was handed to another (``getppid`` changed), or ``parent`` has exited or is exiting (its
    main thread a zombie, ``/proc/<pid>/stat``; Linux)."""
    if os.getppid() != parent:
        return True
    try:
        with open(f"/proc/{parent}/stat", "rb") as fh:
            state = fh.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False  # no /proc: only the ppid tells
    return state in (b"Z", b"X", b"x")


class SignalThread:
    """Blocks ``signals`` and waits for them in a daemon thread (see the module docstring).

    ``start()`` (or ``with``) blocks the signals and starts the thread; from a thread other than
    the main one it does nothing (a thread's mask is its own: the main thread would still take
    the signals). ``close()`` (the end of ``with``) stops the thread and unblocks them.
    """

    def __init__(
        self,
        on_stop: OnSignal | None = None,
        on_repeat: OnSignal | None = None,
        *,
        signals: Iterable[int] = STOP_SIGNALS,
        name: str = "stop-signals",
    ) -> None:
        self.signals = tuple(signal.Signals(s) for s in signals)
        #: every signal received, in order
        self.received: list[signal.Signals] = []
        #: set by the first signal (after ``on_stop`` returned)
        self.event = threading.Event()
        self._on_stop = on_stop
        self._on_repeat = on_repeat
        self._name = name
        # re-entrant: a caller's main-thread handler may call note() inside set_target()
        self._lock = threading.RLock()
        self._parent = os.getppid()
        self._thread: threading.Thread | None = None
        self._active = False
        self._closing = False

    # -- life ----------------------------------------------------------------------------------
    def start(self) -> SignalThread:
        if self._active or threading.current_thread() is not threading.main_thread():
            return self
        signal.pthread_sigmask(signal.SIG_BLOCK, self.signals)
        self._active = True
        self._closing = False
        self._thread = threading.Thread(target=self._wait, name=self._name, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop waiting and unblock the signals (one that is pending is delivered then)."""
        if not self._active:
            return
        self._closing = True
        th = self._thread
        if th is not None and th.is_alive() and th.ident is not None:
            # wake the waiter with one of its own signals, so it does not swallow a later one
            with contextlib.suppress(Exception):
                signal.pthread_kill(th.ident, self.signals[0])
            th.join(1.0)
        self._active = False
        signal.pthread_sigmask(signal.SIG_UNBLOCK, self.signals)

    def __enter__(self) -> SignalThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- signals -------------------------------------------------------------------------------
    def set_target(self, on_stop: OnSignal) -> None:
        """Send the stop request to ``on_stop`` from now on; called at once for a signal that
        came before (the process received it while it was still starting up)."""
        with self._lock:
            self._on_stop = on_stop
            if self.received:
                on_stop(self.received[0])

    def note(self, sig: int) -> bool:
        """Record a received signal; the first calls ``on_stop``. True for a repeated one.

        For a caller's own handler too (a signal delivered to a thread that does not block it)."""
        s = signal.Signals(sig)
        with self._lock:
            self.received.append(s)
            if len(self.received) > 1:
                return True
            try:
                if self._on_stop is not None:
                    self._on_stop(s)
            finally:
                self.event.set()  # after the stop request: a waiter sees it made
            return False

    def repeat_escalates(self) -> bool:
        """Whether a repeated signal should escalate now: not once this process's parent is
        gone (the kernel's repeated parent-death signal, see the module docstring)."""
        return not parent_gone(self._parent)

    @property
    def signum(self) -> signal.Signals | None:
        """The first signal received, if any."""
        return self.received[0] if self.received else None

    @property
    def name(self) -> str:
        """The first signal's name (``"SIGTERM"``), or ``""``."""
        return self.received[0].name if self.received else ""

    def _wait(self) -> None:
        while True:
            sig = signal.sigwait(self.signals)
            if self._closing:
                return
            if self.note(sig):
                # the kernel's parent-death signal comes again as each of a killed parent's
                # threads ends (module docstring): not an operator insisting
                if self._on_repeat is not None and self.repeat_escalates():
                    self._on_repeat(signal.Signals(sig))
            elif self._on_repeat is None:
                return  # no escalation: a repeated signal stays pending until close()
