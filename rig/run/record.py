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

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from rig.control.internals import internal_names
from rig.run.experiment import ExperimentConfig

#: JSON encoder of the per-cycle messages (NaN and inf are written as null)
_ENCODER = msgspec.json.Encoder()


@dataclass(frozen=True)
class RecordLayout:
    """Names of the columns of a per-cycle record, ``"group.field"`` or a bare top-level name.

    The order is the order of the ``float64`` record. Non-finite values (a missed tick has no
    measurement) are stored as NaN and written to JSON as ``null``; the fields
    :func:`describe_field` calls integers (counts, flags, sequence numbers) are written as JSON
    integers.
    """

    names: tuple[str, ...]
    index: dict[str, int] = field(init=False, repr=False, compare=False)
    _groups: tuple[tuple[str | None, tuple[tuple[str, int], ...]], ...] = field(
        init=False, repr=False, compare=False
    )
    _int_index: tuple[int, ...] = field(init=False, repr=False, compare=False)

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
        ints = tuple(i for i, n in enumerate(self.names) if describe_field(n).integer)
        object.__setattr__(self, "_int_index", ints)

    @property
    def width(self) -> int:
        return len(self.names)

    def to_message(self, row: Sequence[float]) -> dict[str, Any]:
        """Nested JSON-ready dict of one record (NaN/inf -> None; integer fields as ``int``)."""
        vals = row.tolist() if isinstance(row, np.ndarray) else [float(v) for v in row]
        for i in self._int_index:
            v = vals[i]
            vals[i] = int(v) if v - v == 0 else None
        out: dict[str, Any] = {}
        for group, members in self._groups:
            target = out if group is None else out.setdefault(group, {})
            for leaf, i in members:
                v = vals[i]
                target[leaf] = None if v is None or v - v != 0 else v
        return out

    def encode_rows(self, rows: np.ndarray) -> list[bytes]:
        """JSON of :meth:`to_message` for each row of ``rows`` (m, width), NaN/inf -> null,
        integer fields (:func:`describe_field`) as integers (``"cycle": 299``, not ``299.0``).

        The same documents as ``json.dumps(to_message(row))`` (floats in their shortest
        round-trip form), about 6x faster: msgspec's encoder, fed plain dicts built from one
        ``tolist()`` of the batch. The log writer keeps up with a lockstep loop this way.
        """
        enc = _ENCODER.encode
        groups = self._groups
        ints = self._int_index
        out = []
        for vals in rows.tolist():
            for i in ints:
                v = vals[i]
                vals[i] = int(v) if v - v == 0 else None  # NaN/inf: null (a missed tick)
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
        """JSON schema of :meth:`to_message` (title ``rig.Cycle``), in the subset Foxglove's
        parser takes (:mod:`rig.run.foxglove_schemas`): one type per field, ``"number"`` or
        ``"integer"`` (counts, flags, sequence numbers; ``minimum: 0``), each with a
        description that gives its unit. A value that is missing in a cycle (a missed tick has
        no measurement) is written as ``null`` and left out of plots (a gap); it is not declared
        as a second type, which Foxglove's parser refuses."""
        props: dict[str, Any] = {}
        for group, members in self._groups:
            target = props
            if group is not None:
                target = {}
                props[group] = {
                    "type": "object",
                    "description": GROUP_DOCS.get(group, group),
                    "properties": target,
                }
            for leaf, _ in members:
                name = leaf if group is None else f"{group}.{leaf}"
                doc = describe_field(name)
                field_schema: dict[str, Any] = {
                    "type": "integer" if doc.integer else "number",
                    "description": doc.text(),
                }
                if doc.integer:
                    field_schema["minimum"] = 0
                target[leaf] = field_schema
        return {
            "title": "rig.Cycle",
            "description": "One cycle of the control loop (SI units; timing in microseconds)",
            "type": "object",
            "properties": props,
        }


class RecordColumns(Mapping):
    """The columns of a record table by name (``Mapping[str, ndarray]``, as
    :func:`columns_from_rows`), each copied out of the table the first time it is asked for: the
    end-of-run metrics and figures read a few columns of what may be hours of records, mapped
    from disk (:class:`rig.run.row_store.RowStore`), and never need the whole table copied."""

    def __init__(self, layout: RecordLayout, rows: np.ndarray) -> None:
        self._index = {name: i for i, name in enumerate(layout.names)}
        self._rows = np.asarray(rows, dtype=np.float64).reshape(-1, layout.width)
        self._copied: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        col = self._copied.get(name)
        if col is None:
            col = self._copied[name] = self._rows[:, self._index[name]].copy()
        return col

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)


