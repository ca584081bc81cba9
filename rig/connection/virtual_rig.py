"""The virtual rig that ``rig run`` starts as its own process: its carrier addresses, the CPU
plan it shares with the loop, and its command line (``python -m virtual_hw ...``).

This module starts the process; it does not import ``virtual_hw`` (the emulated rig is a peer on
the bus, reached through the same protocol as a real one).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.host.ports import free_tcp_port
from rig.connection.processes import ManagedProcess

if TYPE_CHECKING:
    from rig.run.experiment import ExperimentConfig


def plan_carrier(config: ExperimentConfig) -> ExperimentConfig:
    """Fill in the carrier addresses ``rig run`` picks itself for the virtual rig it starts.

    udp_multicast: a free port and a group derived from it (isolation from other runs and
    tests on this host); Zenoh: a free loopback TCP port that the rig listens on.
    """
    b = config.backend
    if b.connect or b.name != "can":
        return config
    upd: dict[str, Any] = {}
    if b.transport == "zenoh":
        if not b.endpoint:
            upd["endpoint"] = f"tcp/127.0.0.1:{free_tcp_port()}"
    elif b.can_interface == "udp_multicast" and (not b.can_channel or not b.can_port):
        from drivers.backends.can_backend import free_udp_multicast_config

        free = free_udp_multicast_config()
        upd["can_channel"] = b.can_channel or free["channel"]
        upd["can_port"] = b.can_port or free["port"]
    if not upd:
        return config
    return config.model_copy(update={"backend": b.model_copy(update=upd)})


def plan_cpus(config: ExperimentConfig) -> ExperimentConfig:
    """CPU affinity of the loop and of the virtual rig ``rig run`` starts (``share_cpu``).

    The plan: the loop (SCHED_FIFO ``timing.priority``) and the emulated rig (SCHED_FIFO
    ``virtual_rig.priority``, below the loop) on one CPU, this process (log writer, telemetry,
    status line) on the others (:func:`keep_off_cpus`).

    - The rig below the loop on the same CPU can never preempt the loop's computation: it runs
      while the loop waits for its sample (it is what the loop waits for) or for its next
      deadline. The hand-offs (request -> sample -> command) stay on one CPU: no wake-up of an
      idle vCPU, which costs hundreds of microseconds on a VM.
    - On a VM a vCPU is sometimes frozen by the hypervisor (measured on a 2-vCPU VM under load:
      3-8 ms in every 100 ms once the VM exceeds its quota, now and then 50-100 ms). With the
      loop and the emulated rig on different CPUs such a stall stops only one of them: the loop
      alone -> the rig's watchdog trips; the rig alone -> the loop misses samples. On one CPU
      the stall pauses both (the rig slips its clock over its own pauses, ``virtual_hw.server``).
    - Not for Zenoh (auto): its delivery threads would stay free while the two main threads
      share a CPU (measured: shared 0/2 runs complete, apart 2/2 with 5 misses).
    """
    b, vr, t = config.backend, config.virtual_rig, config.timing
    if b.connect or b.name != "can" or config.run.mode != "realtime" or vr.share_cpu == "never":
        return config
    if vr.share_cpu == "auto" and (t.cpus or vr.cpus or b.transport == "zenoh"):
        return config
    try:
        available = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return config
    if len(available) < 2 and vr.share_cpu == "auto":
        return config
    # one of the CPUs, by process id: concurrent runs (test suites) spread over the CPUs
    cpus = list(t.cpus or vr.cpus or [available[os.getpid() % len(available)]])
    return config.model_copy(
        update={
            "timing": t.model_copy(update={"cpus": cpus}),
            "virtual_rig": vr.model_copy(update={"cpus": cpus}),
        }
    )


def keep_off_cpus(rt_cpus: list[int]) -> list[int] | None:
    """Move this process (and the threads it starts later) off the real-time CPUs, when other
    CPUs are left; returns the CPUs it now runs on, or None if it was left alone."""
    try:
        available = set(os.sched_getaffinity(0))
        rest = available - set(rt_cpus)
        if not rest or rest == available:
            return None
        os.sched_setaffinity(0, rest)
    except (AttributeError, OSError):
        return None
    return sorted(rest)


def virtual_hw_command(config: ExperimentConfig) -> list[str]:
    """``python -m virtual_hw ...`` for the rig ``rig run`` starts (carrier planned already)."""
    b = config.backend
    vr = config.virtual_rig
    cmd = [sys.executable, "-m", "virtual_hw", "--mode", config.run.mode]
    cmd += ["--seed", str(config.run.seed), "--watchdog-ms", f"{vr.watchdog_ms:g}"]
    if b.transport == "zenoh":
        cmd += ["--transport", "zenoh", "--endpoint", str(b.endpoint)]
        cmd += ["--rig-id", config.run.rig_id]
    else:
        cmd += ["--transport", "can", "--can-interface", b.can_interface]
        if b.can_channel:
            cmd += ["--can-channel", str(b.can_channel)]
        if b.can_port:
            cmd += ["--can-port", str(b.can_port)]
    if vr.config:
        cmd += ["--config", str(vr.config)]
    if vr.sched_fifo and config.run.mode == "realtime":
        cmd += ["--rt-priority", str(vr.priority)]
    if vr.cpus:
        cmd += ["--cpus", ",".join(str(c) for c in vr.cpus)]
    cmd += list(vr.extra_args)
    return cmd


def start_virtual_rig(config: ExperimentConfig, log_path: Path | None) -> ManagedProcess:
    """The virtual rig stands in for hardware, so it gets SCHED_FIFO when permitted (and when
    the run is real time): an emulated card that answers late is not what a real card does.

    The rig switches itself to SCHED_FIFO once it is on the bus (``virtual-hw --rt-priority``),
    not from exec on: its ~1 s of imports at real-time priority would starve the other
    real-time tasks of its CPU and spend that CPU's real-time budget. Its priority is below the
    loop's (:func:`plan_cpus`: it never preempts the loop's computation)."""
    return ManagedProcess("virtual-hw", virtual_hw_command(config), log_path)
