"""Load and open the I/O backend a run or a calibration talks to (``[backend]`` of the experiment).

The backend is found by name (``drivers.backends.load_backend``: ``can``, ``sim``, or an operator's
package registered under the ``rig.io_backends`` entry point group); the options come from the
experiment's ``[backend]`` section in python-can's own terms; the signal map is Appendix D's
constants or the calibration file's.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import can

from drivers.backends import BackendError, load_backend
from drivers.calibration_file import load_calibration
from drivers.errors import CalibrationError, OpenRefusedError, TimingMismatchError
from drivers.signals import SignalMap

if TYPE_CHECKING:
    from rig.run.experiment import ExperimentConfig


class Carrier(Protocol):
    """Where a rig is reached over ``can``: ``rig run``'s ``[backend]`` section and calibration's
    :class:`calibration.session.RigConnection` both have these fields."""

    transport: str
    can_interface: str
    can_channel: str | None
    can_port: int | None
    endpoint: str | None
    connect: bool
    auth_key_file: str | None


def can_options(c: Carrier, *, rig_id: str, mode: str) -> dict[str, Any]:
    """``load_backend("can", ...)`` keywords in python-can's names: ``interface``, ``channel``,
    udp_multicast ``port``; Zenoh: ``channel`` = the rig id and ``endpoint`` to connect to; and
    ``mode`` = the timing (a rig we connect to is asked: ``auto``)."""
    opts: dict[str, Any] = {}
    if c.transport == "zenoh":
        opts["interface"] = "zenoh"
        opts["channel"] = c.can_channel or rig_id
        if c.endpoint:
            opts["endpoint"] = c.endpoint
    else:
        opts["interface"] = c.can_interface
        if c.can_channel:
            opts["channel"] = c.can_channel
        if c.can_port:
            opts["port"] = c.can_port
    opts["mode"] = "auto" if c.connect else mode
    if c.auth_key_file:
        opts["auth_key_file"] = c.auth_key_file
    return opts


def backend_options(config: ExperimentConfig) -> dict[str, Any]:
    """Keyword options for ``drivers.backends.load_backend`` from the ``[backend]`` section.

    ``can``: python-can names (``interface``, ``channel``, udp_multicast ``port``; Zenoh:
    ``channel`` = the rig id and ``endpoint`` to connect to) and ``mode`` = the timing (a rig we
    connect to is asked: ``auto``). ``sim``: the in-process virtual rig (lockstep only).
    """
    b = config.backend
    opts: dict[str, Any] = {}
    if b.name == "can":
        opts = can_options(b, rig_id=config.run.rig_id, mode=config.run.mode)
    elif b.name == "sim":
        opts["mode"] = "lockstep"
        opts["seed"] = config.run.seed
        if config.virtual_rig.config:
            opts["config"] = config.virtual_rig.config
        opts["watchdog_ms"] = config.virtual_rig.watchdog_ms
    opts.update(b.options)
    return opts


#: the interfaces whose every keyword is known here (their constructors name them all); an
#: option for another interface (real CAN hardware) goes to it unchecked
CHECKED_INTERFACES = ("udp_multicast", "zenoh", "virtual")


def check_bus_options(
    interface: str, options: Mapping[str, Any], endpoint: str | None = None
) -> None:
    """``ValueError`` naming a ``[backend.options]`` key that neither the ``can`` backend nor
    the python-can ``interface`` takes (for :data:`CHECKED_INTERFACES`): python-can drops an
    unknown keyword silently, so a misspelt ``tls_cert`` would run without it. Zenoh: its
    session settings too (:func:`drivers.zenoh_bus.session_config`, connecting to
    ``endpoint``): a missing or non-PEM file, TLS with a ``tcp/`` endpoint, ... are refused
    now, not retried as a bus that fails to open until the start-up timeout."""
    import difflib
    import importlib
    import inspect

    from drivers.backends.can_backend import CanBackend
    from drivers.backends.carrier import UDP_MULTICAST_LAN_OPTION

    if interface not in CHECKED_INTERFACES or not options:
        return

    def named(fn: Any) -> set[str]:
        kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
        return {n for n, p in inspect.signature(fn).parameters.items() if p.kind in kinds}

    module, cls = can.interfaces.BACKENDS[interface]
    bus_cls = getattr(importlib.import_module(module), cls)
    session = frozenset(getattr(bus_cls, "session_keywords", ()))  # zenoh's session config
    known = (named(CanBackend.__init__) | named(bus_cls.__init__) | named(can.BusABC.__init__)
             | session | {"mode", "endpoint", UDP_MULTICAST_LAN_OPTION}) - {"self"}  # fmt: skip
    for key in options:
        if key not in known:
            near = difflib.get_close_matches(key, sorted(known), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ValueError(f"options.{key} is not an option of the {interface} bus{hint}")
    if session:
        from drivers.zenoh_bus import session_config

        # "mode" in the options is the can backend's timing, not the zenoh session's mode
        given = {k: v for k, v in options.items() if k in session and k != "mode"}
        if given:
            try:
                session_config("check", **{"connect": endpoint, **given})
            except ValueError as exc:
                raise ValueError(f"options.{exc}") from None


def check_backend_options(name: str, options: Mapping[str, Any]) -> None:
    """``ValueError`` naming a ``[backend.options]`` key that backend ``name`` (``sim``, an
    operator's) does not take: its constructor's keywords, unless it takes ``**kwargs``. Found
    before any process starts, not as a TypeError at start-up. A backend that does not load is
    left to the run, which says why."""
    import difflib
    import inspect

    from drivers.backends import backend_class

    if not options:
        return
    try:
        params = inspect.signature(backend_class(name)).parameters
    except (BackendError, TypeError, ValueError):
        return
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    known = sorted(n for n, p in params.items() if p.kind in kinds)
    for key in options:
        if key not in known:
            near = difflib.get_close_matches(key, known, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ValueError(
                f"options.{key} is not an option of the {name} backend (it takes: "
                f"{', '.join(known) or 'none'}){hint}"
            )


#: ``[backend.options]`` keys whose values are secrets (a Zenoh login's password): recorded as
#: ``***`` in a run's config.toml and log, which are shared as results are
SECRET_OPTIONS = ("password",)


def recorded_config(
    config: ExperimentConfig, calibration_hash: str | None = None
) -> ExperimentConfig:
    """``config`` as a run records it (config.toml, the log's config): the
    :data:`SECRET_OPTIONS` values replaced by ``***`` (a run again from its config.toml is
    given them again, ``--set backend.options=...``); the files it names (calibration, key
    file, the virtual rig's TOML) as absolute paths, so that it runs again from any directory;
    and the calibration's content hash as ``backend.calibration_hash``, so that a run again from
    it refuses the file once its content changed."""
    b, vr = config.backend, config.virtual_rig

    def absolute(path: str | None) -> str | None:
        return None if path is None else str(Path(path).expanduser().absolute())

    hidden = {k: "***" for k in SECRET_OPTIONS if b.options.get(k)}
    backend = b.model_copy(
        update={
            "options": {**b.options, **hidden},
            "calibration": absolute(b.calibration),
            "auth_key_file": absolute(b.auth_key_file),
            "calibration_hash": calibration_hash or b.calibration_hash,
        }
    )
    return config.model_copy(
        update={
            "backend": backend,
            "virtual_rig": vr.model_copy(update={"config": absolute(vr.config)}),
        }
    )


def open_backend(config: ExperimentConfig, should_stop: Callable[[], bool] | None = None) -> Any:
    """Load and open the configured backend (:func:`open_retrying`, for up to
    ``backend.startup_timeout_s``) and check that it runs the run's timing."""
    be = open_retrying(
        config.backend.name,
        lambda: backend_options(config),
        config.backend.startup_timeout_s,
        should_stop=should_stop,
        setting="backend.startup_timeout_s",
    )
    try:
        check_timing(config, be)
    except BaseException:
        with contextlib.suppress(Exception):
            be.close()
        raise
    return be


def open_retrying(
    name: str,
    options: Callable[[], dict[str, Any]],
    timeout_s: float,
    *,
    should_stop: Callable[[], bool] | None = None,
    gone: Callable[[], bool] | None = None,
    setting: str = "startup_timeout_s",
) -> Any:
    """Load backend ``name`` with ``options()`` and open it, retrying a rig that is not up yet
    (a process just started, a rig still booting: a ``BackendError``) for up to ``timeout_s``
    [s]; the one home of that retry, for ``rig run`` and a calibration alike.

    - A refusal (:class:`drivers.errors.OpenRefusedError`: another loop holds the rig, it runs
      another timing, two rigs answer) is raised at once: waiting would not help. Any other
      exception is not a rig coming up and is raised at once too.
    - Every failed attempt's backend is closed (its heartbeats stopped) before the next.
    - Every attempt uses the first one's lease session (a backend with a ``session``): a rig
      that starts late may answer a probe of an earlier attempt, and that answer must be this
      loop's, not a lease the next attempt has to wait out (and, lockstep, one more sample of
      the plant). An attempt's probe (``can``: ``open_timeout_s``) never outlasts the time left.
    - ``should_stop()`` true (a stop asked for) or ``gone()`` true (the rig's process exited)
      ends the retries with the last error; ``setting`` names ``timeout_s`` in the message."""
    start = time.monotonic()
    deadline = start + timeout_s
    attempts = 0
    same_session: dict[str, int] = {}

    def stop_now() -> bool:  # an attempt waiting for the rig gives up at once (open_should_stop)
        return bool((should_stop is not None and should_stop()) or (gone is not None and gone()))

    while True:
        if should_stop is not None and should_stop():
            raise BackendError("start-up stopped before the backend opened: a stop was asked for")
        opts = options()
        if name == "can" and "open_timeout_s" not in opts:
            opts["open_timeout_s"] = max(0.5, min(5.0, deadline - time.monotonic()))
        be = load_backend(name, **opts, **same_session)
        with contextlib.suppress(AttributeError):  # a plug-in that takes no attributes
            be.open_should_stop = stop_now if should_stop or gone else None
        attempts += 1
        session = getattr(be, "session", None)
        if isinstance(session, int) and not same_session:
            same_session["session"] = session
        try:
            be.open()
            return be
        except BaseException as exc:
            with contextlib.suppress(Exception):
                be.close()
            if isinstance(exc, OpenRefusedError) or not isinstance(exc, BackendError):
                raise
            if stop_now():
                raise
            if time.monotonic() >= deadline:
                if attempts == 1:
                    raise
                raise BackendError(
                    f"{exc}; gave up after {attempts} attempts in "
                    f"{time.monotonic() - start:.1f} s ({setting} = {timeout_s:g})"
                ) from exc
            time.sleep(0.5)


def check_timing(config: ExperimentConfig, backend: Any) -> None:
    """A backend runs its own timing (``backend.timing``, docs/design.md §3): a run whose
    ``run.mode`` is another one is refused (:class:`drivers.errors.TimingMismatchError`) before
    its first cycle, instead of running in the backend's timing while its config.toml says
    otherwise. The ``can`` backend checks its rig as it opens (a rig connected to without a
    named mode decides it); a lockstep rig paced on deadlines (``timing.pacing = 'realtime'``)
    is either mode."""
    name, mode = config.backend.name, config.run.mode
    ran = getattr(backend, "timing", "realtime")
    if name == "can" or ran == mode or (ran == "lockstep" and config.timing.pacing == "realtime"):
        return
    how = "one period per request" if ran == "lockstep" else "on its own clock"
    raise TimingMismatchError(
        f"backend {name!r} runs {ran} ({how}) and this run asks for {mode} (run.mode): use "
        f"--mode {ran}"
    )


def load_signal_map(config: ExperimentConfig) -> tuple[Any, str | None]:
    """The SignalMap (Appendix D defaults or the calibration file) and the calibration hash.
    A calibration file of another rig (its ``rig_id`` is not ``run.rig_id``), or whose content
    hash is not ``backend.calibration_hash`` when that is given, is refused
    (:class:`drivers.errors.CalibrationError`)."""

    if not config.backend.calibration:
        return SignalMap(), None

    cal = load_calibration(config.backend.calibration)
    pinned = config.backend.calibration_hash
    if pinned and cal.content_hash != pinned:
        raise CalibrationError(
            f"calibration file {config.backend.calibration} has content hash "
            f"{cal.content_hash}, the run asks for {pinned} (backend.calibration_hash, as a "
            "run's config.toml records it): the file changed since that run. Give the file that "
            "run used, or leave backend.calibration_hash out to take this one"
        )
    rig_id = config.run.rig_id
    if cal.rig_id != rig_id:  # another rig's constants would scale this rig's sensors wrongly
        raise CalibrationError(
            f"calibration file {config.backend.calibration} is of rig {cal.rig_id!r}, this run's "
            f"rig is {rig_id!r} (run.rig_id): calibrate this rig (rig calibrate --rig-id "
            f"{rig_id}), or say that this is that rig (--set run.rig_id={cal.rig_id})"
        )
    sm = SignalMap.from_calibration(cal)
    return sm, cal.content_hash


def calibration_edited(path: str | Path, content_hash: str) -> str | None:
    """Why the calibration file at ``path`` reads as edited since it was made: its content hash
    is not the one its ``FILE.report.json`` (written with it by ``rig calibrate`` / ``rig tui``)
    records. None when they agree or there is no report to compare with."""
    import json

    report = Path(path).with_name(Path(path).name + ".report.json")
    try:
        made = json.loads(report.read_text()).get("content_hash")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(made, str) or made == content_hash:
        return None
    return (
        f"calibration file {path} is not the file its report {report.name} was written with "
        f"(content hash {content_hash[:19]}..., the report's {made[:19]}...): edited since"
    )


def check_settings_fit(b: Any) -> None:
    """Refuse (``ValueError``) the settings of ``b`` (a
    :class:`rig.run.experiment.BackendSection`) that its backend and transport would not use,
    instead of ignoring them: any carrier with ``sim`` (the rig in this process) or an
    operator's backend, ``[backend.options]`` its constructor does not take
    (:func:`check_backend_options`), a Zenoh endpoint over CAN, CAN settings over Zenoh; and a
    rig to connect to needs its address (over udp_multicast its group and port, over Zenoh its
    endpoint: nothing is discovered)."""
    redacted = [k for k in SECRET_OPTIONS if b.options.get(k) == "***"]
    if redacted:  # a run again from a recorded config.toml
        raise ValueError(
            f"backend.options.{redacted[0]} = '***' is what a run's config.toml records in its "
            "place: give it again, with the other options of that table (--set "
            '\'backend.options={user="...", password="..."}\')'
        )
    if b.name != "can":
        try:
            check_backend_options(b.name, b.options)
        except ValueError as exc:
            raise ValueError(f"backend.{exc}") from None
    can_keys = {
        "can_interface": None if b.can_interface == "udp_multicast" else b.can_interface,
        "can_channel": b.can_channel,
        "can_port": b.can_port,
    }
    if b.name != "can":
        carrier = {
            "connect": (b.connect or None) if b.name == "sim" else None,
            "transport": None if b.transport == "can" else b.transport,
            **can_keys,
            "endpoint": b.endpoint,
        }
        given = [f"backend.{k} = {v!r}" for k, v in carrier.items() if v is not None]
        if given:
            why = (
                "runs the virtual rig in this process, over no carrier (--backend can: the "
                "virtual rig process, or a rig on a bus)"
                if b.name == "sim"
                else "reaches its rig itself (its settings go in [backend.options])"
            )
            raise ValueError(f"{given[0]} is for the can backend: backend.name = {b.name!r} {why}")
        return
    if b.transport == "can" and b.endpoint is not None:
        raise ValueError(
            f"backend.endpoint = {b.endpoint!r} is a Zenoh endpoint: it is for "
            "backend.transport = 'zenoh' (--transport zenoh); over CAN the rig is on "
            "backend.can_channel / can_port"
        )
    if b.transport == "zenoh":
        given = [f"backend.{k} = {v!r}" for k, v in can_keys.items() if v is not None]
        if given:
            raise ValueError(
                f"{given[0]} is a CAN setting: over Zenoh (backend.transport = 'zenoh') "
                "the rig is at backend.endpoint (--endpoint)"
            )
        if b.connect and b.endpoint is None:
            raise ValueError(
                "backend.connect over Zenoh needs the rig's endpoint (--endpoint, e.g. "
                "tcp/127.0.0.1:7448, where virtual-hw listens unless given --endpoint)"
            )
    elif (
        b.connect
        and b.can_interface == "udp_multicast"
        and (not b.can_channel or b.can_port is None)
    ):
        raise ValueError(
            "backend.connect over udp_multicast needs the rig's group and port "
            "(--can-channel and --can-port, as the rig was given them: virtual-hw prints "
            "them as it starts)"
        )
