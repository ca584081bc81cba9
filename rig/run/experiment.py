"""Experiment configuration: what ``rig run`` runs (TOML + ``--set``; docs/design.md §7).

The defaults are the thesis experiment (Appendix D.1): the controller parameters of
:class:`rig.control.params.ControllerParams`, the circle reference ``ref_sig1``/``ref_sig2`` (amp
0.07 m, period 4 s), 25 s (Figs. 5.5/5.6 span 25 s) at 250 Hz in real time, against a virtual
rig that ``rig run`` starts as its own process over CAN (python-can ``udp_multicast``).

Sections (each a pydantic model, ``extra="forbid"``; units SI):

``[run]``        rate_hz, duration_s, mode (realtime | lockstep), seed, rig_id
``[controller]`` :class:`rig.control.params.ControllerParams` (``lambda`` is the alias of ``lam``)
``[trajectory]`` kind = circle | expression; amp, period; x1/x2 expressions
``[backend]``    name (can | sim | entry point NAME), connect, transport (can | zenoh),
                 can_interface, can_channel, endpoint, calibration, options, timeouts
``[virtual_rig]`` options for the virtual rig ``rig run`` starts (config file, watchdog, start pose)
``[safety]``     supervisor limits (rig.run.safety): missed samples, joint/velocity/force limits
``[timing]``     spin, real-time settings (SCHED_FIFO, affinity, mlockall, gc.freeze), logger
``[logging]``    flush interval, ring capacity
``[telemetry]``  Zenoh publisher of decimated state (enabled, endpoint, publish_hz)
``[foxglove]``   live view: the run's channels on a Foxglove WebSocket server (enabled, host, port)
``[inject]``     test-only fault injection (exception in the controller, NaN)
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.errors import AuthKeyError
from drivers.secoc import load_key
from rig.config import RATE_RANGE_HZ, ConfigError, apply_overrides, check_file, read_toml, validate
from rig.connection.virtual_rig import (
    refuse_virtual_rig_options,
    started_rig_id,
    virtual_rig_key_hint,
)
from rig.control import trajectory as tr
from rig.control.params import ControllerParams

_CFG = ConfigDict(extra="forbid", populate_by_name=True)

DEFAULT_SCENARIO = "thesis_experiment.toml"


def default_scenario_path() -> Path:
    """The shipped thesis experiment (``rig/scenarios/thesis_experiment.toml``)."""
    return Path(str(resources.files("rig") / "scenarios" / DEFAULT_SCENARIO))


#: lockstep read timeout [s]: the rig integrates one period per request in milliseconds, and a
#: lost reply is asked for again every 50 ms (drivers.backends.can_backend retransmit_s)
LOCKSTEP_SAMPLE_TIMEOUT_S = 1.0


def positive_finite(section: str, name: str, v: float | None) -> None:
    """Refuse a limit, timeout or interval that is not a finite number > 0, naming the key."""
    if v is not None and not (math.isfinite(v) and v > 0):
        raise ValueError(f"{section}.{name} = {v!r} must be a finite number > 0")


class RunSection(BaseModel):
    """Sampling rate, duration and timing mode of the run."""

    model_config = _CFG
    rate_hz: float = Field(250.0, description="loop rate [Hz] (Appendix D: 250 Hz)")
    duration_s: float = Field(25.0, description="run length [s] (Figs. 5.5/5.6: 25 s)")
    mode: Literal["realtime", "lockstep"] = Field(
        "realtime", description="realtime: rig has its own clock; lockstep: one period per cycle"
    )
    seed: int = Field(1, ge=0, description="seed of the virtual rig (noise, sensor errors; >= 0)")
    rig_id: str = Field("virtual", description="name of the rig (telemetry key, logs)")

    @field_validator("rate_hz")
    @classmethod
    def _rate(cls, v: float) -> float:
        lo, hi = RATE_RANGE_HZ
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"rate_hz = {v!r} must satisfy {lo:g} <= rate_hz <= {hi:g} Hz")
        return v

    @field_validator("duration_s")
    @classmethod
    def _duration(cls, v: float) -> float:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"duration_s = {v!r} must be > 0 s")
        return v

    @model_validator(mode="after")
    def _one_cycle(self) -> RunSection:
        if self.duration_s < self.period_s:
            raise ValueError(
                f"run.duration_s = {self.duration_s:g} s is shorter than one period "
                f"({self.period_s * 1e3:g} ms at {self.rate_hz:g} Hz): the run would have no cycle"
            )
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


class _Hold:
    """x_r(t) = const: a point to hold (zero velocity and acceleration) [m]."""

    def __init__(self, x: float) -> None:
        import numpy as np

        self._v = np.array([float(x), 0.0, 0.0])

    def __call__(self, t: float) -> Any:
        return self._v.copy()


class TrajectorySection(BaseModel):
    """The reference x_r(t) per axis: Appendix D's circle, a point to hold (x1, x2 numbers), or
    user expressions in t (metres)."""

    model_config = _CFG
    kind: Literal["circle", "expression", "hold"] = "circle"
    amp: float = Field(0.07, description="circle radius [m] (Appendix D amp)")
    period: float = Field(4.0, description="circle period [s] (Appendix D period)")
    x1: str | None = Field(None, description="axis-1 expression in t [m] (kind = expression)")
    x2: str | None = Field(None, description="axis-2 expression in t [m] (kind = expression)")

    @field_validator("x1", "x2", mode="before")
    @classmethod
    def _number_is_expression(cls, v: Any) -> Any:
        return repr(float(v)) if isinstance(v, int | float) and not isinstance(v, bool) else v

    @model_validator(mode="after")
    def _check(self) -> TrajectorySection:
        if self.kind == "circle":
            if not (self.amp > 0 and math.isfinite(self.amp)):
                raise ValueError(f"trajectory.amp = {self.amp!r} must be > 0 m")
            if not (self.period > 0 and math.isfinite(self.period)):
                raise ValueError(f"trajectory.period = {self.period!r} must be > 0 s")
        elif self.x1 is None or self.x2 is None:
            raise ValueError(f"trajectory kind = {self.kind!r} needs both x1 and x2")
        elif self.kind == "hold":
            for name in ("x1", "x2"):
                try:
                    float(getattr(self, name))
                except ValueError:
                    raise ValueError(
                        f"trajectory.{name} = {getattr(self, name)!r} must be a number [m] "
                        "for kind = 'hold'"
                    ) from None
        return self

    def build(self) -> list[Any]:
        """One trajectory per axis (``traj(t) -> [x_r, x_r_dot, x_r_ddot]``)."""
        if self.kind == "circle":
            return [tr.circle_axis1(self.amp, self.period), tr.circle_axis2(self.amp, self.period)]
        if self.kind == "hold":
            return [_Hold(float(self.x1)), _Hold(float(self.x2))]
        return [tr.expression(self.x1), tr.expression(self.x2)]


class BackendSection(BaseModel):
    """Which I/O backend and carrier; ``connect = false`` lets ``rig run`` start a virtual rig."""

    model_config = _CFG
    name: str = Field("can", description="backend: can | sim | an entry point of rig.io_backends")
    connect: bool = Field(False, description="use a rig that is already running")
    transport: Literal["can", "zenoh"] = Field("can", description="carrier of the can backend")
    can_interface: str = Field("udp_multicast", description="python-can interface name")
    can_channel: str | None = Field(
        None, description="python-can channel (udp_multicast: a multicast group; default: auto)"
    )
    can_port: int | None = Field(None, description="udp_multicast port (default: auto)")
    endpoint: str | None = Field(
        None, description="zenoh endpoint of the rig, e.g. tcp/127.0.0.1:7448 (default: auto)"
    )
    calibration: str | None = Field(None, description="calibration TOML (its hash is logged)")
    calibration_hash: str | None = Field(
        None, description="refuse a calibration of another content hash (config.toml says it)"
    )
    auth_key_file: str | None = Field(
        None,
        description="message authentication key file (hex, mode 600) shared with the rig: "
        "command frames carry a truncated MAC (drivers.secoc); a virtual rig started here gets "
        "it too. Default: lease session ids only",
    )
    options: dict[str, Any] = Field(default_factory=dict, description="extra backend options")
    startup_timeout_s: float = Field(20.0, description="wait this long for the first sample [s]")
    sample_timeout_s: float | None = Field(
        None,
        description="read timeout per cycle [s]; default: 0.7 period (realtime), 1 s (lockstep)",
    )

    @model_validator(mode="after")
    def _check(self) -> BackendSection:
        positive_finite("backend", "startup_timeout_s", self.startup_timeout_s)
        positive_finite("backend", "sample_timeout_s", self.sample_timeout_s)
        if self.can_port is not None and not 1 <= self.can_port <= 65535:
            raise ValueError(f"backend.can_port = {self.can_port} must be a port 1..65535")
        from rig.connection.backends import check_settings_fit

        check_settings_fit(self)
        if self.name == "can":
            from drivers.backends.carrier import check_carrier
            from rig.connection.backends import check_bus_options

            interface = "zenoh" if self.transport == "zenoh" else self.can_interface
            try:
                if self.transport == "can":
                    check_carrier(self.can_interface, self.can_channel)
                check_bus_options(interface, self.options, self.endpoint)
            except ValueError as exc:
                raise ValueError(f"backend.{exc}") from None
        if self.name == "can" and self.transport == "zenoh" and self.endpoint is not None:
            from drivers.zenoh_config import check_endpoint

            check_endpoint(self.endpoint, "backend.endpoint")
        if self.auth_key_file is not None:
            try:
                load_key(self.auth_key_file)
            except AuthKeyError as exc:
                raise ValueError(f"backend.auth_key_file: {exc}") from None
        return self


class VirtualRigSection(BaseModel):
    """The virtual rig ``rig run`` starts (``python -m virtual_hw``) when not ``connect``."""

    model_config = _CFG
    config: str | None = Field(None, description="its TOML (virtual-hw --virtual-config)")
    watchdog_ms: float = Field(50.0, description="virtual-hw --watchdog-ms")
    start_at_reference: bool = Field(
        True, description="reset the plant to the pose of x_r(0) before the run (reset_plant)"
    )
    extra_args: list[str] = Field(default_factory=list, description="more virtual-hw arguments")
    stop_timeout_s: float = Field(5.0, description="SIGTERM, then SIGKILL after this [s]")
    sched_fifo: bool = Field(
        True, description="run the virtual rig SCHED_FIFO in real time (when permitted)"
    )
    priority: int | None = Field(
        None,
        description="its SCHED_FIFO priority, at most timing.priority (default: the same when "
        "they share a CPU, see share_cpu, else 10 below): on a shared CPU the rig runs only "
        "while the loop waits (SCHED_FIFO never preempts an equal priority) and gives the CPU "
        "back once a sample pair is out; applied by the rig on the bus (--rt-priority)",
    )
    cpus: list[int] = Field(
        default_factory=list, description="its CPU affinity (virtual-hw --cpus; empty: leave)"
    )
    share_cpu: Literal["auto", "always", "split", "never"] = Field(
        "auto",
        description="pin the loop and this rig to one CPU (picked by process id) in real "
        "time, the rig not above the loop, and keep this process (logger, telemetry) off that "
        "CPU: a stall of the CPU (a vCPU frozen by the hypervisor) pauses the emulated "
        "hardware and the loop together instead of tripping the watchdog or missing samples, "
        "and the rig's and the loop's hand-offs stay on one CPU; auto: that, or split when the "
        "carrier is Zenoh (its delivery threads), nothing when timing.cpus / virtual_rig.cpus "
        "is set; split: the "
        "loop alone on one CPU, the rig and this process on the others (no cache or CPU "
        "time shared with the emulated hardware); never: no affinity at all",
    )

    @field_validator("priority")
    @classmethod
    def _prio(cls, v: int | None) -> int | None:
        if v is not None and not 1 <= v <= 99:
            raise ValueError(f"virtual_rig.priority = {v} must be in 1..99 (SCHED_FIFO)")
        return v

    @model_validator(mode="after")
    def _check(self) -> VirtualRigSection:
        positive_finite("virtual_rig", "watchdog_ms", self.watchdog_ms)
        positive_finite("virtual_rig", "stop_timeout_s", self.stop_timeout_s)
        if self.config is not None:
            # imported here: `rig --help` and `rig virtual-hw` stay free of the emulator
            from rig.connection.virtual_rig import virtual_config_error

            err = virtual_config_error(self.config)  # before any process starts
            if err is not None:
                raise ValueError(f"virtual_rig.config = {self.config!r}: {err}")
        return self


class SafetySection(BaseModel):
    """Safety supervisor limits (rig.run.safety). Defaults fit the Chapter 5 arm.

    Joint angles: the potentiometers read +-10 V = +-2.09 rad about their offsets (q1: pi/2),
    so readings at or beyond the limits below mean a rail (disconnected) or a lost arm; the
    experiment stays within q1 in [0.8, 1.5] rad, q2 in [0.65, 1.4] rad (Fig. 5.5). The elbow
    limits keep the arm off the singular configurations q2 = 0 and pi. Rates: the circle needs
    under 1 rad/s; the tachos rail at 16.7 rad/s. Force: the experiment stays above -5 N
    (Fig. 5.6e); the gauge rails at 90 N.
    """

    model_config = _CFG
    max_missed: int = Field(20, description="stop after this many missed samples in a row")
    dead_rig_s: float = Field(
        1.5,
        description="stop when no sample has arrived for this long [s] of wall time (a dead rig "
        "in lockstep, where each sample may wait seconds, is found this fast)",
    )
    q1_min: float = Field(0.0, description="joint 1 lower limit [rad]")
    q1_max: float = Field(3.0, description="joint 1 upper limit [rad]")
    q2_min: float = Field(0.15, description="joint 2 lower limit [rad] (singular at 0)")
    q2_max: float = Field(2.0, description="joint 2 upper limit [rad]")
    q_dot_max: float = Field(8.0, description="|joint rate| limit [rad/s]")
    force_max_N: float = Field(40.0, description="|F1| limit [N]")
    stop_on_hw_fault: bool = Field(True, description="stop on a rig fault flag")
    start_distance_max_m: float = Field(
        0.01, description="farthest the arm starts from x_r(0) [m] on a rig not reset there"
    )
    foreign_frames_max: int = Field(
        20,
        description="stop when the rig has refused this many command frames from another "
        "sender during the run (SAMPLE_META refused: not this loop's lease, or a bad MAC); "
        "the first one is logged as an event",
    )

    @model_validator(mode="after")
    def _check(self) -> SafetySection:
        for name in ("q1_min", "q1_max", "q2_min", "q2_max"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"safety.{name} = {v!r} must be a finite angle [rad]")
        for name in ("q_dot_max", "force_max_N", "dead_rig_s", "start_distance_max_m"):
            positive_finite("safety", name, getattr(self, name))
        if self.max_missed < 1:
            raise ValueError(f"safety.max_missed = {self.max_missed} must be >= 1")
        if self.foreign_frames_max < 1:
            raise ValueError(f"safety.foreign_frames_max = {self.foreign_frames_max} must be >= 1")
        if not self.q1_min < self.q1_max:
            raise ValueError(f"safety.q1_min = {self.q1_min} must be < q1_max = {self.q1_max}")
        if not self.q2_min < self.q2_max:
            raise ValueError(f"safety.q2_min = {self.q2_min} must be < q2_max = {self.q2_max}")
        return self


class TimingSection(BaseModel):
    """Scheduler and real-time settings of the loop process (drivers.host.realtime)."""

    model_config = _CFG
    spin_us: float = Field(200.0, description="busy-wait the last spin_us before a deadline")
    sched_fifo: bool = Field(True, description="SCHED_FIFO when permitted (reported if not)")
    priority: int = Field(50, description="SCHED_FIFO priority 1..99")
    cpus: list[int] = Field(default_factory=list, description="CPU affinity (empty: leave)")
    mlockall: bool = Field(True, description="lock memory when permitted")
    gc_freeze: bool = Field(True, description="gc.freeze() + disable after start-up")
    cpu_latency_us: int = Field(
        0,
        ge=-1,
        description="while the loop runs, every CPU wakes within this [us] (PM QoS, "
        "/dev/cpu_dma_latency, when permitted): 0 = idle CPUs poll instead of halting, so a "
        "wake-up (the rig's reply, the next deadline) is not a VM exit and a cold start; "
        "-1 = leave the machine's setting",
    )
    logger: Literal["process", "thread"] = Field(
        "process", description="log writer in the parent process or a thread of the loop"
    )
    pacing: Literal["auto", "realtime"] = Field(
        "auto",
        description="auto: the backend's timing decides; realtime: pace on deadlines even "
        "against a lockstep backend (rig bench over sim)",
    )

    @field_validator("priority")
    @classmethod
    def _prio(cls, v: int) -> int:
        if not 1 <= v <= 99:
            raise ValueError(f"timing.priority = {v} must be in 1..99 (SCHED_FIFO)")
        return v


class LoggingSection(BaseModel):
    model_config = _CFG
    flush_interval_s: float = Field(0.5, description="MCAP flush interval [s] (<= 1 s)")
    ring_capacity: int = Field(1 << 16, description="records buffered between loop and logger")

    @field_validator("flush_interval_s")
    @classmethod
    def _flush(cls, v: float) -> float:
        if not 0 < v <= 1.0:
            raise ValueError(f"logging.flush_interval_s = {v} must satisfy 0 < v <= 1 s")
        return v

    @field_validator("ring_capacity")
    @classmethod
    def _ring(cls, v: int) -> int:
        if not 64 <= v <= 1 << 24:
            raise ValueError(f"logging.ring_capacity = {v} must satisfy 64 <= records <= 2**24")
        return v


class TelemetrySection(BaseModel):
    """Decimated state over Zenoh for UIs (key ``rig/telemetry/<rig_id>``)."""

    model_config = _CFG
    enabled: bool = Field(True, description="publish telemetry")
    telemetry_endpoint: str = Field("tcp/127.0.0.1:7447", description="zenoh endpoint")
    telemetry_mode: Literal["listen", "connect"] = Field("listen", description="listen|connect")
    publish_hz: float = Field(
        50.0, ge=30.0, allow_inf_nan=False, description="publish rate [Hz] (>= 30)"
    )

    @model_validator(mode="after")
    def _endpoint(self) -> TelemetrySection:
        from drivers.zenoh_config import check_endpoint

        check_endpoint(self.telemetry_endpoint, "telemetry.telemetry_endpoint")
        return self


class FoxgloveSection(BaseModel):
    """The live view (:mod:`rig.run.live_view`): the run's channels served to Foxglove over its
    WebSocket protocol by the process that writes the log (``rig run --foxglove``)."""

    model_config = _CFG
    enabled: bool = Field(False, description="serve the run live to Foxglove")
    host: str = Field("127.0.0.1", description="address to listen on (loopback by default)")
    port: int = Field(8765, description="TCP port (0: any free port)")

    @field_validator("port")
    @classmethod
    def _port(cls, v: int) -> int:
        if not 0 <= v <= 65535:
            raise ValueError(f"foxglove.port = {v} must be in 0..65535")
        return v


class InjectSection(BaseModel):
    """Test-only fault injection (safety tests): off unless set."""

    model_config = _CFG
    controller_exception_at_s: float | None = Field(None, description="raise in controller [s]")
    nan_at_s: float | None = Field(None, description="inject a NaN at this run time [s]")
    nan_in: Literal["measurement", "u", "tau"] = Field("u", description="where the NaN goes")


class ExperimentConfig(BaseModel):
    """A complete experiment: everything ``rig run`` needs (see the module docstring)."""

    model_config = _CFG
    run: RunSection = Field(default_factory=RunSection)
    controller: ControllerParams = Field(default_factory=ControllerParams)
    trajectory: TrajectorySection = Field(default_factory=TrajectorySection)
    backend: BackendSection = Field(default_factory=BackendSection)
    virtual_rig: VirtualRigSection = Field(default_factory=VirtualRigSection)
    safety: SafetySection = Field(default_factory=SafetySection)
    timing: TimingSection = Field(default_factory=TimingSection)
    logging: LoggingSection = Field(default_factory=LoggingSection)
    telemetry: TelemetrySection = Field(default_factory=TelemetrySection)
    foxglove: FoxgloveSection = Field(default_factory=FoxgloveSection)
    inject: InjectSection = Field(default_factory=InjectSection)

    @model_validator(mode="after")
    def _rig_not_above_the_loop(self) -> ExperimentConfig:
        vr = self.virtual_rig.priority
        if vr is not None and vr > self.timing.priority:
            raise ValueError(
                f"virtual_rig.priority = {vr} is above timing.priority = {self.timing.priority}: "
                "on the CPU they share the virtual rig would preempt the loop's computation "
                "(leave it unset for the loop's priority, or set it lower)"
            )
        return self

    @model_validator(mode="after")
    def _force_within_the_limit(self) -> ExperimentConfig:
        """The desired contact force F_d must lie inside the force limit the run stops at:
        otherwise the arm pushes until the safety supervisor stops it at contact."""
        f_d, f_max = self.controller.F_d, self.safety.force_max_N
        if abs(f_d) >= f_max:
            raise ValueError(
                f"controller.F_d = {f_d:g} N is not inside safety.force_max_N = {f_max:g} N: "
                "the run would stop on the force limit at contact (F_d is in newtons)"
            )
        return self

    def rig_priority(self) -> int:
        """SCHED_FIFO priority of a virtual rig started for this run: ``virtual_rig.priority``;
        by default the loop's ``timing.priority`` when the two share one CPU (the plan of
        ``virtual_rig.share_cpu``: the rig then gives the CPU up after each reply), else 10
        below it (on CPUs of its own, or none: the loop's wake-up always comes first)."""
        vr, t = self.virtual_rig.priority, self.timing
        if vr is not None:
            return vr
        if t.cpus and list(t.cpus) == list(self.virtual_rig.cpus):
            return t.priority
        return max(1, t.priority - 10)

    def sample_timeout_s(self) -> float:
        """Per-cycle read timeout: 0.7 period in real time, :data:`LOCKSTEP_SAMPLE_TIMEOUT_S` in
        lockstep (the rig integrates; a lost reply is asked for again every 50 ms)."""
        if self.backend.sample_timeout_s is not None:
            return self.backend.sample_timeout_s
        return 0.7 * self.run.period_s if self.run.mode == "realtime" else LOCKSTEP_SAMPLE_TIMEOUT_S


def load_experiment(
    path: Path | None = None, overrides: list[str] | None = None, *, defaults: bool = True
) -> ExperimentConfig:
    """Shipped defaults (thesis experiment) < ``path`` < ``overrides``; validated."""
    data: dict[str, Any] = read_toml(default_scenario_path()) if defaults else {}
    if path is not None:
        data = check_file(ExperimentConfig, _merge(data, read_toml(path)), path)
    data = apply_overrides(ExperimentConfig, data, overrides or [])
    return validate(ExperimentConfig, data)


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def resolve_config(
    config: Path | None = None,
    sets: list[str] | None = None,
    **cli: Any,
) -> ExperimentConfig:
    """Shipped thesis experiment < ``--config`` < command-line options < ``--set``. A virtual
    rig started with ``virtual_rig.config`` is the rig its TOML names (``run.rig_id`` then
    follows it, unless the experiment file or a ``--set`` names the rig)."""
    data = read_toml(default_scenario_path())
    given = read_toml(config) if config is not None else {}
    data = check_file(ExperimentConfig, _merge(data, given), config)
    opts: dict[str, dict[str, Any]] = {}

    def put(section: str, key: str, value: Any) -> None:
        if value is not None:
            opts.setdefault(section, {})[key] = value

    put("run", "rate_hz", cli.get("rate"))
    put("run", "duration_s", cli.get("duration"))
    put("run", "mode", cli.get("mode"))
    put("run", "seed", cli.get("seed"))
    put("backend", "name", cli.get("backend"))
    if cli.get("connect"):
        put("backend", "connect", True)
    put("backend", "transport", cli.get("transport"))
    put("backend", "can_interface", cli.get("can_interface"))
    put("backend", "can_channel", cli.get("can_channel"))
    put("backend", "can_port", cli.get("can_port"))
    put("backend", "endpoint", cli.get("endpoint"))
    if cli.get("calibration") is not None:
        put("backend", "calibration", str(cli["calibration"]))
    put("telemetry", "telemetry_endpoint", cli.get("telemetry_endpoint"))
    if cli.get("telemetry") is not None:
        put("telemetry", "enabled", bool(cli["telemetry"]))
    if cli.get("foxglove"):
        put("foxglove", "enabled", True)
    put("foxglove", "port", cli.get("foxglove_port"))
    if cli.get("virtual_config") is not None:
        put("virtual_rig", "config", str(cli["virtual_config"]))
    put("backend", "auth_key_file", cli.get("auth_key_file") and str(cli["auth_key_file"]))
    data = _merge(data, opts)
    try:
        data = apply_overrides(ExperimentConfig, data, list(sets or []))
    except ConfigError as err:
        raise ConfigError(virtual_rig_key_hint(str(err))) from None
    set_values = {s.split("=", 1)[0].strip(): s.split("=", 1)[-1] for s in sets or []}
    connect = data.get("backend", {}).get("connect")
    if connect:
        refuse_virtual_rig_options(cli, set(set_values))
    named_here = "rig_id" in given.get("run", {}) or bool(
        {"rig_id", "run.rig_id"} & set(set_values)
    )
    vr_file = data.get("virtual_rig", {}).get("config")
    if not named_here and vr_file and not connect:
        # the virtual rig started here is the rig its TOML names (its calibration file's rig)
        data["run"] = {**data.get("run", {}), "rig_id": started_rig_id(vr_file)}
    resolved = validate(ExperimentConfig, data)
    if resolved.backend.name not in ("can", "sim"):  # an operator's rig: no virtual rig started
        refuse_virtual_rig_options(cli, set(set_values), resolved.backend.name)
    asked = [cli.get("mode")] + [v.strip().strip("'\"") for k, v in set_values.items()
                                 if k in ("mode", "run.mode")]  # fmt: skip
    asked.append(given.get("run", {}).get("mode"))
    named = [m for m in asked if m in ("realtime", "lockstep")]
    b = resolved.backend
    if b.connect and b.name == "can" and named and "mode" not in b.options:
        # a rig this run connects to decides the timing unless the run names one (--mode,
        # --set run.mode, its --config): then the rig must run it, or the run is refused
        # before its first cycle (drivers.errors.TimingMismatchError)
        mode = resolved.run.mode  # the one named last in precedence order
        data["backend"] = {**data.get("backend", {}), "options": {**b.options, "mode": mode}}
        resolved = validate(ExperimentConfig, data)
    sim_auto = resolved.backend.name == "sim" and resolved.timing.pacing == "auto"
    if sim_auto and "realtime" in asked:
        raise ConfigError(
            "run.mode = 'realtime' with backend.name = 'sim': the in-process virtual rig is "
            "lockstep (it advances one period per request); use --mode lockstep, the virtual "
            "rig process (--backend can, the default) for real time, or --set "
            "timing.pacing=realtime to pace the in-process rig on the loop's deadlines"
        )
    if sim_auto and resolved.run.mode != "lockstep":
        # the in-process rig runs lockstep: the resolved file (a run's config.toml) says so,
        # and runs again as it ran
        data["run"] = {**data.get("run", {}), "mode": "lockstep"}
        resolved = validate(ExperimentConfig, data)
    return resolved
