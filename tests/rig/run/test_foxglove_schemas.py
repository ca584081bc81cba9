"""run.mcap opens and plots in Foxglove: a real run's channels pass Foxglove's JSON-schema rules
(rig.results.foxglove_rules.parse_json_schema, a port of parseJsonSchema.ts), every rig.Cycle field
is plottable with its unit, integers are integers, events are foxglove.Log, and the standard
topics (joint states, contact force, frames, the path) carry the run's own values."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rig.results.foxglove_rules import (
    UnsupportedSchemaError,
    check_run_log,
    parse_json_schema,
    plottable_paths,
)
from rig.results.report import run_and_report
from rig.run.experiment import load_experiment, resolve_config
from rig.run.foxglove_schemas import (
    CONTACT_FORCE_TOPIC,
    JOINT_STATES_TOPIC,
    SCENE_TOPIC,
    TF_TOPIC,
)
from rig.run.record import record_layout
from rig.run.runlog import CYCLE_TOPIC, EVENT_TOPIC
from rig.run.runlog_reader import read_run

LAYOUT_FILE = Path(__file__).parents[3] / "docs" / "foxglove_layout.json"


@pytest.fixture(scope="module")
def real_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real `rig run` (supervisor, loop process, sim backend, lockstep, 2 s at 250 Hz)."""
    out = tmp_path_factory.mktemp("fox") / "run"
    cfg = resolve_config(
        None, ["telemetry.enabled=false"], backend="sim", mode="lockstep", duration=2.0
    )
    metrics = run_and_report(cfg, out, figures=False)
    assert metrics["stop_reason"] == "end", metrics
    return out / "run.mcap"


def _messages(path: Path, topic: str) -> list[tuple[int, dict]]:
    with open(path, "rb") as fh:
        return [
            (m.log_time, json.loads(m.data))
            for _, _, m in make_reader(fh).iter_messages(topics=[topic])
        ]


def _schemas(path: Path) -> dict[str, tuple[str, dict]]:
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return {
        c.topic: (summary.schemas[c.schema_id].name, json.loads(summary.schemas[c.schema_id].data))
        for c in summary.channels.values()
    }


def test_real_run_passes_foxglove_rules(real_run: Path):
    reports = check_run_log(
        real_run, strict_topics=[CYCLE_TOPIC, JOINT_STATES_TOPIC, CONTACT_FORCE_TOPIC]
    )
    assert set(reports) >= {
        CYCLE_TOPIC,
        EVENT_TOPIC,
        "/rig/config",
        JOINT_STATES_TOPIC,
        CONTACT_FORCE_TOPIC,
        TF_TOPIC,
        SCENE_TOPIC,
    }
    for topic, rep in reports.items():
        assert rep.problems == [], (topic, rep.problems)
        assert rep.messages > 0, topic
    # every field of every cycle is a plottable number with the Foxglove type it is written as
    layout = record_layout(load_experiment())
    cyc = reports[CYCLE_TOPIC].plottable
    assert set(cyc) == set(layout.names)
    assert cyc["t"] == "float64" and cyc["measurement.F1"] == "float64"
    for name in ("cycle", "valid", "hw.seq", "hw.status", "timing.missed", "controller.gate_kp1"):
        assert cyc[name] == "uint32", name
    assert reports[CYCLE_TOPIC].messages == 500


def test_cycle_schema_has_one_type_and_a_unit_per_field(real_run: Path):
    name, schema = _schemas(real_run)[CYCLE_TOPIC]
    assert name == "rig.Cycle"
    leaves = []
    for key, prop in schema["properties"].items():
        if prop["type"] == "object":
            leaves += [(f"{key}.{k}", v) for k, v in prop["properties"].items()]
        else:
            leaves.append((key, prop))
    assert len(leaves) == 78
    for key, prop in leaves:
        assert prop["type"] in ("number", "integer"), key
        if prop["type"] == "number":
            assert prop["description"].endswith("]"), (key, prop["description"])  # [unit]
        else:
            assert prop["minimum"] == 0 and prop["description"], key
    desc = dict(leaves)
    assert desc["measurement.F1"]["description"].endswith("[N]")
    assert desc["command.tau2"]["description"].endswith("[N m]")
    assert desc["controller.k_hat"]["description"].endswith("[N/m]")
    assert desc["timing.compute_us"]["description"].endswith("[us]")


def test_integers_are_written_as_integers_and_gaps_as_null(real_run: Path):
    raw = []
    with open(real_run, "rb") as fh:
        for _, _, m in make_reader(fh).iter_messages(topics=[CYCLE_TOPIC]):
            raw.append(m.data)
    first = json.loads(raw[0])
    assert b'"cycle":299,' in raw[299]
    assert isinstance(first["valid"], int) and first["valid"] == 1
    assert isinstance(first["hw"]["seq"], int) and isinstance(first["timing"]["missed"], int)
    assert isinstance(first["t"], float)
    # a missed tick keeps its fields, null (Foxglove leaves a gap), and the schema still parses
    layout = record_layout(load_experiment())
    row = np.full(layout.width, np.nan)
    row[layout.index["cycle"]], row[layout.index["valid"]] = 7, 0
    msg = json.loads(layout.encode_rows(row[None, :])[0])
    assert msg["cycle"] == 7 and msg["measurement"]["F1"] is None and msg["hw"]["seq"] is None
    assert msg == layout.to_message(row)


