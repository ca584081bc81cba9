"""The mcap library's writer (what ``rig.run.runlog.RunLogWriter`` uses) against foxglove-sdk's
(``foxglove.open_mcap``), on the messages of a real run's run.mcap, each written to a plain file
and through the run log's kill-safe ``LogFile`` (a valid MCAP after every flush: the provisional
footer). Prints CPU time per message (process time, so other load on the machine counts less),
bytes per message, and whether the stock reader reads every message back -- also from the SDK's
file between flushes, before it is closed (what a SIGKILL leaves).

    .venv/bin/python benchmarks/mcap_writers.py [RUN_DIR_OR_MCAP]

Without an argument it makes a 3 s lockstep run on the sim backend first.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from rig.run.logfile import LogFile

CHUNK = 256 * 1024
FLUSH_EVERY = 2000  # messages between flushes (~0.5 s of a 1 kHz run's messages)


class _SeekableLogFile(LogFile):
    """``LogFile`` with the ``seek`` the SDK asks for when seeking is disabled (to where it is)."""

    def seek(self, pos: int, whence: int = 0) -> int:
        cur = self.tell()
        if (whence == 1 and pos == 0) or (whence == 0 and pos == cur):
            return cur
        raise OSError("LogFile cannot seek")


def _messages(path: Path) -> tuple[dict[str, tuple[str, bytes]], list[tuple[str, int, bytes]]]:
    chans: dict[str, tuple[str, bytes]] = {}
    msgs: list[tuple[str, int, bytes]] = []
    with open(path, "rb") as fh:
        for schema, ch, m in make_reader(fh).iter_messages():
            chans[ch.topic] = (schema.name, schema.data)
            msgs.append((ch.topic, m.log_time, m.data))
    return chans, msgs


def _library(chans, msgs, p: Path, through_logfile: bool) -> None:
    fh = open(p, "w+b", buffering=0 if through_logfile else -1)  # noqa: SIM115 - closed below
    out = LogFile(fh) if through_logfile else fh
    w = Writer(out, chunk_size=CHUNK, compression=CompressionType.ZSTD)
    w.start(profile="compliant-rig", library="bench")
    ids = {}
    for topic, (name, data) in chans.items():
        ids[topic] = w.register_channel(topic, "json", w.register_schema(name, "jsonschema", data))
    for i, (topic, lt, data) in enumerate(msgs):
        w.add_message(ids[topic], log_time=lt, data=data, publish_time=lt)
        if through_logfile and out.pending >= 64 * 1024:
            out.commit()
        if i % FLUSH_EVERY == FLUSH_EVERY - 1:
            w.flush()
    w.finish()
    if through_logfile:
        out.commit(final=True)
    fh.close()


def _sdk(chans, msgs, p: Path, through_logfile: bool, check_open: bool = False) -> str:
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    ctx = foxglove.Context()
    opts = MCAPWriteOptions(
        chunk_size=CHUNK, disable_seeking=through_logfile, compression_threads=0
    )
    lf = None
    if through_logfile:
        lf = _SeekableLogFile(open(p, "w+b", buffering=0))  # noqa: SIM115 - lf.close()
        w = foxglove.open_mcap(lf, context=ctx, writer_options=opts)
    else:
        w = foxglove.open_mcap(p, context=ctx, writer_options=opts, allow_overwrite=True)
    chs = {
        topic: foxglove.Channel(
            topic,
            schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
            message_encoding="json",
            context=ctx,
        )
        for topic, (name, data) in chans.items()
    }
    said = ""
    for i, (topic, lt, data) in enumerate(msgs):
        chs[topic].log(data, log_time=lt)
        if i % FLUSH_EVERY == FLUSH_EVERY - 1:
            w.flush()
            if check_open and not said:  # the file as a kill would leave it, read as it is
                said = f"{_stock_count(p)} of {i + 1} read before close"
    w.close()
    if lf is not None:
        lf.commit(final=True)
        lf.close()
    return said


def _stock_count(p: Path) -> int:
    with open(p, "rb") as fh:
        return sum(1 for _ in make_reader(fh).iter_messages())


def main(argv: list[str]) -> None:
    """Measure each writer in a temporary directory, removed at the end (also on an error)."""
    with tempfile.TemporaryDirectory(prefix="mcap-bench-") as tmp:
        _measure(argv, Path(tmp))


def _measure(argv: list[str], tmp: Path) -> None:
    if argv:
        src = Path(argv[0])
        src = src / "run.mcap" if src.is_dir() else src
    else:
        out = tmp / "run"
        subprocess.run(
            [sys.executable, "-m", "rig.cli", "run", "--backend", "sim", "--mode", "lockstep",
             "--duration", "3", "--no-telemetry", "--quiet", "--no-figures", "--out", str(out)],
            check=True, capture_output=True,
        )  # fmt: skip
        src = out / "run.mcap"
    chans, msgs = _messages(src)
    msgs = msgs * max(1, 20000 // max(1, len(msgs)))
    work = tmp / "writers"
    work.mkdir()
    cases: list[tuple[str, Callable[[Path], object]]] = [
        ("mcap library, plain file", lambda p: _library(chans, msgs, p, False)),
        ("mcap library via LogFile (rig's)", lambda p: _library(chans, msgs, p, True)),
        ("foxglove-sdk, plain file", lambda p: _sdk(chans, msgs, p, False)),
        ("foxglove-sdk via LogFile", lambda p: _sdk(chans, msgs, p, True)),
    ]
    print(f"{len(msgs)} messages of {src} ({len(chans)} channels)")
    for name, run in cases:
        p = work / (name.replace(" ", "_").replace(",", "").replace("'", "") + ".mcap")
        best = None
        for _ in range(5):
            t = time.process_time()
            run(p)
            dt = time.process_time() - t
            best = dt if best is None else min(best, dt)
        n = _stock_count(p)
        print(
            f"  {name:34s} {best / len(msgs) * 1e6:6.2f} us CPU/message  "
            f"{os.path.getsize(p) / len(msgs):5.0f} B/message  stock reader: {n}/{len(msgs)}"
        )
    said = _sdk(chans, msgs, work / "open.mcap", True, check_open=True)
    print(f"  foxglove-sdk via LogFile, after its first flush, not closed: {said}")


if __name__ == "__main__":
    main(sys.argv[1:])
