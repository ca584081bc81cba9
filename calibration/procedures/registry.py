"""The registry of procedures: which procedure calibrates each signal, and in what order."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from calibration.procedures.base import Procedure
from calibration.procedures.gauge import GaugeProcedure
from calibration.procedures.motor import MotorProcedure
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


def default_procedures(
    signals: Sequence[str] | None = None,
    *,
    tacho_method: str = "rate",
    overrides: dict[str, dict[str, Any]] | None = None,
) -> list[Procedure]:
    """The procedures for ``signals`` (default: all) in dependency order, ``zero`` first when a
    tacho or the gauge is calibrated. ``overrides`` maps a signal (or ``"zero"``) to constructor
    arguments, e.g. ``{"F1": {"repeats": 10}}``; a tacho's ``method`` defaults to
    ``tacho_method``."""
    wanted = list(CALIBRATED_SIGNALS) if not signals else list(signals)
    unknown = [s for s in wanted if s not in PROCEDURES and s != "zero"]
    if unknown:
        raise ValueError(
            f"unknown signal(s) {', '.join(unknown)}: choose from {', '.join(CALIBRATED_SIGNALS)}"
        )
    ov = {k: dict(v) for k, v in (overrides or {}).items()}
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
