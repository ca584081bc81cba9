"""Optional real-time settings of the loop process, each used when permitted, reported when not.

* ``SCHED_FIFO`` at a priority (``os.sched_setscheduler``; needs CAP_SYS_NICE or an rtprio limit);
* CPU affinity (``os.sched_setaffinity``);
* ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes (needs CAP_IPC_LOCK or a memlock limit);
* ``gc.freeze()`` + ``gc.disable()`` after start-up, so the cyclic collector never runs inside a
  cycle (the loop allocates no reference cycles; :func:`restore` re-enables it at the end).

:func:`apply` returns a report ``{setting: "ok ..." | "not permitted: ..." | "off"}`` that the
run logs and prints.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
from typing import Any

MCL_CURRENT = 1
MCL_FUTURE = 2


def _libc() -> Any:
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def set_fifo(priority: int) -> str:
    if not hasattr(os, "sched_setscheduler"):
        return "not available on this platform"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        return f"not permitted: {exc.strerror} (needs CAP_SYS_NICE or an rtprio limit)"
    except OSError as exc:
        return f"failed: {exc}"
    return f"ok (SCHED_FIFO priority {priority})"


def set_affinity(cpus: list[int]) -> str:
    if not cpus:
        return "off"
    if not hasattr(os, "sched_setaffinity"):
        return "not available on this platform"
    try:
        os.sched_setaffinity(0, set(cpus))
    except OSError as exc:
        return f"failed: {exc}"
    return f"ok (cpus {sorted(os.sched_getaffinity(0))})"


def lock_memory() -> str:
    try:
        libc = _libc()
        rc = libc.mlockall(MCL_CURRENT | MCL_FUTURE)
    except (OSError, AttributeError) as exc:
        return f"not available: {exc}"
    if rc != 0:
        err = ctypes.get_errno()
        why = os.strerror(err)
        if err in (1, 12):  # EPERM, ENOMEM (RLIMIT_MEMLOCK)
            return f"not permitted: {why} (needs CAP_IPC_LOCK or a larger memlock limit)"
        return f"failed: {why}"
    return "ok (MCL_CURRENT|MCL_FUTURE)"


def unlock_memory() -> None:
    with contextlib.suppress(OSError, AttributeError):
        _libc().munlockall()


def freeze_gc() -> str:
    gc.collect()
    gc.freeze()
    gc.disable()
    return f"ok (frozen {gc.get_freeze_count()} objects, collector off during the run)"


def apply(
    *,
    sched_fifo: bool = True,
    priority: int = 50,
    cpus: list[int] | None = None,
    mlockall: bool = True,
    gc_freeze: bool = True,
) -> dict[str, str]:
    """Apply the requested settings; a report per setting (never raises).

    SCHED_FIFO comes last: ``mlockall`` faults in every mapped page (~70 ms here) and
    ``gc.collect()`` walks the start-up heap (~45 ms); done at real-time priority that is a
    ~115 ms burst in which no other real-time task of priority <= ours runs on this CPU (measured:
    another loop starting up held a CPU for 98 ms, and the rig's watchdog tripped).
    """
    report: dict[str, str] = {}
    report["affinity"] = set_affinity(list(cpus or []))
    mlock = lock_memory() if mlockall else "off"
    gcf = freeze_gc() if gc_freeze else "off"
    report["sched_fifo"] = set_fifo(priority) if sched_fifo else "off"
    report["mlockall"] = mlock
    report["gc_freeze"] = gcf
    return report


def restore(report: dict[str, str]) -> None:
    """Undo what :func:`apply` did that matters after the loop (collector, memory lock)."""
    if report.get("gc_freeze", "").startswith("ok"):
        gc.enable()
        gc.unfreeze()
    if report.get("mlockall", "").startswith("ok"):
        unlock_memory()
    if report.get("sched_fifo", "").startswith("ok"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def summary(report: dict[str, Any]) -> str:
    """One line: ``sched_fifo: ok ..., mlockall: not permitted ...``."""
    return "; ".join(f"{k}: {v}" for k, v in report.items())
