"""Foxglove-ready channels of a run: the well-known schemas and the standard topics made from the
per-cycle record.

**Well-known schemas.** ``foxglove.Log``, ``foxglove.JointStates``, ``foxglove.FrameTransforms``
and ``foxglove.SceneUpdate`` in their JSON-schema form, as the Foxglove SDK publishes them
(``schemas/jsonschema/*.json`` of github.com/foxglove/foxglove-sdk, MIT licence, copied unchanged
into ``rig/run/foxglove_jsonschema/``). Foxglove picks its default panels by schema name, so a
JSON message of one of these opens in the Log, 3D and Plot panels without any set-up.

**Standard topics** (:class:`StandardTopics`, written beside ``/rig/cycle`` by
:class:`rig.run.runlog.RunLogWriter` and served live by :mod:`rig.run.live_view`):

``/rig/joint_states``  ``foxglove.JointStates`` per valid cycle: ``joint1``/``joint2`` (the joint
                       names of ``virtual_hw/arm.urdf``) with position q [rad], velocity
                       q_dot [rad/s], effort tau [N m] -- ROS ``sensor_msgs/JointState`` in
                       Foxglove's form;
``/rig/contact_force`` ``rig.ContactForce`` per valid cycle: the force the strain gauge measures
                       as a vector in the compliance frame [N] (F1 along x1: the gauge measures
                       the normal force only), the set point F_d and F1 - F_d [N];
``/rig/tf``            ``foxglove.FrameTransforms`` at :data:`SCENE_HZ` of run time: the
                       compliance frame C -> base frame O (beta, CO of Appendix D
                       ``JointToTask``), and O -> ``link1`` (q1) -> ``link2`` (l1, q2) -> ``ee``
                       (l2), the frames of ``arm.urdf``, so the 3D panel shows the arm move;
``/rig/scene``         ``foxglove.SceneUpdate`` at :data:`SCENE_HZ`: the end-effector path and
                       the reference in the x1-x2 plane of C as line segments that stay (the 3D
                       panel draws Fig. 5.6(f) as the run plays: play from the start for the
                       whole path), the wall x1 = 0, and the contact force as an arrow at the
                       end effector (1 cm per N).

Events (``/rig/events``) are ``foxglove.Log`` messages (:func:`event_message`) that carry the
rig's own fields (``t``, ``cycle``, ``kind``, ``data``) beside the Log fields; their schema is
``foxglove.Log``'s with those properties added (:data:`EVENT_SCHEMA`).

The checker of Foxglove's JSON-schema rules: :mod:`rig.results.foxglove_rules`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any

import msgspec
import numpy as np

from rig.control.geometry import ArmParameters, ComplianceFrame
from rig.run.record import RecordLayout

JOINT_STATES_TOPIC = "/rig/joint_states"
CONTACT_FORCE_TOPIC = "/rig/contact_force"
TF_TOPIC = "/rig/tf"
SCENE_TOPIC = "/rig/scene"

#: rate of ``/rig/tf`` and ``/rig/scene`` [Hz of run time]
SCENE_HZ = 25.0
#: length of the contact-force arrow per newton [m/N]
ARROW_M_PER_N = 0.01

_ENCODER = msgspec.json.Encoder()


# --------------------------------------------------------------------------------------------
# well-known schemas
# --------------------------------------------------------------------------------------------


@cache
def _wellknown_text(name: str) -> str:
    return (resources.files("rig.run") / "foxglove_jsonschema" / f"{name}.json").read_text()


def wellknown_schema(name: str) -> dict[str, Any]:
    """The JSON schema of Foxglove's well-known ``foxglove.<name>`` (``"Log"``,
    ``"JointStates"``, ``"FrameTransforms"``, ``"SceneUpdate"``), as the SDK publishes it."""
    return json.loads(_wellknown_text(name))


_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}


def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _integer(description: str) -> dict[str, Any]:
    return {"type": "integer", "minimum": 0, "description": description}


def _string(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


#: keys of an event's ``data`` the rig's events use, with their types (others are carried too)
EVENT_DATA_PROPERTIES: dict[str, dict[str, Any]] = {
    "reason": _string("stop reason: end, signal, fault, limit, recording_failed, ..."),
    "outputs_zeroed": {"type": "boolean", "description": "DA outputs confirmed at 0 V"},
    "timing": _string("realtime | lockstep"),
    "rate_hz": _number("loop rate [Hz]"),
    "sample_timeout_s": _number("per-cycle read timeout [s]"),
    "first_cycle": _integer("first cycle the fault was seen"),
    "consecutive": _integer("samples missed in a row"),
    "refused": _integer("frames the rig refused (mod 64)"),
    "detail": _string("what was wrong"),
    "where": _string("where a non-finite value was found"),
    "pid": _integer("process id"),
    "quiet": {"type": "boolean", "description": "not printed on the console"},
    "loop_message": _string("the loop's own message of a stop rig run asked for"),
    "cycles": _integer("cycles the loop ran (stop)"),
    "ticks": _integer("ticks of the loop's clock (stop)"),
    "missed": _integer("missed samples (stop)"),
    "skipped": _integer("deadline misses (stop)"),
    "seq_gap": _integer("gaps in the hardware sequence numbers (stop)"),
    "log_dropped": _integer("records the full ring dropped (stop)"),
    "rejected": _integer("implausible samples rejected (stop)"),
    "wall_s": _number("wall time of the cycles [s] (stop)"),
    "rt": {
        "type": "object",
        "description": "real-time settings of the loop process (drivers.host.realtime)",
        "properties": {
            k: _string(f"{k}: ok, off, or why not")
            for k in ("affinity", "sched_fifo", "mlockall", "gc_freeze")
        },
    },
}


def _event_schema() -> dict[str, Any]:
    schema = wellknown_schema("Log")
    schema["description"] = (
        "A rig event (start, fault, warning, info, stop) as a foxglove.Log message, with the "
        "rig's own fields t, cycle, kind and data"
    )
    schema["properties"].update(
        {
            "t": _number("run time of the event [s] (0 when not known)"),
            "cycle": _integer("loop cycle of the event (0 when not known)"),
            "kind": _string("start | fault | warning | info | stop"),
            "data": {
                "type": "object",
                "description": "what the event carries (keys vary by event)",
                "properties": EVENT_DATA_PROPERTIES,
            },
        }
    )
    return schema


#: ``/rig/events``: foxglove.Log plus the rig's fields (see the module docstring)
EVENT_SCHEMA: dict[str, Any] = _event_schema()

#: foxglove.LogLevel of each event kind (a stop that is not the end of the run is an ERROR)
LOG_LEVELS = {"start": 2, "info": 2, "warning": 3, "fault": 4, "stop": 2}
LOG_ERROR = 4

#: keys of :data:`EVENT_SCHEMA` that only the Log form has (not in the rig's event dicts)
LOG_ONLY_KEYS = ("timestamp", "level", "name", "file", "line")


def time_of(ns: int) -> dict[str, int]:
    """Foxglove ``time`` ({sec, nsec}) of a time in nanoseconds since the epoch."""
    ns = max(0, int(ns))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def event_message(
    kind: str, message: str, t: float | None, cycle: int | None, data: dict[str, Any], ns: int
) -> dict[str, Any]:
    """An event as a ``foxglove.Log`` message at ``ns`` [ns since the epoch]: ``level`` from
    ``kind`` (:data:`LOG_LEVELS`), ``name`` ``rig.<kind>``, and the rig's fields. ``t`` and
    ``cycle`` stay null when not known (the Log panel does not need them)."""
    level = LOG_LEVELS.get(kind, 2)
    if kind == "stop" and data.get("reason") not in (None, "end"):
        level = LOG_ERROR
    return {
        "timestamp": time_of(ns),
        "level": level,
        "message": message,
        "name": f"rig.{kind}",
        "file": "",
        "line": 0,
        "t": t,
        "cycle": int(cycle) if isinstance(cycle, int | float) and math.isfinite(cycle) else None,
        "kind": kind,
        "data": data,
    }


#: keys of the run info of ``/rig/config`` (``rig.run.supervise.RunSupervisor.open_log``)
CONFIG_INFO_PROPERTIES: dict[str, dict[str, Any]] = {
    "timing": _string("realtime | lockstep"),
    "backend": _string("I/O backend"),
    "transport": _string("carrier of the can backend (can | zenoh)"),
    "rate_hz": _number("loop rate [Hz]"),
    "loop": _string("process | in-process"),
    "calibration_file_sha256": _string("sha256 of the calibration file"),
    "python": _string("Python version"),
    "host": _string("host name"),
    "started": _string("local start time, ISO 8601"),
}

#: ``/rig/config``: the resolved configuration, the calibration, the layout and the run info
CONFIG_SCHEMA: dict[str, Any] = {
    "title": "rig.Config",
    "description": "The run's resolved configuration, calibration and record layout",
    "type": "object",
    "properties": {
        "config_toml": _string("the resolved experiment configuration (TOML)"),
        "calibration_hash": _string("content hash of the calibration (null: nominal constants)"),
        "calibration_path": _string("the calibration file (null: none)"),
        "layout": {
            "type": "array",
            "items": {"type": "string"},
            "description": "the per-cycle record's field names (group.leaf)",
        },
        "info": {
            "type": "object",
            "description": "how and where the run ran",
            "properties": CONFIG_INFO_PROPERTIES,
        },
    },
}

_VECTOR3 = {
    "type": "object",
    "title": "foxglove.Vector3",
    "properties": {
        "x": _number("x component [N]"),
        "y": _number("y component [N]"),
        "z": _number("z component [N]"),
    },
}

#: ``/rig/contact_force``
CONTACT_FORCE_SCHEMA: dict[str, Any] = {
    "title": "rig.ContactForce",
    "description": "Contact force at the wall, measured by the strain gauge (SI units)",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "time of the sample"},
        "frame_id": _string("frame of the force vector (compliance frame C)"),
        "force": {
            **_VECTOR3,
            "description": "reaction force on the end effector in C [N] (x: F1, the normal)",
        },
        "F1": _number("contact force F1 [N] (negative: pushing on the wall)"),
        "F_d": _number("desired contact force F_d [N]"),
        "error": _number("force error F1 - F_d [N]"),
    },
}


# --------------------------------------------------------------------------------------------
# standard topics
# --------------------------------------------------------------------------------------------

_JOINT_FIELDS = (
    "measurement.q1",
    "measurement.q1_dot",
    "command.tau1",
    "measurement.q2",
    "measurement.q2_dot",
    "command.tau2",
)
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def _quat_z(angle: float) -> dict[str, float]:
    """Quaternion of a rotation by ``angle`` [rad] about z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(angle / 2), "w": math.cos(angle / 2)}


