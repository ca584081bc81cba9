"""Real-time settings of a rig process, each used when permitted and reported when not.

The loop (:func:`rig.run.loop_process.run_loop`), the virtual rig
(``virtual-hw --rt-priority``) and calibration's sampling thread all use these:

* ``SCHED_FIFO`` at a priority (``os.sched_setscheduler``; needs CAP_SYS_NICE or an rtprio
  limit), for the calling thread or for every thread of the process (``all_threads``);
* CPU affinity (``os.sched_setaffinity``: on Linux the calling thread and the threads it starts
  afterwards; threads already running keep theirs);
* ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes (needs CAP_IPC_LOCK or a memlock limit), so
  that no page fault on a swapped-out or not yet touched page lands inside a cycle;
* ``gc.freeze()`` after a collection: the start-up objects move out of the cyclic collector's
  reach, so a collection while running is short; with ``gc_disable`` the collector is also off
  until :func:`restore` (the loop allocates no reference cycles, so it never needs to run there);
* a CPU wake-up latency limit (PM QoS, ``/dev/cpu_dma_latency``, as cyclictest does; needs root
  or write access to it), held while the file stays open, so released however the process
  ends: with 0 us an idle CPU polls instead of halting. On a VM a halted vCPU is a VM exit, and
  what runs after it, runs cold: measured here at 1 kHz over udp_multicast (4 runs each,
  interleaved), the loop's compute p50 was 54-70 us held against 77-87 us not, the round trip
  p50 193-253 us against 305-351 us. The price: the idle CPUs spin while it is held.

Why these rules, which every caller keeps:

* **Only after start-up.** A process that is SCHED_FIFO from exec on spends its ~1 s of imports
  at real-time priority: that starves every task of its priority or below on its CPU (another rig
  serving a loop) and spends the CPU's real-time budget (``sched_rt_runtime_us``: the kernel then
  runs SCHED_OTHER tasks for up to 50 ms while every real-time task on that CPU waits -- longer
  than the rig's watchdog). So child processes are never started at real-time priority
  (:class:`drivers.host.processes.ManagedProcess`); each applies its own once it is up.
* **The heavy parts before the priority.** ``mlockall`` faults in every mapped page (~70 ms here)
  and ``gc.collect()`` walks the start-up heap (~45 ms); done at real-time priority that is a
  ~115 ms burst in which no other real-time task of our priority or below runs on this CPU
  (measured: another loop starting up held a CPU for 98 ms, and the rig's watchdog tripped).
  :func:`apply` therefore sets SCHED_FIFO last.
* **Every thread gets the priority where every thread serves the real-time path**
  (``all_threads=True``, the virtual rig: a carrier's receive threads deliver the frames it
  answers). The loop raises only its own thread: run in-process it shares the process with the
  log writer, telemetry and status threads, which must not run at the loop's priority (the Zenoh
  bus gives its own delivery threads its reader's priority itself, ``drivers.zenoh_bus``).

:func:`apply` returns a report ``{setting: "ok ..." | "not permitted: ..." | "off" | ...}`` that
the caller logs and prints; :func:`restore` undoes what the report says was done.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
from collections.abc import Callable
from typing import Any

MCL_CURRENT = 1
MCL_FUTURE = 2

__all__ = [
    "apply",
    "freeze_gc",
    "hold_cpu_latency",
    "lock_memory",
    "release_cpu_latency",
    "restore",
    "set_affinity",
    "set_fifo",
    "set_other",
    "summary",
    "thread_ids",
    "unlock_memory",
]


def _libc() -> Any:
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def thread_ids() -> list[int]:
    """The kernel thread ids of this process (``/proc/self/task``); ``[0]`` (the calling thread)
    where that is not available."""
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except (OSError, ValueError):
        return [0]


def _set_policy(policy: int, priority: int, tids: list[int]) -> tuple[int, int, OSError | None]:
    """``(threads changed, threads found, the last refusal)`` of the scheduling policy."""
    param = os.sched_param(priority)
    return _each_thread(lambda tid: os.sched_setscheduler(tid, policy, param), tids)


def _each_thread(call: Callable[[int], object], tids: list[int]) -> tuple[int, int, OSError | None]:
    """``call(tid)`` for each thread: ``(threads changed, threads found, the last refusal)``;
    a thread that ended meanwhile is not counted."""
    done, found, why = 0, 0, None
    for tid in tids:
        try:
            call(tid)
        except ProcessLookupError:
            continue
        except OSError as exc:
            found += 1
            why = exc
        else:
            found += 1
            done += 1
    return done, found, why


def set_fifo(priority: int, *, all_threads: bool = False) -> str:
    """SCHED_FIFO at ``priority`` for the calling thread, or for every thread of the process."""
    if not hasattr(os, "sched_setscheduler"):
        return "not available on this platform"
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        return f"not available: priority {priority} outside {lo}..{hi}"
    done, found, why = _set_policy(os.SCHED_FIFO, priority, thread_ids() if all_threads else [0])
    on = f" on {done}/{found} threads" if all_threads else ""
    if done and why is None:
        return f"ok (SCHED_FIFO priority {priority}{on})"
    if done:  # some threads refused: still worth undoing in restore()
        return f"ok (SCHED_FIFO priority {priority}{on}; the others: {why})"
    if isinstance(why, PermissionError):
        return f"not permitted: {why.strerror} (needs CAP_SYS_NICE or an rtprio limit)"
    return f"failed: {why}"


def set_other(*, all_threads: bool = False) -> None:
    """Back to SCHED_OTHER: the calling thread, or every thread of the process."""
    if hasattr(os, "sched_setscheduler"):
        _set_policy(os.SCHED_OTHER, 0, thread_ids() if all_threads else [0])


def set_affinity(cpus: list[int], *, all_threads: bool = False) -> str:
    """Run on ``cpus``: this thread and the threads it starts from now on, and with
    ``all_threads`` every thread already running (a carrier's receive threads, started with the
    bus); ``"off"`` if none."""
    if not cpus:
        return "off"
    if not hasattr(os, "sched_setaffinity"):
        return "not available on this platform"
    try:
        os.sched_setaffinity(0, set(cpus))
    except OSError as exc:
        return f"failed: {exc}"
    on = ""
    if all_threads:
        mask = set(cpus)
        done, found, _ = _each_thread(lambda tid: os.sched_setaffinity(tid, mask), thread_ids())
        on = f" on {done}/{found} threads"
    return f"ok (cpus {sorted(os.sched_getaffinity(0))}{on})"


def lock_memory() -> str:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: every page now mapped and mapped later stays in."""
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


