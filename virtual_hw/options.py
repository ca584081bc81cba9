"""The ``virtual-hw`` command line, parsed: :class:`Options` (what :mod:`virtual_hw.cli` reads and
:mod:`virtual_hw.process` serves with)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Literal

from drivers.host.cli import DEFAULT_SEED

__all__ = ["LogLevel", "Mode", "Options", "Transport"]

Transport = Literal["can", "zenoh"]
Mode = Literal["realtime", "lockstep"]
LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]


@dataclass(frozen=True)
class Options:
    """The ``virtual-hw`` options, parsed (field names are the options' without ``--``)."""

    transport: Transport = "can"
    can_interface: str = "udp_multicast"
    can_channel: str | None = None
    can_port: int | None = None
    can_bitrate: int | None = None
    can_config: str | None = None
    can_context: str | None = None
    can_option: tuple[str, ...] = ()
    endpoint: str = "tcp/127.0.0.1:7448"  # off 7447, rig run's telemetry
    zenoh_connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    zenoh_tls_ca: str | None = None
    zenoh_tls_cert: str | None = None
    zenoh_tls_key: str | None = None
    zenoh_mtls: bool | None = None
    zenoh_auth_dictionary: str | None = None
    zenoh_allow_loop: str | None = None
    zenoh_allow_cn: tuple[str, ...] = ()
    zenoh_allow_user: tuple[str, ...] = ()
    mode: Mode = "realtime"
    seed: int = DEFAULT_SEED
    virtual_config: str | None = None
    watchdog_ms: float | None = None
    rig_id: str | None = None
    auth_key: str | None = None
    lease_timeout_s: float | None = None
    rt_priority: int = 0
    cpus: tuple[int, ...] | None = None
    log_level: LogLevel = "INFO"

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Options:
        """From the command's parameters (repeatable options as tuples, paths as text)."""
        kw: dict[str, Any] = {}
        for f in fields(cls):
            v = params.get(f.name)
            if f.name in ("can_option", "zenoh_connect", "zenoh_allow_cn", "zenoh_allow_user"):
                v = tuple(v or ())
            elif f.name == "cpus":
                v = None if v is None else tuple(v)
            elif v is not None and f.name in _PATHS:
                v = str(v)
            if v is None and f.name in _DEFAULTED:
                continue
            kw[f.name] = v
        return cls(**kw)


#: fields that are file names (given as text to the bus and the config loader)
_PATHS = frozenset(
    {"can_config", "zenoh_config", "zenoh_tls_ca", "zenoh_tls_cert", "zenoh_tls_key",
     "zenoh_auth_dictionary", "virtual_config", "auth_key"}
)  # fmt: skip
#: fields with a non-None default: absent from the parameters means the default
_DEFAULTED = frozenset(
    {"transport", "can_interface", "endpoint", "mode", "seed", "rt_priority", "log_level"}
)
