"""Foxglove's own JSON-schema rules, applied to a run log (the test that a run's ``run.mcap``
opens in Foxglove with every field plottable).

**The rules** (:func:`parse_json_schema`): a port of ``parseJsonSchema`` of
``packages/mcap-support/src/parseJsonSchema.ts`` (Lichtblick, the open fork of Foxglove Studio;
the same code as foxglove/studio's). A property must have a single ``type`` of ``boolean``,
``string`` (no ``contentEncoding`` but ``base64``), ``number`` (float64), ``integer`` (uint32 if
``minimum >= 0``, else int32), ``object`` (recursively, ``"type": "object"``) or ``array`` of one
of those (no nested arrays), or a ``oneOf`` of numeric ``const`` alternatives (an enum, uint32).
Anything else -- a list of types such as ``["number", "null"]``, ``"null"``, no type -- throws
``Unsupported type`` and the whole channel is unreadable. :func:`check_run_log` applies these
rules to every channel of an MCAP file and checks its messages against the parsed types.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ChannelReport",
    "FieldDef",
    "UnsupportedSchemaError",
    "check_message",
    "check_run_log",
    "parse_json_schema",
    "plottable_paths",
]


def _js(value: Any) -> str:
    """``JSON.stringify`` of a value (as Foxglove's messages print it: no spaces)."""
    return json.dumps(value, separators=(",", ":"))


class UnsupportedSchemaError(ValueError):
    """A JSON schema Foxglove's parser throws on (the message is the parser's)."""


@dataclass(frozen=True)
class FieldDef:
    """One field of a parsed datatype (Foxglove's ``MessageDefinitionField``)."""

    name: str
    type: str  # bool, string, float64, int32, uint32, uint8 (base64 bytes) or a datatype name
    is_array: bool = False
    is_complex: bool = False
    is_constant: bool = False


def _int_type(schema: dict[str, Any]) -> str:
    lo, xlo = schema.get("minimum"), schema.get("exclusiveMinimum")
    unsigned = (_is_num(lo) and lo >= 0) or (_is_num(xlo) and xlo >= 0)
    return "uint32" if unsigned else "int32"


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def parse_json_schema(schema: dict[str, Any], root: str) -> dict[str, list[FieldDef]]:
    """Foxglove's ``parseJsonSchema`` (see the module docstring): the datatypes (name -> fields)
    of a JSON schema, or :class:`UnsupportedSchemaError` with the message Foxglove would show."""
    datatypes: dict[str, list[FieldDef]] = {}

    def add(s: dict[str, Any], type_name: str, key_path: list[str]) -> None:
        if s.get("type") != "object":
            raise UnsupportedSchemaError(
                f'Expected "type": "object" for schema {type_name}, got {_js(s.get("type"))}'
            )
        fields: list[FieldDef] = []
        for name, fs in (s.get("properties") or {}).items():
            where = ".".join([*key_path, name])
            if isinstance(fs.get("oneOf"), list):
                if all(_is_num(alt.get("const")) for alt in fs["oneOf"]):
                    fields += [
                        FieldDef(str(alt.get("title")), "uint32", is_constant=True)
                        for alt in fs["oneOf"]
                    ]
                    fields.append(FieldDef(name, "uint32"))
                    continue
                raise UnsupportedSchemaError(
                    f"Unsupported type for {where}: oneOf alternatives must have number values"
                )
            kind = fs.get("type")
            if kind == "boolean":
                fields.append(FieldDef(name, "bool"))
            elif kind == "string":
                enc = fs.get("contentEncoding")
                if enc is None:
                    fields.append(FieldDef(name, "string"))
                elif enc == "base64":
                    fields.append(FieldDef(name, "uint8", is_array=True))
                else:
                    raise UnsupportedSchemaError(
                        f"Unsupported contentEncoding {_js(enc)} in {where}"
                    )
            elif kind == "number":
                fields.append(FieldDef(name, "float64"))
            elif kind == "integer":
                fields.append(FieldDef(name, _int_type(fs)))
            elif kind == "object":
                nested = f"{type_name}.{name}"
                add(fs, nested, [*key_path, name])
                fields.append(FieldDef(name, nested, is_complex=True))
            elif kind == "array":
                items = fs.get("items") or {}
                it = items.get("type")
                if it == "boolean":
                    fields.append(FieldDef(name, "bool", is_array=True))
                elif it == "string":
                    if items.get("contentEncoding") is not None:
                        raise UnsupportedSchemaError(
                            f"Unsupported contentEncoding {_js(items['contentEncoding'])} "
                            f"for array item {where}"
                        )
                    fields.append(FieldDef(name, "string", is_array=True))
                elif it == "number":
                    fields.append(FieldDef(name, "float64", is_array=True))
                elif it == "integer":
                    fields.append(FieldDef(name, _int_type(items), is_array=True))
                elif it == "object":
                    nested = f"{type_name}.{name}"
                    add(items, nested, [*key_path, name])
                    fields.append(FieldDef(name, nested, is_array=True, is_complex=True))
                else:
                    raise UnsupportedSchemaError(
                        f"Unsupported type {_js(it) if 'type' in items else 'undefined'} "
                        f"for array item {where}"
                    )
            else:
                shown = _js(kind) if "type" in fs else "undefined"  # JSON.stringify(undefined)
                raise UnsupportedSchemaError(f"Unsupported type {shown} for {where}")
        datatypes[type_name] = fields

    add(schema, root, [])
    return datatypes


_NUMERIC = {"float64": float, "int32": int, "uint32": int}


def plottable_paths(datatypes: dict[str, list[FieldDef]], root: str) -> dict[str, str]:
    """Message paths (``"measurement.F1"``, arrays as ``"joints[:].position"``) of every
    numeric or boolean leaf reachable from ``root``, with its Foxglove type: what the Plot
    panel offers."""
    out: dict[str, str] = {}

    def walk(type_name: str, prefix: str) -> None:
        for f in datatypes.get(type_name, []):
            if f.is_constant:
                continue
            path = f"{prefix}{f.name}{'[:]' if f.is_array else ''}"
            if f.is_complex:
                walk(f.type, path + ".")
            elif f.type in _NUMERIC or f.type == "bool":
                out[path] = f.type

    walk(root, "")
    return out


def _check_value(
    value: Any, fdef: FieldDef, datatypes: dict[str, list[FieldDef]], where: str, out: list[str]
) -> None:
    if value is None:
        return  # a missing value: Foxglove leaves a gap
    if fdef.is_array and fdef.type != "uint8":
        if not isinstance(value, list):
            out.append(f"{where}: expected an array, got {type(value).__name__}")
            return
        one = FieldDef(fdef.name, fdef.type, is_complex=fdef.is_complex)
        for i, v in enumerate(value[:8]):
            _check_value(v, one, datatypes, f"{where}[{i}]", out)
        return
    if fdef.is_complex:
        if not isinstance(value, dict):
            out.append(f"{where}: expected an object, got {type(value).__name__}")
            return
        check_message(value, datatypes, fdef.type, out, where + ".")
        return
    t = fdef.type
    ok = {
        "float64": _is_num(value),
        "int32": isinstance(value, int) and not isinstance(value, bool),
        "uint32": isinstance(value, int) and not isinstance(value, bool) and value >= 0,
        "bool": isinstance(value, bool),
        "string": isinstance(value, str),
        "uint8": isinstance(value, str),
    }.get(t, True)
    if not ok:
        out.append(f"{where}: {json.dumps(value)[:40]} is not a {t}")


def check_message(
    msg: dict[str, Any],
    datatypes: dict[str, list[FieldDef]],
    type_name: str,
    out: list[str],
    prefix: str = "",
    *,
    declared: bool = False,
) -> None:
    """Append to ``out`` what in ``msg`` does not match the parsed datatype ``type_name``: a
    value of another type (an integer field written as ``299.0``), and with ``declared`` a key
    the schema does not declare (a field no panel would offer)."""
    fields = {f.name: f for f in datatypes.get(type_name, []) if not f.is_constant}
    for key, value in msg.items():
        fdef = fields.get(key)
        if fdef is None:
            if declared:
                out.append(f"{prefix}{key}: not declared in the schema")
            continue
        _check_value(value, fdef, datatypes, prefix + key, out)


@dataclass
class ChannelReport:
    """What :func:`check_run_log` found on one channel."""

    topic: str
    schema_name: str
    messages: int = 0
    plottable: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)


