"""``rig tui`` with the rigs it starts and what quitting ends, driven headless with textual's
Pilot (found by a new operator's trial):

- a virtual rig started from a TOML of another rig id (the off-nominal rig) is the rig the
  TUI's runs drive: over Zenoh they reached ``rig/virtual`` and found no rig;
- a virtual rig that cannot start (its Zenoh endpoint in use) is said at once, with its own
  error line, and is not left behind;
- ``q`` during a calibration asks again, then cancels it (outputs 0 V) before the app ends;
  accepted fits not saved are said before they are lost;
- an experiment file named on the Run screen fills its rate, length and mode fields;
- the Connect screen's scaling column shows an offset whole.

Every process the app starts is stopped by ``RigTui.shutdown`` in a ``finally``, with timeouts.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path

import pytest
from textual.widgets import Input, Select
from tui_pilot import wait_for

from calibration.session import RigConnection
from rig.tui.app import RigTui

pytestmark = pytest.mark.timeout(240)

REPO = Path(__file__).resolve().parents[3]


def make_app(tmp_path: Path, conn: RigConnection, **kw) -> RigTui:
    return RigTui(
        conn, cal_out=tmp_path / "cal.toml", runs_dir=tmp_path / "runs", log_dir=tmp_path, **kw
    )


def notices(app: RigTui) -> list[str]:
    return [n.message for n in app._notifications]


@pytest.mark.slow
def test_a_run_drives_the_rig_the_tui_started_from_another_rigs_toml_over_zenoh(tmp_path):
    """The off-nominal rig (rig_id 'off-nominal') started by the TUI, over Zenoh: its runs
    connected to the key of rig 'virtual' and stopped after 20 s on "no rig"; they name the
    rig the link reached, and run to their end on it."""
    conn = RigConnection(
        backend="can",
        transport="zenoh",
        mode="lockstep",
        virtual_config=str(REPO / "virtual_hw/rig_off_nominal.toml"),
    )
    app = make_app(tmp_path, conn, run_rate=250.0, run_duration=0.5, run_mode="lockstep")

    async def main() -> None:
        try:
            async with app.run_test(size=(100, 30)) as pilot:
                await pilot.press("c")
                assert await wait_for(pilot, lambda: app.snapshot().connected, 60), app.link_state
                assert app.current is not None and app.current.rig_id == "off-nominal"
                await pilot.press("3", "g")
                assert await wait_for(pilot, lambda: app.runner.proc is not None, 30)
                assert await wait_for(pilot, lambda: not app.runner.running, 120)
                out = app.runner.out_dir
                metrics = json.loads((out / "metrics.json").read_text())
                assert metrics["stop_reason"] == "end", list(app.runner.lines)
                assert 'rig_id = "off-nominal"' in (out / "config.toml").read_text()
        finally:
            app.shutdown()

    asyncio.run(main())


def test_a_virtual_rig_that_cannot_start_is_said_at_once_and_not_left_running(tmp_path):
    """The rig's Zenoh endpoint held by another program: the TUI waited ~23 s, then said "no
    rig ... no Zenoh session answers there" beside "virtual rig process: exited". Now the
    rig's exit ends the wait, its own error is the message, and no process is kept."""
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    endpoint = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
    conn = RigConnection(backend="can", transport="zenoh", endpoint=endpoint, mode="lockstep")
    app = make_app(tmp_path, conn)

    async def main() -> None:
        try:
            async with app.run_test(size=(100, 30)) as pilot:
                t0 = time.monotonic()
                await pilot.press("c")
                failed = await wait_for(pilot, lambda: "failed" in app.link_state, 40)
                assert failed, app.link_state
                took = time.monotonic() - t0
                said = app.link_state
                assert "the virtual rig process exited with code 2" in said, said
                assert "Address already in use" in said, said
                assert took < 15.0, (took, said)  # not the 20 s start-up timeout
                assert app.vrig is None  # stopped, not left running
        finally:
            app.shutdown()
            holder.close()

    asyncio.run(main())