def test_events_are_foxglove_log(real_run: Path):
    name, schema = _schemas(real_run)[EVENT_TOPIC]
    assert name == "foxglove.Log"
    parse_json_schema(schema, name)
    events = _messages(real_run, EVENT_TOPIC)
    kinds = [e["kind"] for _, e in events]
    assert "start" in kinds and kinds[-1] == "stop"
    for log_time, e in events:
        assert set(e) >= {"timestamp", "level", "message", "name", "file", "line"}
        assert e["timestamp"]["sec"] * 10**9 + e["timestamp"]["nsec"] == log_time
        assert e["name"] == f"rig.{e['kind']}"
        assert e["level"] in (2, 3, 4)
    stop = events[-1][1]
    assert stop["level"] == 2 and stop["data"]["reason"] == "end"
    assert isinstance(stop["data"]["cycles"], int)
    # the rig's readers see the rig's event (without the Log-only keys)
    run = read_run(real_run)
    assert run.stop_event["data"]["reason"] == "end"
    assert "level" not in run.stop_event and "timestamp" not in run.stop_event


def test_standard_topics_carry_the_runs_values(real_run: Path):
    schemas = _schemas(real_run)
    assert schemas[JOINT_STATES_TOPIC][0] == "foxglove.JointStates"
    assert schemas[TF_TOPIC][0] == "foxglove.FrameTransforms"
    assert schemas[SCENE_TOPIC][0] == "foxglove.SceneUpdate"
    assert schemas[CONTACT_FORCE_TOPIC][0] == "rig.ContactForce"
    cycles = {t: m for t, m in _messages(real_run, CYCLE_TOPIC)}
    joints = _messages(real_run, JOINT_STATES_TOPIC)
    assert len(joints) == len(cycles) == 500
    for log_time, js in joints[::50]:
        c = cycles[log_time]
        j1, j2 = js["joints"]
        assert (j1["name"], j2["name"]) == ("joint1", "joint2")
        assert j1["position"] == c["measurement"]["q1"]
        assert j2["velocity"] == c["measurement"]["q2_dot"]
        assert j1["effort"] == c["command"]["tau1"] and j2["effort"] == c["command"]["tau2"]
    forces = _messages(real_run, CONTACT_FORCE_TOPIC)
    for log_time, f in forces[::50]:
        F1 = cycles[log_time]["measurement"]["F1"]
        assert f["force"]["x"] == f["F1"] == F1 and f["F_d"] == -3.0
        assert f["error"] == pytest.approx(F1 + 3.0)
    # frames: C -> base is Appendix D's (beta = -pi/2, CO), base -> link1 turns by q1
    tfs = _messages(real_run, TF_TOPIC)
    assert 45 <= len(tfs) <= 55  # 25 Hz of run time over 2 s
    log_time, tf = tfs[10]
    by_child = {x["child_frame_id"]: x for x in tf["transforms"]}
    assert by_child["base"]["parent_frame_id"] == "compliance"
    assert by_child["base"]["translation"]["x"] == pytest.approx(-0.532)
    assert by_child["base"]["rotation"]["z"] == pytest.approx(-math.sqrt(0.5))
    q1 = cycles[log_time]["measurement"]["q1"]
    assert 2 * math.atan2(
        by_child["link1"]["rotation"]["z"], by_child["link1"]["rotation"]["w"]
    ) == (pytest.approx(q1))
    assert by_child["ee"]["translation"]["x"] == pytest.approx(0.27)
    # the path: every end-effector position of the run, in order, in the x1-x2 plane of C
    scene = _messages(real_run, SCENE_TOPIC)
    points = []
    for _, upd in scene:
        for ent in upd["entities"]:
            if ent["id"].startswith("path/"):
                pts = ent["lines"][0]["points"]
                points += pts if not points else pts[1:]  # segments share their ends
    run = read_run(real_run)
    np.testing.assert_array_equal([p["x"] for p in points], run.col("state.x1")[: len(points)])
    np.testing.assert_array_equal([p["y"] for p in points], run.col("state.x2")[: len(points)])
    assert len(points) >= 480
    ids = {e["id"] for _, u in scene for e in u["entities"]}
    assert {"wall", "force"} <= ids


