"""Reading a run log (``run.mcap``, written by :class:`rig.run.runlog.RunLogWriter`) back into
flat columns, events and the run's configuration -- a finished file, and a truncated one (no
summary, no footer, a torn last chunk: a SIGKILLed run), up to its last complete chunk.

Units are SI throughout (s, m, rad, N, N m, V); timing fields are in microseconds (``_us``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.run.foxglove_schemas import LOG_ONLY_KEYS
from rig.run.runlog import CONFIG_TOPIC, CYCLE_TOPIC, EVENT_TOPIC

__all__ = ["RunData", "cycle_columns", "iter_records", "read_run"]


@dataclass
class RunData:
    """What a run log holds: flat columns (``"group.field"``), events, config and flags."""

    columns: dict[str, np.ndarray]
    events: list[dict[str, Any]]
    config_toml: str | None
    calibration_hash: str | None
    info: dict[str, Any]
    layout: list[str]
    complete: bool  # footer with a summary present (the writer closed the file)
    path: Path | None = None
    last_cycle_logged_ns: int | None = None  # wall clock (time.time_ns) the last cycle was taken

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def col(self, name: str) -> np.ndarray:
        """Column by full name or unique leaf name (``"F1"`` for ``"measurement.F1"``)."""
        if name in self.columns:
            return self.columns[name]
        matches = [k for k in self.columns if k.rpartition(".")[2] == name]
        if len(matches) == 1:
            return self.columns[matches[0]]
        raise KeyError(name if not matches else f"{name} is ambiguous: {matches}")

    def has(self, name: str) -> bool:
        try:
            self.col(name)
        except KeyError:
            return False
        return True

    @property
    def stop_event(self) -> dict[str, Any] | None:
        stops = [e for e in self.events if e.get("kind") == "stop"]
        return stops[-1] if stops else None


def iter_records(path: Path | str) -> tuple[list[Any], bool]:
    """All readable MCAP records of a possibly truncated file, and whether it is complete: a
    Footer with a summary was seen (the writer closed the file; the provisional end of a
    log still being written, or killed, has a Footer without one). Reading stops at the first
    record that does not read (a torn tail)."""
    from mcap.records import Footer
    from mcap.stream_reader import StreamReader

    records: list[Any] = []
    complete = False
    with open(path, "rb") as fh:
        reader = StreamReader(fh, record_size_limit=1 << 30)
        try:
            for rec in reader.records:
                records.append(rec)
                if isinstance(rec, Footer):
                    complete = rec.summary_start != 0
        except Exception:  # truncated: a torn record at the end (EndOfFile, zstd, struct ...)
            pass
    return records, complete


def cycle_columns(messages: list[bytes], layout: list[str]) -> dict[str, np.ndarray]:
    """The ``/rig/cycle`` messages (JSON documents of nested groups) as float64 columns named
    ``"group.field"``, NaN where a value is null or absent: the layout's names first, in its
    order, then any other field in the order the reader meets it. One pass of pyarrow's JSON
    reader (C++) with the layout's fields declared float64 -- an integer field is its float
    value, exact up to 2**53 -- about 10x faster than ``json.loads`` per message and a Python
    flatten (5000 cycles of 78 fields: ~40 ms)."""
    import pyarrow as pa
    import pyarrow.json as pajson

    if not messages:
        return {name: np.empty(0) for name in layout}
    groups: dict[str, list[str]] = {}
    for name in layout:
        group, _, leaf = name.rpartition(".")
        groups.setdefault(group, []).append(leaf)
    fields = []
    for group, leaves in groups.items():
        members = [pa.field(leaf, pa.float64()) for leaf in leaves]
        fields += members if not group else [pa.field(group, pa.struct(members))]
    opts = pajson.ParseOptions(explicit_schema=pa.schema(fields), unexpected_field_behavior="infer")
    table = pajson.read_json(pa.py_buffer(b"\n".join(messages)), parse_options=opts)
    while any(pa.types.is_struct(f.type) for f in table.schema):
        table = table.flatten()
    found = {name: table.column(name) for name in table.column_names}
    names = [*layout, *(n for n in found if n not in set(layout))]
    out: dict[str, np.ndarray] = {}
    for name in names:
        col = found.get(name)
        if col is None:
            out[name] = np.full(len(messages), np.nan)
        else:
            out[name] = np.asarray(
                col.cast(pa.float64()).to_numpy(zero_copy_only=False), dtype=np.float64
            )
    return out


def read_run(path: Path | str) -> RunData:
    """Read ``run.mcap`` (or a run directory) into columns; works on a SIGKILLed run too."""
    from mcap.records import Channel, Message, Metadata

    path = Path(path)
    if path.is_dir():
        path = path / "run.mcap"
    records, complete = iter_records(path)
    channels: dict[int, str] = {}
    cycles: list[bytes] = []
    events: list[dict[str, Any]] = []
    config_toml = None
    cal_hash = None
    info: dict[str, Any] = {}
    layout: list[str] = []
    last_pub: int | None = None
    for rec in records:
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message):
            topic = channels.get(rec.channel_id)
            if topic == CYCLE_TOPIC:
                cycles.append(rec.data)
                last_pub = rec.publish_time
            elif topic == EVENT_TOPIC:
                ev = json.loads(rec.data)
                for key in LOG_ONLY_KEYS:  # the foxglove.Log form; the rig's event is the rest
                    ev.pop(key, None)
                events.append(ev)
            elif topic == CONFIG_TOPIC and config_toml is None:
                msg = json.loads(rec.data)
                config_toml = msg.get("config_toml")
                cal_hash = msg.get("calibration_hash")
                info = msg.get("info") or {}
                layout = msg.get("layout") or []
        elif isinstance(rec, Metadata) and rec.name == "run" and config_toml is None:
            config_toml = rec.metadata.get("config_toml")
            cal_hash = rec.metadata.get("calibration_hash") or None
            layout = json.loads(rec.metadata.get("layout", "[]"))
            info = json.loads(rec.metadata.get("info", "{}"))
    columns = cycle_columns(cycles, layout)
    return RunData(
        columns=columns,
        events=events,
        config_toml=config_toml,
        calibration_hash=cal_hash,
        info=info,
        layout=layout,
        complete=complete,
        path=path,
        last_cycle_logged_ns=last_pub,
    )