def test_quitting_during_a_calibration_asks_then_cancels_it_and_warns_of_unsaved_fits(tmp_path):
    """``q`` during a calibration quit at once: the procedure went on (motor contacts after the
    app had gone) and the accepted fits were lost without a word. Now ``q`` says what it would
    end or lose; a second ``q`` cancels the calibration (outputs 0 V) and the app ends once
    the procedure has."""
    app = make_app(tmp_path, RigConnection(backend="sim", mode="lockstep"))

    async def main() -> None:
        try:
            async with app.run_test(size=(100, 30)) as pilot:
                await pilot.press("c")
                assert await wait_for(pilot, lambda: app.snapshot().connected, 30)
                await pilot.press("2", "enter")  # q1, bench assist on
                scr = app.screen
                assert await wait_for(pilot, lambda: scr.state == "review", 60)
                await pilot.press("a")
                assert await wait_for(pilot, lambda: "q1" in app.results and scr.state == "idle")
                await pilot.press("q")
                await pilot.pause(0.2)
                assert app.is_running
                assert any("fits accepted but not saved: q1" in m for m in notices(app))
                await pilot.pause(3.2)  # the question lapses
                await pilot.press("enter")  # q1 again
                assert await wait_for(pilot, lambda: app.snapshot().job is not None, 10)
                await pilot.press("q")
                await pilot.pause(0.2)
                assert app.is_running and app.snapshot().job is not None
                said = notices(app)[-1]
                assert "calibrating q1 is in progress (q1 accepted, not saved)" in said, said
                worker = app.worker
                await pilot.press("q")
                assert await wait_for(pilot, lambda: not app.is_running, 15)
                assert worker.snapshot().job is None  # cancelled before the app ended
                assert list(worker.sampler.written) == [0.0, 0.0]
        finally:
            app.shutdown()
        assert worker.finished.is_set()

    asyncio.run(main())


def test_an_experiment_file_fills_the_run_fields_with_its_run(tmp_path):
    """``rate_hz = 500`` in the experiment file ran at the Run screen's 250 Hz (the TUI passes
    its fields over the file): the fields take the file's ``[run]`` when it is named."""
    exp = tmp_path / "exp500.toml"
    exp.write_text('[run]\nrate_hz = 500.0\nduration_s = 1.5\nmode = "lockstep"\n')
    app = make_app(tmp_path, RigConnection(backend="sim", mode="lockstep"))

    async def main() -> None:
        try:
            async with app.run_test(size=(100, 30)) as pilot:
                await pilot.press("3")
                scr = app.screen
                field = scr.query_one("#exp", Input)
                field.focus()
                field.value = str(exp)
                await pilot.press("enter")
                await pilot.pause(0.2)
                form = scr.form()
                assert (form["rate"], form["duration"], form["mode"]) == (500.0, 1.5, "lockstep")
                assert scr.query_one("#rmode", Select).value == "lockstep"
                assert any("rate_hz, duration_s, mode" in m for m in notices(app))
        finally:
            app.shutdown()

    asyncio.run(main())


def test_the_scaling_column_shows_an_offset_whole(tmp_path):
    """The Connect screen cut '*1.5834 rad/s/V, -0.01501' to '... -0.01' (a column as wide as
    its header): the column grows with what it shows."""
    app = make_app(tmp_path, RigConnection(backend="sim", mode="lockstep"))
    app.ctx.gains["q1_dot"], app.ctx.offsets["q1_dot"] = 1.5834, -0.01501
    app.ctx.calibrated.add("q1_dot")

    async def main() -> None:
        try:
            async with app.run_test(size=(140, 40)) as pilot:
                await pilot.pause(0.5)
                rows = [s.text for s in app.screen._compositor.render_strips()]
                assert any("*1.5834 rad/s/V, -0.01501" in r for r in rows), rows
        finally:
            app.shutdown()

    asyncio.run(main())