def freeze_gc(disable: bool = True) -> str:
    """Collect, then freeze the survivors out of the collector's reach; ``disable``: and turn the
    collector off (until :func:`restore`)."""
    gc.collect()
    gc.freeze()
    if disable:
        gc.disable()
        return f"ok (frozen {gc.get_freeze_count()} objects, collector off during the run)"
    return f"ok (frozen {gc.get_freeze_count()} start-up objects, collector on)"


#: the open /dev/cpu_dma_latency while a limit is held (closing it releases the limit)
_cpu_latency_fd: int | None = None
CPU_LATENCY_PATH = "/dev/cpu_dma_latency"


def hold_cpu_latency(max_us: int, path: str = CPU_LATENCY_PATH) -> str:
    """Ask every CPU to wake within ``max_us`` [us] (0: idle CPUs poll, never halt) until
    :func:`release_cpu_latency` or the end of the process (the kernel drops the request when
    the file closes)."""
    global _cpu_latency_fd
    if not 0 <= max_us <= 2_000_000_000:
        return f"refused: {max_us!r} us is not 0..2e9"
    release_cpu_latency()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        return f"not available: no {path}"
    except PermissionError as exc:
        return f"not permitted: {exc.strerror} (needs root or write access to {path})"
    except OSError as exc:
        return f"failed: {exc}"
    try:
        os.write(fd, int(max_us).to_bytes(4, sys.byteorder, signed=True))
    except OSError as exc:
        os.close(fd)
        return f"failed: {exc}"
    _cpu_latency_fd = fd
    return f"ok ({max_us} us while the run lasts)"


def release_cpu_latency() -> None:
    """Drop the limit :func:`hold_cpu_latency` holds (none: nothing to do)."""
    global _cpu_latency_fd
    fd, _cpu_latency_fd = _cpu_latency_fd, None
    if fd is not None:
        with contextlib.suppress(OSError):
            os.close(fd)


def apply(
    *,
    sched_fifo: bool = True,
    priority: int = 50,
    cpus: list[int] | None = None,
    mlockall: bool = True,
    gc_freeze: bool = True,
    gc_disable: bool = True,
    all_threads: bool = False,
    cpu_latency_us: int | None = None,
) -> dict[str, str]:
    """Apply the requested settings, SCHED_FIFO last (module docstring); a report per setting,
    in the order ``affinity, sched_fifo, mlockall, gc_freeze, cpu_latency``
    (``cpu_latency_us`` None: left as it is, not reported). Never raises."""
    report: dict[str, str] = {}
    report["affinity"] = set_affinity(list(cpus or []), all_threads=all_threads)
    mlock = lock_memory() if mlockall else "off"
    gcf = freeze_gc(gc_disable) if gc_freeze else "off"
    report["sched_fifo"] = set_fifo(priority, all_threads=all_threads) if sched_fifo else "off"
    report["mlockall"] = mlock
    report["gc_freeze"] = gcf
    if cpu_latency_us is not None:
        report["cpu_latency"] = hold_cpu_latency(cpu_latency_us)
    return report


def restore(report: dict[str, str], *, all_threads: bool = False) -> None:
    """Undo what :func:`apply` did that matters afterwards (collector, memory lock, scheduling:
    ``all_threads`` as given to :func:`apply`)."""
    if report.get("gc_freeze", "").startswith("ok"):
        gc.enable()
        gc.unfreeze()
    if report.get("mlockall", "").startswith("ok"):
        unlock_memory()
    if report.get("sched_fifo", "").startswith("ok"):
        set_other(all_threads=all_threads)
    if report.get("cpu_latency", "").startswith("ok"):
        release_cpu_latency()


def summary(report: dict[str, Any]) -> str:
    """One line: ``sched_fifo: ok ..., mlockall: not permitted ...``."""
    return "; ".join(f"{k}: {v}" for k, v in report.items())
