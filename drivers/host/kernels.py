"""What the compiled (numba) kernels of the rig share: compiling them once per process with a
one-line notice, and running their own source interpreted.

Used by :mod:`virtual_hw.kernel` (the plant) and :mod:`rig.control.kernel` (the controller
cycle). numba compiles on first call and caches the machine code on disk (``cache=True``, in
``__pycache__``); :func:`compile_once` runs a warm-up call under a listener that logs one warning
when numba really compiles (a cold cache), nothing when it loads from the cache.
"""

from __future__ import annotations

import logging
import types
from collections.abc import Callable, Mapping
from typing import Any

from numba.core import event
from numba.core.dispatcher import Dispatcher

__all__ = ["compile_once", "interpreted_twins"]


class _CompileNotice(event.Listener):
    """Logs ``message`` the first time numba really compiles (not when it loads the cache)."""

    def __init__(self, log: logging.Logger, message: str) -> None:
        self.log, self.message, self.told = log, message, False

    def on_start(self, event: event.Event) -> None:
        if not self.told:
            self.told = True
            self.log.warning(self.message)

    def on_end(self, event: event.Event) -> None:
        pass


def compile_once(log: logging.Logger, message: str, warm_up: Callable[[], Any]) -> None:
    """Run ``warm_up`` (calls of the kernels with the argument types they will see), logging
    ``message`` on ``log`` once if numba has to compile for it."""
    with event.install_listener("numba:compile", _CompileNotice(log, message)):
        warm_up()


def interpreted_twins(
    scope: Mapping[str, Any], substitutes: Mapping[str, Callable] | None = None
) -> types.SimpleNamespace:
    """The ``py_func`` of every compiled kernel in ``scope`` (a module's globals), rebound to a
    copy of ``scope`` in which the kernels are these twins (or ``substitutes[name]``, the plain
    Python a kernel was compiled from): a twin runs interpreted all the way down (no compiled
    code, no compilation), on the same arrays."""
    space = dict(scope)
    subs = dict(substitutes or {})
    twins = {}
    for name, obj in space.items():
        if not isinstance(obj, Dispatcher):
            continue
        if name in subs:
            twins[name] = subs[name]
            continue
        f = obj.py_func
        twin = types.FunctionType(f.__code__, space, f.__name__, f.__defaults__, f.__closure__)
        twin.__doc__, twin.__qualname__ = f.__doc__, f.__qualname__
        twins[name] = twin
    space.update(twins)
    return types.SimpleNamespace(**twins)