def _finite(v: float) -> float | None:
    return v if v - v == 0 else None


@dataclass
class StandardTopics:
    """Makes the standard topics (see the module docstring) from batches of records.

    ``t0_ns`` is the log time of t = 0 [ns since the epoch] (the writer's). Topics whose
    record fields the layout lacks are left out (:meth:`channels`). ``F_d`` [N] the force set
    point, ``arm`` and ``frame`` the geometry (Appendix D's by default). One instance per sink:
    it keeps the state of the decimated topics.
    """

    layout: RecordLayout
    t0_ns: int = 0
    F_d: float = -3.0
    arm: ArmParameters = field(default_factory=ArmParameters)
    frame: ComplianceFrame = field(default_factory=ComplianceFrame)
    scene_hz: float = SCENE_HZ

    def __post_init__(self) -> None:
        ix = self.layout.index
        self._ix = ix
        self._t = ix.get("t")
        self._valid = ix.get("valid")
        self._joints = (
            [ix[n] for n in _JOINT_FIELDS] if all(n in ix for n in _JOINT_FIELDS) else None
        )
        self._f1 = ix.get("measurement.F1")
        self._x = (
            (ix["state.x1"], ix["state.x2"]) if "state.x1" in ix and "state.x2" in ix else None
        )
        self._xr = (
            (ix["reference.x_r1"], ix["reference.x_r2"])
            if "reference.x_r1" in ix and "reference.x_r2" in ix
            else None
        )
        self._next_scene_t = 0.0
        self._segment = 0
        self._path: list[dict[str, float]] = []
        self._ref: list[dict[str, float]] = []
        self._walled = False

    # -- channels ----------------------------------------------------------------------------
    def channels(self) -> list[tuple[str, dict[str, Any]]]:
        """(topic, JSON schema) of each topic this layout can make."""
        out: list[tuple[str, dict[str, Any]]] = []
        if self._t is None:
            return out
        if self._joints is not None:
            out.append((JOINT_STATES_TOPIC, wellknown_schema("JointStates")))
            out.append((TF_TOPIC, wellknown_schema("FrameTransforms")))
        if self._f1 is not None:
            out.append((CONTACT_FORCE_TOPIC, CONTACT_FORCE_SCHEMA))
        if self._x is not None:
            out.append((SCENE_TOPIC, wellknown_schema("SceneUpdate")))
        return out

    # -- messages ----------------------------------------------------------------------------
    def messages(self, rows: np.ndarray) -> list[tuple[str, int, bytes]]:
        """(topic, log time [ns], JSON) of the standard topics for a batch of records (m, width)
        in time order; a missed tick (``valid`` 0, or no t) makes none."""
        out: list[tuple[str, int, bytes]] = []
        if self._t is None or rows.size == 0:
            return out
        t_col = rows[:, self._t]
        keep = np.isfinite(t_col)
        if self._valid is not None:
            keep &= rows[:, self._valid] > 0.5
        if not keep.any():
            return out
        # only the columns the topics use, as one small list per row (NaN -> None)
        jx, fi, xx, xr = self._joints, self._f1, self._x, self._xr
        cols = [self._t, *(jx or ()), *((fi,) if fi is not None else ()), *(xx or ()), *(xr or ())]
        sub = rows[keep][:, cols]
        sub = np.where(np.isfinite(sub), sub, np.nan).astype(object)
        sub[~np.isfinite(rows[keep][:, cols])] = None
        enc = _ENCODER.encode
        F_d, t0, period = self.F_d, self.t0_ns, 1.0 / self.scene_hz
        path, ref = self._path, self._ref
        nj = 6 if jx is not None else 0
        i_f = 1 + nj
        i_x = i_f + (1 if fi is not None else 0)
        i_r = i_x + (2 if xx is not None else 0)
        for v in sub.tolist():
            t = v[0]
            ns = t0 + max(0, round(t * 1e9))
            stamp = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
            if nj:
                msg = {
                    "timestamp": stamp,
                    "joints": [
                        {"name": "joint1", "position": v[1], "velocity": v[2], "effort": v[3]},
                        {"name": "joint2", "position": v[4], "velocity": v[5], "effort": v[6]},
                    ],
                }
                out.append((JOINT_STATES_TOPIC, ns, enc(msg)))
            F1 = v[i_f] if fi is not None else None
            if fi is not None:
                msg = {
                    "timestamp": stamp,
                    "frame_id": "compliance",
                    "force": {"x": F1, "y": 0.0, "z": 0.0},
                    "F1": F1,
                    "F_d": F_d,
                    "error": None if F1 is None else F1 - F_d,
                }
                out.append((CONTACT_FORCE_TOPIC, ns, enc(msg)))
            x1 = x2 = None
            if xx is not None:
                x1, x2 = v[i_x], v[i_x + 1]
                if x1 is not None and x2 is not None:
                    path.append({"x": x1, "y": x2, "z": 0.0})
                if xr is not None and v[i_r] is not None and v[i_r + 1] is not None:
                    ref.append({"x": v[i_r], "y": v[i_r + 1], "z": 0.0})
            if t + 1e-9 >= self._next_scene_t:
                self._next_scene_t = t + period
                if nj:
                    out.append((TF_TOPIC, ns, enc(self._transforms(stamp, v[1], v[4]))))
                if xx is not None:
                    out.append((SCENE_TOPIC, ns, enc(self._scene(stamp, x1, x2, F1))))
        return out

    def _transforms(
        self, stamp: dict[str, int], q1: float | None, q2: float | None
    ) -> dict[str, Any]:
        """The frames of the arm at joint angles q1, q2 [rad] (see the module docstring)."""
        co = self.frame.co
        zero = {"x": 0.0, "y": 0.0, "z": 0.0}

        def tf(parent: str, child: str, tx: float, ty: float, rot: dict[str, float]) -> dict:
            return {
                "timestamp": stamp,
                "parent_frame_id": parent,
                "child_frame_id": child,
                "translation": {**zero, "x": tx, "y": ty},
                "rotation": rot,
            }

        return {
            "transforms": [
                tf("compliance", "base", float(co[0]), float(co[1]), _quat_z(self.frame.beta)),
                tf("base", "link1", 0.0, 0.0, _quat_z(q1 or 0.0)),
                tf("link1", "link2", self.arm.l1, 0.0, _quat_z(q2 or 0.0)),
                tf("link2", "ee", self.arm.l2, 0.0, _IDENTITY),
            ]
        }

    def _scene(
        self, stamp: dict[str, int], x1: float | None, x2: float | None, F1: float | None
    ) -> dict[str, Any]:
        """The scene: path and reference segments since the last, the wall (once), the force."""
        entities = []

        def entity(eid: str, **prims: list[dict[str, Any]]) -> dict[str, Any]:
            e = {
                "timestamp": stamp,
                "frame_id": "compliance",
                "id": eid,
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": False,
                "metadata": [],
            }
            for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles"):
                e[kind] = prims.get(kind, [])
            e["texts"] = []
            e["models"] = []
            return e

        def line(points: list[dict[str, float]], rgba: tuple[float, ...], width: float) -> dict:
            r, g, b, a = rgba
            return {
                "type": 0,  # LINE_STRIP
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY},
                "thickness": width,
                "scale_invariant": True,
                "points": points,
                "color": {"r": r, "g": g, "b": b, "a": a},
                "colors": [],
                "indices": [],
            }

        self._segment += 1
        if len(self._path) >= 2:
            entities.append(
                entity(
                    f"path/{self._segment}",
                    lines=[line(list(self._path), (0.84, 0.15, 0.16, 1), 2)],
                )
            )
        if len(self._ref) >= 2:
            entities.append(
                entity(f"ref/{self._segment}", lines=[line(list(self._ref), (0.6, 0.6, 0.6, 1), 1)])
            )
        # the next segment starts where this one ended (a continuous line)
        for pts in (self._path, self._ref):
            del pts[:-1]  # in place (messages() holds these lists); the entities have copies
        if not self._walled:
            self._walled = True
            wall = [{"x": 0.0, "y": y, "z": 0.0} for y in (-0.6, 0.2)]
            entities.append(entity("wall", lines=[line(wall, (0.1, 0.1, 0.1, 1), 3)]))
        arrows = []
        if F1 is not None and F1 != 0.0 and x1 is not None and x2 is not None:
            length = abs(F1) * ARROW_M_PER_N
            arrows.append(
                {
                    "pose": {
                        "position": {"x": x1, "y": x2, "z": 0.0},
                        "orientation": _quat_z(0.0 if F1 > 0 else math.pi),
                    },
                    "shaft_length": 0.7 * length,
                    "shaft_diameter": 0.002,
                    "head_length": 0.3 * length,
                    "head_diameter": 0.006,
                    "color": {"r": 0.12, "g": 0.47, "b": 0.71, "a": 1.0},
                }
            )
        entities.append(entity("force", arrows=arrows))
        return {"deletions": [], "entities": entities}