def check_run_log(
    path: Path | str, *, max_messages: int | None = None, strict_topics: Iterable[str] = ()
) -> dict[str, ChannelReport]:
    """Apply Foxglove's rules to every channel of the MCAP file ``path`` (read with the stock
    reader): JSON message encoding with a ``jsonschema`` schema, the schema parsed by
    :func:`parse_json_schema` (a failure is a problem: Foxglove could not read the channel),
    and each message (up to ``max_messages`` per channel) checked against the parsed types
    (:func:`check_message`; ``strict_topics``: also every key declared). Returns a report per
    topic; a good file has no problems anywhere."""
    from mcap.reader import make_reader

    strict = set(strict_topics)
    reports: dict[str, ChannelReport] = {}
    parsed: dict[int, dict[str, list[FieldDef]] | None] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            rep = reports.get(channel.topic)
            if rep is None:
                rep = reports[channel.topic] = ChannelReport(
                    channel.topic, schema.name if schema else ""
                )
                dts = None
                if channel.message_encoding != "json":
                    rep.problems.append(f"message encoding {channel.message_encoding!r}, not json")
                elif schema is None or schema.encoding != "jsonschema":
                    rep.problems.append("no jsonschema schema")
                else:
                    try:
                        dts = parse_json_schema(json.loads(schema.data), schema.name)
                    except UnsupportedSchemaError as exc:
                        rep.problems.append(str(exc))
                    else:
                        rep.plottable = plottable_paths(dts, schema.name)
                parsed[channel.id] = dts
            rep.messages += 1
            dts = parsed.get(channel.id)
            if dts is None or (max_messages is not None and rep.messages > max_messages):
                continue
            found: list[str] = []
            check_message(
                json.loads(message.data),
                dts,
                schema.name,
                found,
                declared=channel.topic in strict,
            )
            for p in found:
                if len(rep.problems) < 20 and p not in rep.problems:
                    rep.problems.append(p)
    return reports
