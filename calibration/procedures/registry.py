"""The registry of procedures: which procedure calibrates each signal, and in what order."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields
from typing import Any, get_type_hints

from calibration.procedures.base import Procedure
from calibration.procedures.gauge import GaugeProcedure
from calibration.procedures.motor import MotorProcedure
from calibration.procedures.params import check_value
from calibration.procedures.potentiometer import PotentiometerProcedure
from calibration.procedures.tacho import TachoProcedure
from calibration.procedures.zero import ZeroProcedure

#: signal -> (procedure class, its fixed constructor arguments), in calibration order: each
#: procedure uses only the signals before it (a tacho's ``pot`` method the pot, a motor the gauge,
#: the pots and its tacho).
PROCEDURES: dict[str, tuple[type[Procedure], dict[str, Any]]] = {
    "q1": (PotentiometerProcedure, {"joint": 1}),
    "q2": (PotentiometerProcedure, {"joint": 2}),
    "q1_dot": (TachoProcedure, {"joint": 1}),
    "q2_dot": (TachoProcedure, {"joint": 2}),
    "F1": (GaugeProcedure, {}),
    "tau1": (MotorProcedure, {"motor": 1}),
    "tau2": (MotorProcedure, {"motor": 2}),
}
#: every calibrated signal, in calibration order (not ``drivers.signals.SIGNALS``, the channel
#: order of the calibration file).
CALIBRATED_SIGNALS: tuple[str, ...] = tuple(PROCEDURES)
#: the signals whose procedures run after the AD channel offsets (``zero``)
AFTER_ZERO: tuple[str, ...] = ("zero", "q1_dot", "q2_dot", "F1")


def options(signal: str) -> dict[str, Any]:
    """The parameters of ``signal``'s procedure (``signal`` may be ``"zero"``) that ``rig
    calibrate --set SIGNAL.KEY=VALUE`` sets, each with its type (the field's annotation, with its
    bounds: :mod:`.params`): the fields of the procedure's dataclass, less the fixed arguments of
    :data:`PROCEDURES` and the base class's attributes (``signal``, ``title``, ``tolerance``...,
    which code may still pass to :func:`default_procedures`)."""
    if signal == "zero":
        cls, fixed = ZeroProcedure, {}
    elif signal in PROCEDURES:
        cls, fixed = PROCEDURES[signal]
    else:
        raise ValueError(
            f"unknown signal '{signal}' (signals: zero, {', '.join(CALIBRATED_SIGNALS)})"
        )
    hints = get_type_hints(cls, include_extras=True)
    skip = {*fixed, *Procedure.__annotations__}
    return {f.name: hints[f.name] for f in fields(cls) if f.init and f.name not in skip}


def check_option(signal: str, key: str, value: Any, text: str | None = None) -> Any:
    """``value`` of the parameter ``key`` of ``signal``'s procedure, checked against its type
    and bounds (:func:`options`; a list becomes a tuple). A :class:`ValueError` names the key
    and the value (``text``: as typed) and says what the value must be, or lists the keys."""
    opts = options(signal)
    if key not in opts:
        raise ValueError(f"unknown key '{signal}.{key}' (keys of {signal}: {', '.join(opts)})")
    try:
        return check_value(opts[key], value)
    except ValueError as exc:
        shown = text if text is not None else repr(value)
        raise ValueError(f"{signal}.{key} = {shown} {exc}") from None


def unused_overrides(
    procs: Sequence[Procedure], overrides: dict[str, dict[str, Any]] | None
) -> list[str]:
    """The ``--set`` keys (``"tau1.contacts"``) for procedures that are not among ``procs``:
    they change nothing in this calibration (``--signals F1 --set tau1.contacts=80``)."""
    running = {p.signal for p in procs}
    return [f"{s}.{k}" for s, kw in (overrides or {}).items() if s not in running for k in kw]


def default_procedures(
    signals: Sequence[str] | None = None,
    *,
    tacho_method: str = "rate",
    overrides: dict[str, dict[str, Any]] | None = None,
) -> list[Procedure]:
    """The procedures for ``signals`` (default: all) in dependency order, ``zero`` first when a
    tacho or the gauge is calibrated. ``overrides`` maps a signal (or ``"zero"``) to constructor
    arguments, e.g. ``{"F1": {"repeats": 10}}``, each checked by :func:`check_option` (a
    ``ValueError`` before any procedure is built); a tacho's ``method`` defaults to
    ``tacho_method``. Overrides for procedures that do not run are not used
    (:func:`unused_overrides` names them)."""
    wanted = list(CALIBRATED_SIGNALS) if not signals else list(signals)
    unknown = [s for s in wanted if s not in PROCEDURES and s != "zero"]
    if unknown:
        raise ValueError(
            f"unknown signal(s) {', '.join(unknown)}: choose from {', '.join(CALIBRATED_SIGNALS)}"
        )
    ov = {
        s: {
            k: v if k in Procedure.__annotations__ else check_option(s, k, v) for k, v in kw.items()
        }
        for s, kw in (overrides or {}).items()
    }
    procs: list[Procedure] = []
    if any(s in wanted for s in AFTER_ZERO):
        procs.append(ZeroProcedure(**ov.get("zero", {})))
    for s, (cls, fixed) in PROCEDURES.items():
        if s not in wanted:
            continue
        kw = ov.get(s, {})
        if cls is TachoProcedure:
            kw = {"method": tacho_method, **kw}
        procs.append(cls(**fixed, **kw))
    return procs
