"""The per-cycle record: its layout (one definition of every logged field, grouped), and the
nested JSON message and schema the run log writes for it.

Groups (``record_layout``): ``cycle``/``t``/``valid``; ``reference`` (x_r, x_r_dot, x_r_ddot
per axis, Appendix D ``ref_sig1/2``); ``ad_volts`` and ``measurement`` (F1, q1, q1_dot, q2,
q2_dot: AD channel order, ``AD_convert``); ``state`` (x, x_dot in the compliance frame,
``JointToTask``); ``controller`` (the controller's internals); ``command`` (u, tau, DA volts);
``hw`` (the hardware's sequence number, time, dt, status, rx_errors, refused); ``timing``. To log
a new signal: add its name to its group here and its value where the cycle packs that group
(:meth:`rig.run.loop.ControlLoop._record`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from rig.control.controller import AdaptiveSlidingModeController
from rig.run.experiment import ExperimentConfig

#: JSON encoder of the per-cycle messages (NaN and inf are written as null)
_ENCODER = msgspec.json.Encoder()


@dataclass(frozen=True)
class RecordLayout:
    """Names of the columns of a per-cycle record, ``"group.field"`` or a bare top-level name.

    The order is the order of the ``float64`` record. Non-finite values (a missed tick has no
    measurement) are stored as NaN and written to JSON as ``null``.
    """

    names: tuple[str, ...]
    index: dict[str, int] = field(init=False, repr=False, compare=False)
    _groups: tuple[tuple[str | None, tuple[tuple[str, int], ...]], ...] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if len(set(self.names)) != len(self.names):
            dupes = sorted({n for n in self.names if self.names.count(n) > 1})
            raise ValueError(f"record layout has duplicate names: {dupes}")
        object.__setattr__(self, "index", {n: i for i, n in enumerate(self.names)})
        groups: dict[str | None, list[tuple[str, int]]] = {}
        for i, name in enumerate(self.names):
            group, _, leaf = name.rpartition(".")
            groups.setdefault(group or None, []).append((leaf, i))
        object.__setattr__(
            self, "_groups", tuple((g, tuple(members)) for g, members in groups.items())
        )

    @property
    def width(self) -> int:
        return len(self.names)

    def to_message(self, row: Sequence[float]) -> dict[str, Any]:
        """Nested JSON-ready dict of one record (NaN -> None)."""
        vals = row.tolist() if isinstance(row, np.ndarray) else list(row)
        out: dict[str, Any] = {}
        for group, members in self._groups:
            target = out if group is None else out.setdefault(group, {})
            for leaf, i in members:
                v = vals[i]
                target[leaf] = None if v != v or v in (math.inf, -math.inf) else v
        return out

    def encode_rows(self, rows: np.ndarray) -> list[bytes]:
        """JSON of :meth:`to_message` for each row of ``rows`` (m, width), NaN/inf -> null.

        The same documents as ``json.dumps(to_message(row))`` (floats in their shortest
        round-trip form), about 6x faster: msgspec's encoder, fed plain dicts built from one
        ``tolist()`` of the batch. The log writer keeps up with a lockstep loop this way.
        """
        enc = _ENCODER.encode
        groups = self._groups
        out = []
        for vals in rows.tolist():
            msg: dict[str, Any] = {}
            for group, members in groups:
                if group is None:
                    for leaf, i in members:
                        msg[leaf] = vals[i]
                else:
                    msg[group] = {leaf: vals[i] for leaf, i in members}
            out.append(enc(msg))
        return out

    def json_schema(self) -> dict[str, Any]:
        """JSON schema of :meth:`to_message` (every leaf a number or null)."""
        number = {"type": ["number", "null"]}
        props: dict[str, Any] = {}
        for group, members in self._groups:
            if group is None:
                for leaf, _ in members:
                    props[leaf] = number
            else:
                props[group] = {
                    "type": "object",
                    "properties": {leaf: number for leaf, _ in members},
                }
        return {"title": "rig.Cycle", "type": "object", "properties": props}


def columns_from_rows(layout: RecordLayout, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Columns of an in-memory record table (same shape as :func:`read_run` returns)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, layout.width)
    return {name: rows[:, i].copy() for i, name in enumerate(layout.names)}


REFERENCE = ("x_r1", "x_r1_dot", "x_r1_ddot", "x_r2", "x_r2_dot", "x_r2_ddot")


AD = ("F1", "q1", "q1_dot", "q2", "q2_dot")


STATE = ("x1", "x2", "x1_dot", "x2_dot")


COMMAND = ("u1", "u2", "tau1", "tau2", "da1", "da2")


HW = ("seq", "hw_time_s", "dt", "status", "rx_errors", "refused")


TIMING = (
    "lateness_us",
    "rtt_us",
    "compute_us",
    "cycle_us",
    "sample_age_us",
    "missed",
    "consecutive_missed",
    "stale",
    "seq_gap",
    "skipped",
    "overruns",
    "log_dropped",
)


def controller_internal_names(config: ExperimentConfig) -> list[str]:
    """Names of ``controller.internals()`` for this configuration (fixed per n_axes)."""
    return [k for k in AdaptiveSlidingModeController(config.controller).internals() if k != "t"]


def record_layout(config: ExperimentConfig) -> RecordLayout:
    """The per-cycle record of :mod:`rig.run.runlog` (see the module docstring for each group)."""
    names = ["cycle", "t", "valid"]
    names += [f"reference.{n}" for n in REFERENCE]
    names += [f"ad_volts.{n}" for n in AD]
    names += [f"measurement.{n}" for n in AD]
    names += [f"state.{n}" for n in STATE]
    names += [f"controller.{n}" for n in controller_internal_names(config)]
    names += [f"command.{n}" for n in COMMAND]
    names += [f"hw.{n}" for n in HW]
    names += [f"timing.{n}" for n in TIMING]
    return RecordLayout(tuple(names))


def record_groups(layout: RecordLayout) -> dict[str, slice]:
    """The record's groups as slices ("cycle" = the top-level cycle, t, valid), each contiguous
    in :func:`record_layout`'s order, so a cycle packs its record group by group."""
    spans: dict[str, list[int]] = {}
    for i, name in enumerate(layout.names):
        group = name.split(".", 1)[0] if "." in name else "cycle"
        spans.setdefault(group, []).append(i)
    out = {}
    for group, idx in spans.items():
        if idx != list(range(idx[0], idx[-1] + 1)):
            raise ValueError(f"record group {group!r} is not contiguous in the layout")
        out[group] = slice(idx[0], idx[-1] + 1)
    return out
