"""Operator-prompt interface: who makes each calibration step true, and who accepts each fit.

A calibration step (:class:`calibration.procedures.Step`) says what must be physically true
before it is measured: "hold joint 1 at 0.80 rad", "press 3 N on the wall". An *operator* makes it
so and answers for it:

- :class:`ScriptedOperator` - against the virtual rig: performs the step's bench actions through
  ``IoBackend.maintenance`` (``hold_joint``, ``spin_joint``, ``press_gauge``, ``release``) and
  accepts every fit (the tolerance check still decides whether the file is written);
- :class:`ConsoleOperator` - on a real rig: prints the prompt, waits for Enter (or for the value
  actually set, e.g. the angle read off the protractor), and asks to accept or redo each fit;
- :class:`QueueOperator` - for the terminal UI: the procedure runs in a worker thread that owns
  the backend; each prompt is handed to the UI through a callback and the worker keeps the rig fed
  (``Sampler.idle``) until the UI answers through :meth:`QueueOperator.answer`.

Every operator implements ``prepare(step, sampler, index) -> float | None`` (the known value if it
differs from ``step.reference``), ``review(result) -> "accept" | "redo" | "abort"`` and
``notify(message)``.
"""

from __future__ import annotations

import queue
import sys
import threading
from collections.abc import Callable
from typing import IO, Any

from calibration.errors import CalibrationAbortedError
from calibration.procedures import SignalResult, Step


class Operator:
    """Base operator: does nothing to the rig, accepts every fit."""

    name = "operator"

    def prepare(self, step: Step, sampler, index: int = 0) -> float | None:
        return None

    def review(self, result: SignalResult) -> str:
        return "accept"

    def notify(self, message: str) -> None:
        pass

    def let_go(self) -> None:
        """A procedure cut short (an abort, an E-STOP, a fault): undo the bench actions this
        operator made (a clamp, a press), which the procedure's last step would have released.
        A person's hands are theirs to take away: nothing to do here."""


def _release(backend: Any, actions: list[str]) -> None:
    """``release`` on ``backend`` if the last of ``actions`` made is not one already."""
    if actions and not actions[-1].startswith("release"):
        backend.maintenance("release")
        actions.append("release()")


class ScriptedOperator(Operator):
    """Performs each step's bench actions on the (virtual) rig: the operator's hands.

    ``log`` receives one line per action (or None for silence).
    """

    name = "scripted"

    def __init__(self, backend, log: Callable[[str], None] | None = None) -> None:
        self.backend = backend
        self.log = log
        self.actions: list[str] = []

    def let_go(self) -> None:
        _release(self.backend, self.actions)

    def prepare(self, step: Step, sampler, index: int = 0) -> float | None:
        for action in step.actions:
            self.backend.maintenance(action.op, **action.as_kwargs())
            self.actions.append(str(action))
        if self.log is not None and step.record:
            self.log(f"  {step.prompt}")
        return None

    def notify(self, message: str) -> None:
        if self.log is not None:
            self.log(message)


class ConsoleOperator(Operator):
    """A person at the rig answering prompts on a terminal.

    For each step the prompt is printed; Enter accepts the step's reference value, a number
    replaces it (when the step asks for the value actually set), ``q`` aborts. After each fit the
    summary is printed and the person answers ``a`` (accept), ``r`` (redo) or ``q`` (abort).
    """

    name = "console"

    def __init__(self, stdin: IO[str] | None = None, stdout: IO[str] | None = None) -> None:
        self.stdin = stdin if stdin is not None else sys.stdin
        self.stdout = stdout if stdout is not None else sys.stdout

    def _ask(self, text: str) -> str:
        self.stdout.write(text)
        self.stdout.flush()
        line = self.stdin.readline()
        if line == "":
            raise CalibrationAbortedError("end of input: the operator left")
        return line.strip()

    def prepare(self, step: Step, sampler, index: int = 0) -> float | None:
        if not step.record and not step.actions:
            return None
        hint = f" [Enter = {step.reference:g}, or the value set]" if step.ask_value else " [Enter]"
        while True:
            answer = self._ask(f"{step.prompt}{hint} (q aborts) > ")
            if answer.lower() in ("q", "quit", "abort"):
                raise CalibrationAbortedError("operator aborted")
            if not answer:
                return None
            if step.ask_value:
                try:
                    return float(answer)
                except ValueError:
                    self.stdout.write(f"  '{answer}' is not a number\n")
                    continue
            return None

    def review(self, result: SignalResult) -> str:
        self.stdout.write(result.summary() + "\n")
        for p in result.points:
            self.stdout.write(f"    x = {p.x:+.5f}  y = {p.y:+.5f}\n")
        while True:
            answer = self._ask("accept, redo or quit? [a/r/q] > ").lower()
            if answer in ("", "a", "accept", "y", "yes"):
                return "accept"
            if answer in ("r", "redo"):
                return "redo"
            if answer in ("q", "quit", "abort"):
                return "abort"

    def notify(self, message: str) -> None:
        self.stdout.write(message + "\n")
        self.stdout.flush()