def test_checker_refuses_what_foxglove_refuses():
    old = {"type": "object", "properties": {"t": {"type": ["number", "null"]}}}
    with pytest.raises(UnsupportedSchemaError, match=r'Unsupported type \["number","null"\] for t'):
        parse_json_schema(old, "rig.Cycle")
    no_type = {"type": "object", "properties": {"g": {"type": "object", "properties": {"a": {}}}}}
    with pytest.raises(UnsupportedSchemaError, match=r"Unsupported type undefined for g\.a"):
        parse_json_schema(no_type, "x")
    nested = {"type": "object", "properties": {"m": {"type": "array", "items": {"type": "array"}}}}
    with pytest.raises(UnsupportedSchemaError, match='Unsupported type "array" for array item m'):
        parse_json_schema(nested, "x")
    enum = {"type": "object", "properties": {"e": {"oneOf": [{"const": "a"}]}}}
    with pytest.raises(UnsupportedSchemaError, match="oneOf alternatives must have number"):
        parse_json_schema(enum, "x")
    good = {
        "type": "object",
        "properties": {
            "n": {"type": "integer", "minimum": 0},
            "i": {"type": "integer"},
            "b": {"type": "string", "contentEncoding": "base64"},
            "o": {"type": "object", "properties": {"x": {"type": "number"}}},
            "a": {
                "type": "array",
                "items": {"type": "object", "properties": {"y": {"type": "boolean"}}},
            },
        },
    }
    dts = parse_json_schema(good, "g")
    assert [(f.name, f.type) for f in dts["g"]][:3] == [
        ("n", "uint32"),
        ("i", "int32"),
        ("b", "uint8"),
    ]
    assert plottable_paths(dts, "g") == {
        "n": "uint32",
        "i": "int32",
        "o.x": "float64",
        "a[:].y": "bool",
    }


def test_shipped_layout_plots_fields_the_run_has(real_run: Path):
    """docs/foxglove_layout.json: every message path of its plots names a plottable field of a
    real run's channels (Figs. 5.5/5.6: F1 vs F_d, x2 vs x2_d, torques, the path)."""
    layout = json.loads(LAYOUT_FILE.read_text())
    reports = check_run_log(real_run, max_messages=1)
    fields = {f"{topic}.{path}" for topic, rep in reports.items() for path in rep.plottable}
    paths = []
    for panel_id, cfg in layout["configById"].items():
        if panel_id.startswith("Plot!"):
            paths += [p["value"] for p in cfg["paths"]]
            if cfg.get("xAxisPath"):
                paths.append(cfg["xAxisPath"]["value"])
        if panel_id.startswith("3D!"):
            assert set(cfg["topics"]) <= set(reports), panel_id
    assert paths
    for p in paths:
        assert p in fields, p
    for needed in (
        "/rig/cycle.measurement.F1",
        "/rig/contact_force.F_d",
        "/rig/cycle.state.x2",
        "/rig/cycle.reference.x_r2",
        "/rig/cycle.command.tau1",
    ):
        assert needed in paths, needed


PARSER = Path(__file__).parent / "foxglove_parser" / "parse_schemas.js"


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_foxglove_parser_itself_agrees_with_the_port(real_run: Path, tmp_path: Path):
    """Foxglove's own parseJsonSchema.ts (Lichtblick's, bundled unmodified, run by node) takes
    every schema of a real run, and gives the same datatypes and errors as the port."""
    with open(real_run, "rb") as fh:
        summary = make_reader(fh).get_summary()
    items = [
        {
            "topic": c.topic,
            "name": summary.schemas[c.schema_id].name,
            "schema": json.loads(summary.schemas[c.schema_id].data),
        }
        for c in summary.channels.values()
    ]
    bad = [
        {"type": "object", "properties": {"t": {"type": ["number", "null"]}}},
        {"type": "object", "properties": {"g": {"type": "object", "properties": {"a": {}}}}},
        {"type": "object", "properties": {"m": {"type": "array", "items": {"type": "array"}}}},
        {"type": "object", "properties": {"e": {"oneOf": [{"const": "a"}]}}},
        {"type": "object", "properties": {"s": {"type": "string", "contentEncoding": "hex"}}},
        {"type": ["object", "null"], "properties": {}},
    ]
    items += [{"topic": f"bad{i}", "name": "x", "schema": s} for i, s in enumerate(bad)]
    src = tmp_path / "schemas.json"
    src.write_text(json.dumps(items))
    done = subprocess.run(
        ["node", str(PARSER), str(src)], capture_output=True, text=True, timeout=60, check=True
    )
    theirs = json.loads(done.stdout)
    for it in items:
        try:
            dts = parse_json_schema(it["schema"], it["name"])
        except UnsupportedSchemaError as exc:
            mine: dict = {"error": str(exc)}
        else:
            mine = {
                "ok": {
                    k: [[f.name, f.type, f.is_array, f.is_complex, f.is_constant] for f in v]
                    for k, v in dts.items()
                }
            }
        assert mine == theirs[it["topic"]], it["topic"]
        if it["topic"].startswith("/rig/"):
            assert "ok" in theirs[it["topic"]], theirs[it["topic"]]  # Foxglove reads it
