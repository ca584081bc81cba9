"""``rig tui`` driven headless with textual's Pilot (App.run_test) at 80 x 24.

- connect to a virtual rig (in-process ``sim``, and a ``virtual-hw`` process over udp_multicast)
  and see live values;
- step through one calibration in the wizard (scripted bench actions, then manual prompts),
  accept it, save the driver layer's calibration file;
- start a run (``rig run`` in its own process, telemetry over Zenoh into the UI), e-stop it
  with ctrl+e while a text field has focus, and check on the rig's side that its DA outputs,
  driven during the run, are at 0 V - zeroed by the loop, not by the watchdog;
- switch screens (keys 1-4).

Every process the app starts (virtual rig, rig run) is stopped by ``RigTui.shutdown`` in a
``finally``, with timeouts.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from tui_pilot import wait_for

from calibration.session import RigConnection
from drivers.calibration_file import load_calibration
from rig.tui.app import RigTui
from rig.tui.plot import Series, render_plot
from rig.tui.screens import CalibrateScreen, ConnectScreen, RunScreen, RunsScreen

pytestmark = pytest.mark.timeout(240)


def screen_text(app) -> str:
    """Every Static/DataTable text of the current screen (what a person reads)."""
    from textual.widgets import DataTable, Static

    parts = []
    for w in app.screen.query(Static):
        parts.append(str(w.render()))
    for t in app.screen.query(DataTable):
        for r in range(t.row_count):
            parts.append(" ".join(str(c) for c in t.get_row_at(r)))
    return "\n".join(parts)


def make_app(tmp_path: Path, conn: RigConnection, **kw) -> RigTui:
    return RigTui(
        conn,
        cal_out=tmp_path / "cal.toml",
        runs_dir=tmp_path / "runs",
        log_dir=tmp_path,
        **kw,
    )


def test_plot_renders_braille_and_axis_labels():
    text = render_plot(
        [Series("a", [0, 1, 2], [0.0, 1.0, 4.0], "red"), Series("b", [0, 2], [4, 0], "cyan")],
        40,
        6,
        title="t",
    ).plain
    lines = text.splitlines()
    assert len(lines) == 6 and "a" in lines[0] and "b" in lines[0]
    assert any(0x2800 < ord(ch) <= 0x28FF for ch in text)
    assert lines[1].strip().startswith("4") and "0" in lines[-1]


def test_connect_calibrate_save_and_switch_screens(tmp_path):
    """sim backend: live values, one scripted calibration (q1), accept, save, screens 1-4."""

    async def main() -> None:
        app = make_app(tmp_path, RigConnection(backend="sim", mode="lockstep"))
        try:
            async with app.run_test(size=(80, 24)) as pilot:
                assert isinstance(app.screen, ConnectScreen)
                await pilot.press("c")
                assert await wait_for(
                    pilot, lambda: (s := app.snapshot()) is not None and s.volts is not None
                )
                await pilot.pause(0.5)
                text = screen_text(app)
                assert "connected" in text and "q1_dot" in text and "watchdog ok" in text
                assert "alive" in text
                # the physical value shown is the nominal scaling of the raw volts
                snap = app.snapshot()
                assert snap.physical["q1"] == pytest.approx(
                    0.20943951 * snap.volts[1] + 1.5707963, abs=1e-6
                )

                await pilot.press("2")
                assert isinstance(app.screen, CalibrateScreen)
                await pilot.press("enter")  # calibrate q1 (highlighted first), bench assist on
                scr = app.screen
                assert await wait_for(pilot, lambda: scr.state == "review", timeout=60)
                assert len(scr.points) == 6 and scr.result.ok
                assert "within tolerance" in screen_text(app)
                assert "points" in str(scr.query_one("#fit").render())
                await pilot.press("a")
                assert await wait_for(pilot, lambda: "q1" in app.results and scr.state == "idle")
                truth = app.worker.link.backend.rig.sensors.true_scaling()["q1"]
                assert app.ctx.gains["q1"] == pytest.approx(truth[0], rel=1e-3)
                (tmp_path / "cal.toml").write_text("the calibration in use")  # not this session's
                await pilot.press("s")
                await pilot.pause(0.2)
                cal = load_calibration(tmp_path / "cal.toml")
                assert cal.signals.q1.gain == pytest.approx(truth[0], rel=1e-3)
                assert cal.operator == "rig tui"
                kept = list(tmp_path.glob("cal.toml.*.bak"))  # never lost to a save
                assert [p.read_text() for p in kept] == ["the calibration in use"]
                await pilot.press("s")  # this session's own file: saved over, nothing more kept
                await pilot.pause(0.2)
                assert list(tmp_path.glob("cal.toml.*.bak")) == kept

                await pilot.press("3")
                assert isinstance(app.screen, RunScreen)
                await pilot.press("4")
                assert isinstance(app.screen, RunsScreen)
                await pilot.press("1")
                assert isinstance(app.screen, ConnectScreen)
                await pilot.pause(0.3)
                assert "*0.2" in screen_text(app)  # q1 now shows its calibrated scaling
        finally:
            app.shutdown()

    asyncio.run(main())


def test_manual_wizard_waits_for_the_operator_and_can_redo(tmp_path):
    """Bench assist off: each step waits for Enter (a person at the rig); redo restarts."""

    async def main() -> None:
        app = make_app(tmp_path, RigConnection(backend="sim", mode="lockstep"))
        app.procedure_overrides = {"q2": {"angles": (0.6, 1.0, 1.4), "samples": 30}}
        try:
            async with app.run_test(size=(80, 24)) as pilot:
                await pilot.press("c")
                assert await wait_for(pilot, lambda: (s := app.snapshot()) and s.connected)
                await pilot.press("2")
                await pilot.press("b")  # bench assist off: manual prompts
                assert app.bench_assist is False
                await pilot.press("down")  # q2
                scr = app.screen
                await pilot.press("enter")
                assert await wait_for(pilot, lambda: scr.state == "prepare")
                assert "Hold joint 2 at 0.6000 rad" in screen_text(app)
                # the person sets the jig: here the test plays the person's hands
                be = app.worker.link.backend
                for k, angle in enumerate((0.6, 1.0, 1.4)):
                    assert await wait_for(pilot, lambda: scr.state == "prepare")
                    assert f"{angle:.4f} rad" in screen_text(app)
                    be.rig.plant.hold(1, angle)
                    await pilot.press("enter")
                    assert await wait_for(pilot, lambda k=k: len(scr.points) == k + 1)
                assert await wait_for(pilot, lambda: scr.state == "review")
                await pilot.press("r")  # redo
                assert await wait_for(pilot, lambda: scr.state == "prepare")
                assert scr.points == []
                await pilot.press("x")  # cancel the redo
                assert await wait_for(pilot, lambda: scr.state == "idle")
                assert "q2" not in app.results
        finally:
            app.shutdown()

    asyncio.run(main())


def rig_da(conn: RigConnection) -> list[float]:
    """The DA volts the rig applies now, read by a monitor (claim=False: it never takes the
    lease, so the run's stays intact; read_da answers anyone)."""
    from drivers.backends import load_backend

    opts = {**conn.backend_options(), "mode": "realtime", "heartbeat_s": 0.0}
    b = load_backend("can", **opts, open_timeout_s=10.0, maintenance_timeout_s=10.0, claim=False)
    b.open()
    try:
        return list(b.maintenance("read_da")["volts"])
    finally:
        b.close()


@pytest.mark.slow
def test_run_and_estop_with_a_field_focused_against_a_virtual_rig_process(tmp_path):
    """Connect to a virtual-hw process (udp_multicast), start a run from the Run screen, see
    telemetry arrive and the rig driven (its DA outputs, read from the rig, are not 0 V). With
    the --set field focused, ``e`` is typed into it and the run goes on; ctrl+e E-STOPs it. The
    rig's DA outputs, read from the rig again, are 0 V, and the run's log says it stopped on the
    signal with its outputs zeroed. The rig runs in lockstep, so its watchdog (which counts rig
    time) cannot be what zeroed them."""

    async def main() -> None:
        app = make_app(
            tmp_path,
            RigConnection(backend="can", mode="lockstep"),
            run_rate=1000.0,
            run_duration=120.0,
        )
        try:
            async with app.run_test(size=(80, 24)) as pilot:
                await pilot.press("c")
                assert await wait_for(
                    pilot,
                    lambda: (s := app.snapshot()) is not None and s.volts is not None,
                    timeout=40,
                )
                assert app.vrig is not None and app.vrig.alive()
                await pilot.press("3")
                await pilot.press("g")
                assert await wait_for(pilot, lambda: app.runner.running, timeout=20), (
                    app.run_message
                )

                def log() -> str:
                    return "\n".join(app.runner.lines) + f"\n{app.run_message}"

                # telemetry arrives over Zenoh and feeds the plots
                assert await wait_for(pilot, lambda: len(app.history.t) > 10, timeout=90), log()
                await pilot.pause(0.5)
                plot = app.screen.query_one("#p_x1")
                assert plot.series and len(plot.series[0].x) > 10
                assert "RUNNING" in screen_text(app)
                conn = app.vrig.connection
                driven = await asyncio.to_thread(rig_da, conn)
                assert any(abs(v) > 0.01 for v in driven), driven
                before = app.worker
                sets = app.screen.query_one("#sets")
                sets.focus()
                await pilot.press("e")
                assert sets.value == "e" and app.runner.running and not app.runner.estopped
                await pilot.press("ctrl+e")
                assert app.runner.estopped and app.focused is sets
                # rig run writes its report (metrics, figures) before it exits: on a loaded
                # 2-core machine that took 20 s and more
                assert await wait_for(pilot, lambda: not app.runner.running, timeout=150)
                assert await wait_for(pilot, lambda: "E-STOPPED" in screen_text(app), timeout=5)
                assert await asyncio.to_thread(rig_da, conn) == [0.0, 0.0]
                # the link reconnects and reads the rig as found, before writing anything
                assert await wait_for(
                    pilot,
                    lambda: app.worker is not before and app.worker.opened.is_set(),
                    timeout=30,
                )
                w = app.worker
                assert w.found_da == (0.0, 0.0), app.last_found
                assert w.found_status is not None and not w.found_status.watchdog_tripped
                metrics = json.loads((app.runner.out_dir / "metrics.json").read_text())
                assert metrics["outputs_zeroed"] is True
                assert metrics["stop_reason"] == "signal", (metrics.get("stop_message"), log())
        finally:
            app.shutdown()
        assert app.vrig is None and not app.runner.running

    asyncio.run(main())


async def refused(pilot, screen, action, field_id: str, typed: str, said: str) -> None:
    """``typed`` into the field, ``action`` refused with a notice holding ``said``; the field
    emptied again."""
    screen.query_one(f"#{field_id}").value = typed
    action()
    await pilot.pause(0.2)
    shown = [n.message for n in screen.app._notifications]
    assert any(said in m for m in shown), shown
    screen.query_one(f"#{field_id}").value = ""


def test_a_field_that_is_not_a_number_starts_nothing(tmp_path):
    """A length of "5s" or a rate of "abc" ran the default (25 s, 250 Hz) without a word; a seed
    or port that is not a number was replaced by the default; a virtual rig TOML that does not
    exist started a rig that exited, and the link waited 20 s for it. Each is now said at once
    and nothing starts. An empty number field is ``rig tui``'s own --rate/--duration."""

    async def main() -> None:
        app = make_app(tmp_path, RigConnection(backend="sim"), run_rate=500.0, run_duration=2.0)
        try:
            async with app.run_test(size=(80, 24)) as pilot:
                await pilot.press("3")
                screen = app.screen
                assert isinstance(screen, RunScreen)
                started = screen.action_start
                await refused(pilot, screen, started, "dur", "5s", "not started: length [s]: '5s'")
                await refused(pilot, screen, started, "rate", "abc", "rate [Hz]: 'abc' is not a")
                assert app.runner.proc is None and not app.runner.running
                form = screen.form()
                assert (form["rate"], form["duration"]) == (500.0, 2.0)
                await pilot.press("1")
                screen = app.screen
                assert isinstance(screen, ConnectScreen)
                connected = screen.action_connect
                for field_id, typed, said in (
                    ("seed", "abc", "not connected: seed: 'abc' is not a whole number"),
                    ("seed", "-3", "seed: -3 is below 0"),
                    ("port", "70000", "port: 70000 is above 65535"),
                    ("vcfg", str(tmp_path / "none.toml"), "none.toml does not exist"),
                ):
                    await refused(pilot, screen, connected, field_id, typed, said)
                assert app.worker is None and app.vrig is None
                # connected, the table reads the rig; disconnected, it shows no reading at all
                await pilot.press("c")
                assert await wait_for(
                    pilot, lambda: (s := app.snapshot()) is not None and s.volts is not None
                )
                await pilot.pause(0.5)
                table = screen.query_one("#channels")
                assert table.get_cell("q1", "volts") != "-"
                await pilot.press("d")
                assert await wait_for(pilot, lambda: table.get_cell("q1", "volts") == "-")
                assert {table.get_cell(n, c) for n in ("F1", "q2", "tau1")
                        for c in ("volts", "phys")} == {"-"}  # fmt: skip
        finally:
            app.shutdown()

    asyncio.run(main())