class QueueOperator(Operator):
    """Bridge between a calibration worker thread and a UI.

    ``on_prompt(kind, payload)`` is called in the worker thread with ``("prepare", (index,
    step))``, ``("review", result)`` or ``("notify", message)``; the UI answers a prompt by calling
    :meth:`answer` from any thread: for ``prepare`` with ``None`` (done, take the reference), a
    number (the value actually set) or ``"abort"``; for ``review`` with ``"accept"``, ``"redo"`` or
    ``"abort"``. While waiting, the worker keeps exchanging samples (``sampler.idle()``) so the
    rig's watchdog stays fed and the live values keep coming. With ``assist`` (a backend), the
    step's bench actions are performed first, as a scripted operator would (the virtual rig).
    """

    name = "tui"

    def __init__(
        self,
        on_prompt: Callable[[str, Any], None],
        assist=None,
        auto_prepare: bool = False,
    ) -> None:
        self.on_prompt = on_prompt
        self.assist = assist
        self.auto_prepare = auto_prepare
        self._answers: queue.Queue[Any] = queue.Queue()
        self.cancelled = threading.Event()
        self._sampler = None
        self.actions: list[str] = []  # bench actions made for the operator (assist)

    def answer(self, value: Any = None) -> None:
        self._answers.put(value)

    def cancel(self) -> None:
        self.cancelled.set()
        self._answers.put("abort")

    def _wait(self, sampler) -> Any:
        while True:
            if self.cancelled.is_set():
                raise CalibrationAbortedError("calibration cancelled")
            try:
                return self._answers.get_nowait()
            except queue.Empty:
                pass
            if sampler is not None:
                sampler.idle()
            else:
                try:
                    return self._answers.get(timeout=0.02)
                except queue.Empty:
                    continue

    def prepare(self, step: Step, sampler, index: int = 0) -> float | None:
        if self.cancelled.is_set():
            raise CalibrationAbortedError("calibration cancelled")
        self._sampler = sampler
        if self.assist is not None:
            for action in step.actions:
                self.assist.maintenance(action.op, **action.as_kwargs())
                self.actions.append(str(action))
        if self.auto_prepare or not step.record:
            self.on_prompt("step", (index, step))
            return None
        self.on_prompt("prepare", (index, step))
        value = self._wait(sampler)
        if value == "abort":
            raise CalibrationAbortedError("operator aborted")
        return None if value is None else float(value)

    def let_go(self) -> None:
        if self.assist is not None:
            _release(self.assist, self.actions)

    def review(self, result: SignalResult) -> str:
        self.on_prompt("review", result)
        value = self._wait(self._sampler)
        return value if value in ("accept", "redo", "abort") else "accept"

    def notify(self, message: str) -> None:
        self.on_prompt("notify", message)


def make_operator(kind: str, backend=None, log: Callable[[str], None] | None = None) -> Operator:
    """``scripted`` (needs the backend for its bench actions) or ``console``."""
    if kind == "scripted":
        if backend is None:
            raise ValueError("the scripted operator needs a backend to perform bench actions")
        return ScriptedOperator(backend, log)
    if kind == "console":
        return ConsoleOperator()
    raise ValueError(f"operator = {kind!r} must be 'scripted' or 'console'")