def columns_from_rows(layout: RecordLayout, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Columns of an in-memory record table (same shape as :func:`read_run` returns)."""
    return dict(RecordColumns(layout, rows))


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


@dataclass(frozen=True)
class FieldDoc:
    """What a record field is: a description, its SI unit (``"1"`` for a pure number, ``""``
    for a count or flag) and whether it is an integer (count, flag, sequence number)."""

    description: str
    unit: str = ""
    integer: bool = False

    def text(self) -> str:
        """The description with its unit, as the JSON schema and exports state it."""
        return f"{self.description} [{self.unit}]" if self.unit else self.description


def _count(text: str) -> FieldDoc:
    return FieldDoc(text, "", integer=True)


#: the fields of every group but the controller's (leaf names of :func:`record_layout`)
FIELD_DOCS: dict[str, FieldDoc] = {
    "cycle": _count("loop cycle number k (0 at the first tick)"),
    "t": FieldDoc("run time of the hardware clock at the sample", "s"),
    "valid": _count(
        "1: the cycle had a sample and ran the controller; 0: no command came from it (a missed "
        "tick; a sample rejected as implausible, or the sample that stopped the run: these "
        "keep their AD volts, measurement and hw fields)"
    ),
    **{
        f"reference.x_r{i}{d}": FieldDoc(
            f"reference {what} on axis {i} of the compliance frame (Appendix D ref_sig{i})", unit
        )
        for i in (1, 2)
        for d, what, unit in (
            ("", "position x_r", "m"),
            ("_dot", "velocity", "m/s"),
            ("_ddot", "acceleration", "m/s^2"),
        )
    },
    "ad_volts.F1": FieldDoc("strain-gauge amplifier voltage, AD channel 0", "V"),
    "ad_volts.q1": FieldDoc("joint 1 potentiometer voltage, AD channel 1", "V"),
    "ad_volts.q1_dot": FieldDoc("joint 1 tacho-generator voltage, AD channel 2", "V"),
    "ad_volts.q2": FieldDoc("joint 2 potentiometer voltage, AD channel 3", "V"),
    "ad_volts.q2_dot": FieldDoc("joint 2 tacho-generator voltage, AD channel 4", "V"),
    "measurement.F1": FieldDoc("contact force F1 from the strain gauge (negative: pushing)", "N"),
    "measurement.q1": FieldDoc("joint 1 angle q1", "rad"),
    "measurement.q1_dot": FieldDoc("joint 1 rate", "rad/s"),
    "measurement.q2": FieldDoc("joint 2 angle q2", "rad"),
    "measurement.q2_dot": FieldDoc("joint 2 rate", "rad/s"),
    "state.x1": FieldDoc("end-effector position x1 in the compliance frame (wall at 0)", "m"),
    "state.x2": FieldDoc("end-effector position x2 in the compliance frame", "m"),
    "state.x1_dot": FieldDoc("end-effector velocity along x1", "m/s"),
    "state.x2_dot": FieldDoc("end-effector velocity along x2", "m/s"),
    "command.u1": FieldDoc("internal control input u1, eq. (4.10)", "m/s^2"),
    "command.u2": FieldDoc("internal control input u2, eq. (4.10)", "m/s^2"),
    "command.tau1": FieldDoc("joint 1 torque from the inverse-dynamics law (2.5)", "N m"),
    "command.tau2": FieldDoc("joint 2 torque from the inverse-dynamics law (2.5)", "N m"),
    "command.da1": FieldDoc("motor 1 amplifier voltage, DA channel 0", "V"),
    "command.da2": FieldDoc("motor 2 amplifier voltage, DA channel 1", "V"),
    "hw.seq": _count("the hardware's sample sequence number"),
    "hw.hw_time_s": FieldDoc("the hardware's timestamp of the sample", "s"),
    "hw.dt": FieldDoc("controller step: hardware time since the previous sample", "s"),
    "hw.status": _count("the hardware's status flags (bit field, SAMPLE_META)"),
    "hw.rx_errors": _count(
        "malformed frames the rig counted since the loop's first sample (SAMPLE_META's mod-64 "
        "counter, unwrapped)"
    ),
    "hw.refused": _count(
        "frames the rig refused from non-holders of its lease since the loop's first sample "
        "(unwrapped as rx_errors)"
    ),
    "timing.lateness_us": FieldDoc("wake-up lateness after the deadline", "us"),
    "timing.rtt_us": FieldDoc("sample request to sample received", "us"),
    "timing.compute_us": FieldDoc("sample received to DA command written", "us"),
    "timing.cycle_us": FieldDoc("wake-up to DA command written", "us"),
    "timing.sample_age_us": FieldDoc("age of the sample when its DA command goes out", "us"),
    "timing.missed": _count("missed samples so far"),
    "timing.consecutive_missed": _count("missed samples in a row, up to this cycle"),
    "timing.stale": _count("stale (repeated) samples so far"),
    "timing.seq_gap": _count("gaps in the hardware sequence numbers so far"),
    "timing.skipped": _count("deadline misses so far (ticks skipped)"),
    "timing.overruns": _count("cycles that overran their period so far"),
    "timing.log_dropped": _count("records the full ring dropped so far (not logged)"),
}

#: the controller's internals by name without the axis number (Section 4.2, Appendix D.1)
CONTROLLER_DOCS: dict[str, FieldDoc] = {
    "theta_hat": FieldDoc("compliance estimate theta_hat = 1/k_hat, eq. (4.16)", "m/N"),
    "k_hat": FieldDoc("wall stiffness estimate k_hat = 1/theta_hat", "N/m"),
    "theta_hat_dot": FieldDoc("adaptation rate of theta_hat, eq. (4.16)", "m/(N s)"),
    "alpha": FieldDoc("fictitious-environment offset alpha, eq. (4.14)", "m"),
    "alpha_dot": FieldDoc("rate of alpha", "m/s"),
    "alpha_ddot": FieldDoc("acceleration of alpha, eq. (4.14)", "m/s^2"),
    "s": FieldDoc("position sliding variable s, eq. (4.17)", "m/s"),
    "minus_kp": FieldDoc("force sliding variable -kp, eq. (4.18)", "N/s"),
    "Phi_s": FieldDoc("boundary layer Phi of s, eq. (4.12)", "m/s"),
    "phi_p": FieldDoc("phi, the -kp boundary layer over k: k phi = phi/theta_hat, (4.13)", "m/s"),
    "k_phi_p": FieldDoc("boundary layer k phi of -kp, eq. (4.13)", "N/s"),
    "omega_bar": FieldDoc("adaptation filter state Omega_bar, eq. (4.15)", "N/s"),
    "gate_L": _count("gating signal L_mu (1: force-control side of the gating line)"),
    "gate_lpf": FieldDoc("low-pass filtered gate L_mu^{zeta,omega_n} (0..1)", "1"),
    "gate_adapt": _count("adaptation gate (1: in contact and force control)"),
    "gate_kp": _count("-kp gate (1: force control, after the t1/t2 delays)"),
    "u": FieldDoc("internal control input u, eq. (4.10)", "m/s^2"),
}

#: what each group of the record is
GROUP_DOCS: dict[str, str] = {
    "reference": "reference trajectory (Appendix D ref_sig1/ref_sig2)",
    "ad_volts": "AD inputs as read, in AD channel order",
    "measurement": "AD inputs in physical units (AD_convert, calibration applied)",
    "state": "end-effector state in the compliance frame (JointToTask)",
    "controller": "controller internals (rig.control.controller, Section 4.2)",
    "command": "control input, joint torques and DA outputs",
    "hw": "the hardware's sample metadata",
    "timing": "loop timing of the cycle and cumulative counters",
}


def describe_field(name: str) -> FieldDoc:
    """Description, unit and integer-ness of a record field ``"group.leaf"`` (or a top-level
    name). A controller internal is looked up without its axis number (``alpha1`` ->
    ``alpha``, axis 1); a field nobody described is a plain number with its name."""
    doc = FIELD_DOCS.get(name)
    if doc is not None:
        return doc
    group, _, leaf = name.rpartition(".")
    if group == "controller":
        base = leaf.rstrip("0123456789")
        doc = CONTROLLER_DOCS.get(base)
        if doc is not None:
            axis = leaf[len(base) :]
            text = f"{doc.description}, axis {axis}" if axis else doc.description
            return FieldDoc(text, doc.unit, doc.integer)
    return FieldDoc(name)


def controller_internal_names(config: ExperimentConfig) -> list[str]:
    """Names of ``controller.internals()`` for this configuration (fixed per n_axes)."""
    return [k for k in internal_names(config.controller.n_axes) if k != "t"]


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
