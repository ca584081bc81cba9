"""The virtual rig that ``rig run`` starts as its own process: its carrier addresses, the CPU
plan it shares with the loop, and its command line (``python -m virtual_hw ...``). ``rig
calibrate`` and the TUI start theirs with the same carrier plan (:func:`free_carrier`) and
command line (:func:`virtual_hw_args`).

This module starts the process; it does not import ``virtual_hw`` (the emulated rig is a peer on
the bus, reached through the same protocol as a real one).
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.host.ports import free_tcp_endpoint
from drivers.host.processes import ManagedProcess

if TYPE_CHECKING:
    from rig.connection.backends import Carrier
    from rig.run.experiment import ExperimentConfig


def free_carrier(c: Carrier) -> dict[str, Any]:
    """The carrier addresses still to fill in for a virtual rig we start, as ``{field: value}``
    (empty when there are none to pick).

    udp_multicast: a free port and a group derived from it (isolation from other runs and
    tests on this host); Zenoh: a free loopback TCP port that the rig listens on.
    """
    if c.transport == "zenoh":
        return {} if c.endpoint else {"endpoint": free_tcp_endpoint()}
    if c.can_interface == "udp_multicast" and (not c.can_channel or not c.can_port):
        from drivers.backends.carrier import free_udp_multicast_config

        free = free_udp_multicast_config()
        return {
            "can_channel": c.can_channel or free["channel"],
            "can_port": c.can_port or free["port"],
        }
    return {}


#: the name of a virtual rig whose TOML names none (virtual_hw.config, run.rig_id's default)
DEFAULT_RIG_ID = "virtual"


def started_rig_id(virtual_config: str | Path | None) -> str:
    """The name of a virtual rig started with the TOML ``virtual_config``: the ``rig_id`` it
    names (``virtual_hw/rig_off_nominal.toml``: ``off-nominal``, so its calibration file is
    refused on the default rig), else :data:`DEFAULT_RIG_ID`; used by ``rig run``, ``rig
    calibrate`` and the TUI unless they are told a name. A file that cannot be read names
    nothing here (its error comes where the rig is checked and started)."""
    if not virtual_config:
        return DEFAULT_RIG_ID
    from rig.config import ConfigError, read_toml

    try:
        named = read_toml(Path(virtual_config)).get("rig_id")
    except ConfigError:
        return DEFAULT_RIG_ID
    return named if isinstance(named, str) and named else DEFAULT_RIG_ID


def virtual_config_error(virtual_config: str | Path) -> str | None:
    """Why the virtual rig's TOML ``virtual_config`` cannot work, by the rig's own rules
    (:func:`virtual_hw.config.load_rig_config`; None if it can): checked before the rig's
    process starts, by ``rig run``, ``rig calibrate`` and the TUI alike, so that a missing file
    or a misspelt key is said at once, not as a rig that never answers."""
    from virtual_hw.config import load_rig_config
    from virtual_hw.errors import VirtualRigConfigError

    try:
        load_rig_config(virtual_config)
    except VirtualRigConfigError as err:
        return str(err)
    return None


#: sections of the virtual rig's TOML (virtual_hw.config.VirtualRigConfig), not of an experiment
VIRTUAL_RIG_SECTIONS = ("plant", "motors", "wall", "sensors", "faults", "watchdog", "lease")


def virtual_rig_key_hint(message: str) -> str:
    """An unknown ``--set`` key that is the virtual rig's (``wall.stiffness``): say where it
    goes instead of listing every experiment key."""
    for section in VIRTUAL_RIG_SECTIONS:
        if message.startswith(f"unknown key '{section}."):
            key = message.split("'", 2)[1]
            return (
                f"unknown key '{key}': [{section}] is a section of the virtual rig's TOML, not of "
                f"the experiment: put it in a TOML given as --virtual-config (virtual_hw/"
                "rig_default.toml lists every key), or vary it in a study (rig sweep)"
            )
    return message


def virtual_rig_toml_hint(config: str | Path | None, message: str) -> str:
    """``message`` (why ``--config`` was refused) said as what it most likely is when that file
    is a virtual rig's TOML (two or more of its sections: ``virtual_hw/rig_default.toml``):
    the option it belongs to, instead of a list of unknown keys."""
    if config is None or "unknown key" not in message:
        return message
    from rig.config import ConfigError, read_toml

    try:
        sections = [k for k in read_toml(Path(config)) if k in VIRTUAL_RIG_SECTIONS]
    except ConfigError:
        return message
    if len(sections) < 2:
        return message
    listed = ", ".join(f"[{k}]" for k in sections)
    return (
        f"config file {config} is a virtual rig's TOML ({listed}): give it as --virtual-config "
        f"{config}; --config takes an experiment (rig/scenarios/thesis_experiment.toml)"
    )


def refuse_virtual_rig_options(cli: dict[str, Any], keys: set[str], backend: str = "can") -> None:
    """No virtual rig is started with ``--connect`` (the rig runs as it was started) nor with an
    operator's ``backend``: a seed or a virtual rig TOML asked for here (``cli`` options,
    ``keys`` of the ``--set`` overrides) would not apply, and the run's config.toml would say
    they did."""
    from rig.errors import ConfigError

    why = (
        "with --connect the rig runs as it was started (virtual-hw --seed / --virtual-config)"
        if backend == "can"
        else f"backend.name = {backend!r} is a rig of its own"
    )

    for option, given, key in (
        ("--seed", cli.get("seed") is not None or keys & {"seed", "run.seed"}, "run.seed"),
        (
            "--virtual-config",
            cli.get("virtual_config") is not None or "virtual_rig.config" in keys,
            "virtual_rig.config",
        ),
    ):
        if given:
            raise ConfigError(f"{option} ({key}) is for a virtual rig started here: {why}")


def plan_carrier(config: ExperimentConfig) -> ExperimentConfig:
    """Fill in the carrier addresses ``rig run`` picks itself for the virtual rig it starts
    (:func:`free_carrier`)."""
    b = config.backend
    if b.connect or b.name != "can":
        return config
    upd = free_carrier(b)
    if not upd:
        return config
    return config.model_copy(update={"backend": b.model_copy(update=upd)})


def plan_cpus(config: ExperimentConfig) -> ExperimentConfig:
    """CPU affinity of the loop and of the virtual rig ``rig run`` starts (``share_cpu``).

    The plan: the loop (SCHED_FIFO ``timing.priority``) and the emulated rig (SCHED_FIFO at the
    same priority, or ``virtual_rig.priority`` if set, never above) on one CPU, this process (log
    writer, telemetry, status line) on the others (:func:`keep_off_cpus`).

    - The rig beside the loop on the same CPU can never preempt the loop's computation
      (SCHED_FIFO does not preempt an equal priority): it runs while the loop waits for its
      sample (it is what the loop waits for) or for its next deadline. It sends both frames of
      a sample, then gives the CPU up (``sched_yield``): the loop, woken by the first frame, runs
      then with both waiting (below the loop, the rig was preempted by the first frame's
      wake-up: two more switches a cycle). The hand-offs (request -> sample -> command) stay
      on one CPU: no wake-up of an idle vCPU, which costs hundreds of microseconds on a VM.
    - On a VM a vCPU is sometimes frozen by the hypervisor (measured on a 2-vCPU VM under load:
      3-8 ms in every 100 ms once the VM exceeds its quota, now and then 50-100 ms). With the
      loop and the emulated rig on different CPUs such a stall stops only one of them: the loop
      alone -> the rig's watchdog trips; the rig alone -> the loop misses samples. On one CPU
      the stall pauses both (the rig slips its clock over its own pauses, ``virtual_hw.server``).
    - Zenoh (auto): split, the loop on one CPU and the rig on another. Its delivery threads
      hand every frame on between threads of each process; on one shared CPU they queue behind
      the two main threads (measured: shared 0 of 2 runs complete). Runs at 1 kHz over 25 s
      that held 95 % of the rate with under 5 % missed: left unpinned 5 of 11 (3 stopped on
      missed samples), split 9 of 12 (1 stopped), interleaved in the same hours. Split, every
      thread of the rig (its carrier's too, started before it pins itself) goes to the rig's
      CPU, and ``rig run`` itself to the rig's side (:func:`off_the_loops_cpus`): before that,
      the rig's receive thread and ``rig run`` ran on the loop's CPU, and 1 of 7 runs lost 7 %
      of its samples (917 Hz); after, 10 of 10 held 996-998 Hz with 41-78 of 25000 missed.
    """
    b, vr, t = config.backend, config.virtual_rig, config.timing
    if b.connect or b.name != "can" or config.run.mode != "realtime" or vr.share_cpu == "never":
        return config
    if vr.share_cpu == "auto" and (t.cpus or vr.cpus):
        return config
    try:
        available = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return config
    if len(available) < 2 and vr.share_cpu == "auto":
        return config
    # one of the CPUs, by process id: concurrent runs (test suites) spread over the CPUs
    cpus = list(t.cpus or vr.cpus or [available[os.getpid() % len(available)]])
    if vr.share_cpu == "split" or (vr.share_cpu == "auto" and b.transport == "zenoh"):
        rig_cpus = list(vr.cpus) or [c for c in available if c not in cpus]
        if not rig_cpus:
            return config
        return config.model_copy(
            update={
                "timing": t.model_copy(update={"cpus": cpus}),
                "virtual_rig": vr.model_copy(update={"cpus": rig_cpus}),
            }
        )
    return config.model_copy(
        update={
            "timing": t.model_copy(update={"cpus": cpus}),
            "virtual_rig": vr.model_copy(update={"cpus": cpus}),
        }
    )


def off_the_loops_cpus(config: ExperimentConfig, planned: bool) -> bool:
    """Whether ``rig run`` (log writer, telemetry, status line) moves off the loop's CPUs
    (:func:`keep_off_cpus`): when :func:`plan_cpus` gave the loop its CPU (``planned``: shared
    with the rig, or one of its own over Zenoh), and when the loop and the rig were pinned
    alike or split by the configuration."""
    t, vr = config.timing, config.virtual_rig
    return bool(t.cpus) and (planned or vr.share_cpu == "split" or vr.cpus == t.cpus)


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


def virtual_hw_args(
    *,
    mode: str,
    seed: int,
    watchdog_ms: float,
    transport: str = "can",
    can_interface: str = "udp_multicast",
    can_channel: str | None = None,
    can_port: int | None = None,
    endpoint: str | None = None,
    rig_id: str | None = None,
    config: str | Path | None = None,
    rt_priority: int = 0,
    cpus: list[int] | None = None,
    extra: list[str] | None = None,
    auth_key: str | Path | None = None,
) -> list[str]:
    """``python -m virtual_hw ...`` for a virtual rig started as our child (``rig run``,
    ``rig calibrate``, the TUI), its carrier planned already. ``config`` is the virtual rig's
    TOML (``virtual-hw --virtual-config``, ``[virtual_rig] config``).

    ``rt_priority`` > 0 becomes ``--rt-priority``: the rig switches itself to SCHED_FIFO once it
    is on the bus, never from exec on (:mod:`drivers.host.realtime` says why)."""
    cmd = [sys.executable, "-m", "virtual_hw", "--mode", mode]
    cmd += ["--seed", str(seed), "--watchdog-ms", f"{watchdog_ms:g}"]
    if transport == "zenoh":
        cmd += ["--transport", "zenoh", "--endpoint", str(endpoint)]
    else:
        cmd += ["--transport", "can", "--can-interface", can_interface]
        if can_channel:
            cmd += ["--can-channel", str(can_channel)]
        if can_port:
            cmd += ["--can-port", str(can_port)]
    if rig_id is not None:
        cmd += ["--rig-id", rig_id]
    if config:
        cmd += ["--virtual-config", str(config)]
    if rt_priority > 0:
        cmd += ["--rt-priority", str(rt_priority)]
    if cpus:
        cmd += ["--cpus", ",".join(str(c) for c in cpus)]
    if auth_key:
        cmd += ["--auth-key", str(auth_key)]
    return cmd + list(extra or [])


def virtual_hw_command(config: ExperimentConfig) -> list[str]:
    """``python -m virtual_hw ...`` for the rig ``rig run`` starts (carrier planned already)."""
    b = config.backend
    vr = config.virtual_rig
    return virtual_hw_args(
        mode=config.run.mode,
        seed=config.run.seed,
        watchdog_ms=vr.watchdog_ms,
        transport=b.transport,
        can_interface=b.can_interface,
        can_channel=b.can_channel,
        can_port=b.can_port,
        endpoint=b.endpoint,
        rig_id=config.run.rig_id if b.transport == "zenoh" else None,
        config=vr.config,
        rt_priority=config.rig_priority() if vr.sched_fifo and config.run.mode == "realtime" else 0,
        cpus=vr.cpus,
        extra=vr.extra_args,
        auth_key=b.auth_key_file,
    )


def start_virtual_rig(
    config: ExperimentConfig, log_path: Path | None, start_cpus: set[int] | None = None
) -> ManagedProcess:
    """The virtual rig stands in for hardware, so it gets SCHED_FIFO when permitted (and when
    the run is real time): an emulated card that answers late is not what a real card does.

    The rig switches itself to SCHED_FIFO once it is on the bus (``virtual-hw --rt-priority``),
    not from exec on: its ~1 s of imports at real-time priority would starve the other
    real-time tasks of its CPU and spend that CPU's real-time budget. Its priority is at most the
    loop's (:func:`plan_cpus`: it never preempts the loop's computation). ``start_cpus``: the
    CPUs it starts on (:class:`drivers.host.processes.ManagedProcess`), until it takes its own."""
    return ManagedProcess("virtual-hw", virtual_hw_command(config), log_path, cpus=start_cpus)


def check_virtual_rig(config: ExperimentConfig) -> None:
    """Refuse (:class:`rig.errors.ConfigError`) what the virtual rig ``rig run`` starts (a
    process, or ``sim`` in-process) could not run: a start pose x_r(0) out of the arm's reach
    (``virtual_rig.start_at_reference`` puts the arm there, ``ControlLoop.prepare``), a period
    not shorter than its watchdog (``virtual_rig.watchdog_ms``: it would zero the outputs
    between two commands, in real time and in lockstep alike), and a period shorter than its
    plant's integration step (``[plant] step_s`` of its TOML, 100 us by default: the rig's clock
    moves in whole steps, so samples would come without time passing and count as missed), and
    a ``[plant] q0`` that ``start_at_reference`` would override without a word."""
    import numpy as np

    from rig.config import read_toml
    from rig.control.geometry import pose_for_task_point
    from rig.errors import ConfigError

    if config.backend.connect or config.backend.name not in ("can", "sim"):
        return
    vr = config.virtual_rig
    period_s = config.run.period_s
    step_s = 1e-4  # virtual_hw.config.PlantConfig.step_s (its TOML may make it finer)
    plant: dict[str, Any] = {}
    if vr.config:
        with contextlib.suppress(ConfigError, TypeError, ValueError, AttributeError):
            plant = dict(read_toml(Path(vr.config)).get("plant", {}))
            step_s = float(plant.get("step_s", step_s))
    if vr.start_at_reference and "q0" in plant:
        raise ConfigError(
            f"virtual_rig.config = {vr.config!r} sets [plant] q0, which this run would not use: "
            "virtual_rig.start_at_reference = true puts the arm at the pose of x_r(0). Set "
            "virtual_rig.start_at_reference = false to start at q0, or leave q0 out"
        )
    if period_s < step_s * (1 - 1e-9):
        raise ConfigError(
            f"run.rate_hz = {config.run.rate_hz:g} Hz: its period ({period_s * 1e6:g} us) is "
            f"shorter than the virtual rig's integration step ({step_s * 1e6:g} us, [plant] "
            "step_s): its clock would not move between samples"
        )
    if period_s * 1e3 >= vr.watchdog_ms:
        raise ConfigError(
            f"run.rate_hz = {config.run.rate_hz:g} Hz: its period ({period_s * 1e3:g} ms) is not "
            f"shorter than the virtual rig's watchdog (virtual_rig.watchdog_ms = "
            f"{vr.watchdog_ms:g} ms), which would zero the outputs between two commands"
        )
    if vr.start_at_reference:
        x0 = np.array([tr(0.0)[0] for tr in config.trajectory.build()])
        try:
            pose_for_task_point(x0)
        except ValueError:
            raise ConfigError(
                f"trajectory: its start x_r(0) = ({x0[0]:.4g}, {x0[1]:.4g}) m is out of the "
                "arm's reach (virtual_rig.start_at_reference puts the arm there)"
            ) from None
