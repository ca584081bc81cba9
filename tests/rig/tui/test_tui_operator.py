"""What an operator relies on in ``rig tui``, driven headless with textual's Pilot at 80 x 24:

- the E-STOP keys (ctrl+e always; e and escape outside a text field, where e is a letter and
  escape leaves the field), on every screen and the help screen;
- the footer shows the E-STOP key with any focus, and nothing in it is cut off at 80 columns;
- labelled form fields with units, a ``?`` help screen that lists every key;
- the Run screen's status line keeps the stop reason on its first row;
- plots with a labelled time axis and plain tick numbers (``0``, never ``-4e-10``);
- an E-STOP pressed after a run ended by itself leaves the run's report alone (a real
  ``rig run`` against the in-process sim rig);
- idle on the Connect screen the link sends no DA command, so the rig's watchdog has nothing to
  time out: a 150 ms stall of the UI process (what a full garbage collection does) trips
  nothing (a real ``virtual-hw`` process in real time).

Every process a test starts (virtual rig, rig run) is stopped by ``RigTui.shutdown`` in a
``finally``, with timeouts.
"""

from __future__ import annotations

import asyncio
import ctypes
import json
import os
import signal
import subprocess
from pathlib import Path

import pytest
from textual.widgets import Input, Label
from textual.widgets._footer import FooterKey
from tui_pilot import wait_for

from calibration.session import RigConnection
from rig.tui.app import RigTui
from rig.tui.plot import Series, render_plot
from rig.tui.screens import CalibrateScreen, ConnectScreen, RunScreen, RunsScreen

pytestmark = pytest.mark.timeout(180)

SIZE = (80, 24)
SCREENS = {"1": ConnectScreen, "2": CalibrateScreen, "3": RunScreen, "4": RunsScreen}


def screen_lines(app) -> list[str]:
    """The screen as the terminal shows it, one string per row."""
    return [s.text for s in app.screen._compositor.render_strips()]


def make_app(tmp_path: Path, conn: RigConnection | None = None, **kw) -> RigTui:
    return RigTui(
        conn or RigConnection(backend="sim", mode="lockstep"),
        cal_out=tmp_path / "cal.toml",
        runs_dir=tmp_path / "runs",
        log_dir=tmp_path,
        **kw,
    )


def count_estops(app: RigTui) -> list[str]:
    """Record every E-STOP the app carries out (the real action still runs)."""
    calls: list[str] = []
    real = app.action_estop

    def estop() -> None:
        calls.append(type(app.screen).__name__)
        real()

    app.action_estop = estop  # type: ignore[method-assign]
    return calls


def estop_key(app) -> FooterKey | None:
    keys = [k for k in app.screen.query(FooterKey) if k.action == "app.estop"]
    return keys[0] if keys else None


# -- keys ----------------------------------------------------------------------------------------
def test_estop_keys_on_every_screen_and_in_a_text_field(tmp_path):
    """e and escape E-STOP on every screen when no text field has focus; in a field e is typed
    and escape leaves the field; ctrl+e E-STOPs always, the field focused too."""

    async def main() -> None:
        app = make_app(tmp_path)
        calls = count_estops(app)
        try:
            async with app.run_test(size=SIZE) as pilot:
                for key, cls in SCREENS.items():
                    await pilot.press(key)
                    assert isinstance(app.screen, cls)
                    # the screen's own focus (Calibrate: signal list, Runs: table), then none
                    for _ in range(2):
                        for k in ("e", "escape", "ctrl+e"):
                            n = len(calls)
                            await pilot.press(k)
                            assert len(calls) == n + 1, (cls.__name__, app.focused, k)
                        app.screen.set_focus(None)
                # a text field: e is a letter, escape leaves the field, ctrl+e E-STOPs
                for key in ("1", "3"):
                    await pilot.press(key)
                    field = app.screen.query(Input).first()
                    field.focus()
                    await pilot.pause(0.05)
                    before, n = field.value, len(calls)
                    await pilot.press("end", "e")
                    assert field.value == before + "e" and len(calls) == n
                    await pilot.press("ctrl+e")
                    assert len(calls) == n + 1 and app.focused is field
                    await pilot.press("escape")
                    assert app.focused is None and len(calls) == n + 1
                    await pilot.press("e")
                    assert len(calls) == n + 2
                # an open choice list searches as one types: e is a letter there, ctrl+e E-STOPs
                sel = app.screen.query_one("#rmode")
                sel.focus()
                await pilot.press("enter")
                assert await wait_for(pilot, lambda: sel.expanded, 5)
                n = len(calls)
                await pilot.press("e")
                assert len(calls) == n and sel.expanded
                assert await wait_for(
                    pilot, lambda: (k := estop_key(app)) and k.key_display == "^e"
                )
                await pilot.press("ctrl+e")
                assert len(calls) == n + 1
                await pilot.press("escape")  # closes the list
                assert await wait_for(pilot, lambda: not sel.expanded, 5) and len(calls) == n + 1
                app.screen.set_focus(None)
                # the help screen (a modal: the app's own keys are not active there)
                await pilot.press("question_mark")
                assert type(app.screen).__name__ == "HelpScreen"
                n = len(calls)
                await pilot.press("e", "escape", "ctrl+e")
                assert calls[n:] == ["HelpScreen"] * 3
                await pilot.press("question_mark")
                assert isinstance(app.screen, RunScreen)
        finally:
            app.shutdown()

    asyncio.run(main())


def test_footer_shows_the_estop_key_with_any_focus_and_fits_80_columns(tmp_path):
    """Every screen, with nothing focused and with each of its text fields focused: the footer
    has the E-STOP key first, saying which keys work now, and every key in it lies inside the
    80 columns (the Calibrate footer used to run past the E-STOP hint)."""

    async def main() -> None:
        app = make_app(tmp_path)
        try:
            async with app.run_test(size=SIZE) as pilot:
                for key, cls in SCREENS.items():
                    await pilot.press(key)
                    assert isinstance(app.screen, cls)
                    focus: list[Input | None] = [None, *app.screen.query(Input)]
                    for widget in focus:
                        app.screen.set_focus(widget)
                        shown = "^e" if widget is not None else "esc/e"

                        def footer_ready(shown=shown) -> bool:
                            k = estop_key(app)
                            return k is not None and k.key_display == shown and k.region.width

                        where = f"{cls.__name__} focus {widget and widget.id}"
                        assert await wait_for(pilot, footer_ready, 5), where
                        k = estop_key(app)
                        assert k.key_display == shown and k.description == "E-STOP", where
                        keys = list(app.screen.query(FooterKey))
                        assert keys[0] is k, where
                        for fk in keys:
                            assert fk.region.width > 0, (where, fk.key)
                            assert fk.region.right <= SIZE[0], (where, fk.key, fk.region)
                        bottom = screen_lines(app)[-1]
                        assert bottom.startswith(f"{shown} E-STOP"), (where, bottom)
                        if widget is not None:
                            assert "esc Leave field" in bottom, (where, bottom)
                    app.screen.set_focus(None)
                # Calibrate: every key of the idle wizard is in the footer
                await pilot.press("2")
                words = ("E-STOP", "Calibrate", "All", "Bench", "Save", "Help", "Quit")
                assert await wait_for(
                    pilot, lambda: all(w in screen_lines(app)[-1] for w in words), 5
                ), screen_lines(app)[-1]
        finally:
            app.shutdown()

    asyncio.run(main())


def test_form_fields_are_labelled_with_units(tmp_path):
    """Every text field and choice on the Connect and Run screens has a label beside it; the
    Run screen's rate and length carry their units."""

    async def main() -> None:
        app = make_app(tmp_path)
        try:
            async with app.run_test(size=SIZE) as pilot:
                labels: dict[str, str] = {}
                for key in ("1", "3"):
                    await pilot.press(key)
                    for w in [*app.screen.query(Input), *app.screen.query("Select")]:
                        box = w.parent
                        assert box is not None and box.has_class("field"), w.id
                        label = box.query_one(Label)
                        text = str(label.render()).strip()
                        assert text, w.id
                        assert label.region.width > 0 and label.region.right <= SIZE[0], w.id
                        labels[w.id] = text
                assert labels["rate"] == "rate [Hz]" and labels["dur"] == "length [s]"
                assert "[TOML]" in labels["exp"] and "[TOML]" in labels["cal"]
                assert labels["seed"] == "seed" and labels["port"] == "port"
        finally:
            app.shutdown()

    asyncio.run(main())


def test_help_screen_lists_every_key(tmp_path):
    """``?`` opens a help screen naming every key of the app and of each screen."""

    async def main() -> None:
        app = make_app(tmp_path)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("question_mark")
                help_ = app.screen
                assert type(help_).__name__ == "HelpScreen"
                await pilot.pause(0.1)
                text = "\n".join(screen_lines(app))
                bindings = [*app.BINDINGS]
                for cls in SCREENS.values():
                    bindings += cls.BINDINGS
                for b in bindings:
                    shown = b.key_display or app.get_key_display(b)
                    if b.action in ("estop", "app.estop", "leave_field"):
                        continue
                    assert shown in text, (b.key, b.description)
                    assert (b.tooltip or b.description).split()[0] in text, b
                assert "^e" in text and "esc, e" in text and "E-STOP" in text
                # the box fits 80 x 24 (nothing below the footer row, nothing past 80 columns)
                for w in help_.query("#helpbox, #help_left, #help_right"):
                    assert w.region.bottom <= SIZE[1] - 1 and w.region.right <= SIZE[0], w
                await pilot.press("q")  # closes the help, does not quit
                assert isinstance(app.screen, ConnectScreen)
        finally:
            app.shutdown()

    asyncio.run(main())


# -- layout at 80 x 24 -----------------------------------------------------------------------------
def test_run_status_keeps_the_stop_reason_on_its_first_row(tmp_path):
    """An e-stopped run's status at 80 columns: row 1 says E-STOPPED with the stop reason, row 2
    the numbers, each on its own row (the reason used to wrap onto the second row); row 3 the
    line that says why it stopped, not whatever rig run printed last."""

    async def main() -> None:
        app = make_app(tmp_path)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("3")
                done = subprocess.Popen(["sh", "-c", "exit 1"])
                done.wait(10)
                app.runner.proc = done
                app.runner.estopped = True
                app.runner.out_dir = tmp_path / "runs" / "20261219-120000"
                app.runner.lines.append("stopped (signal): SIGTERM (DA outputs 0 V)")
                # what rig run prints after it (a run refused in bench mode ended with "nothing
                # kept: ... removed", and the reason was not on the screen)
                app.runner.lines.append("virtual rig stopped (exit code 0)")
                app.history.add(
                    {"t": 12.345, "rate_hz": 999.7, "misses": 12, "faults": 3, "F1": -2.987,
                     "k_hat": 10234.5, "state": "stopped", "reason": "signal"}
                )  # fmt: skip
                await pilot.pause(0.5)
                status = app.screen.query_one("#runstatus")
                assert status.region.height == 4
                rows = screen_lines(app)[status.region.y : status.region.bottom]
                assert rows[0].startswith("E-STOPPED (signal)"), rows
                assert rows[1].startswith("t 12.35 s | 1000 Hz | misses 12 | faults 3"), rows
                assert "k_hat 1.02e+04 N/m" in rows[1], rows
                assert rows[2].startswith("stopped (signal): SIGTERM"), rows
                # the Stop key: not shown as a failure ("ENDED (exit 1): signal" in red)
                app.runner.estopped, app.runner.stopped = False, True
                app.runner.lines.append("stopped (signal): SIGINT received (DA outputs 0 V)")
                await pilot.pause(0.5)
                rows = screen_lines(app)[status.region.y : status.region.bottom]
                assert rows[0].startswith("STOPPED by the operator"), rows
                assert rows[2].startswith("stopped (signal): SIGINT received"), rows
                # a long line (a refusal's remedy) wraps onto the fourth row, never cut early
                long = "config error: " + "a reason with its remedy " * 3 + "(the end)"
                app.runner.lines.append("stopped (limit): " + long)
                await pilot.pause(0.5)
                rows = screen_lines(app)[status.region.y : status.region.bottom]
                assert rows[2].startswith("stopped (limit): config error:"), rows
                assert rows[3].rstrip().endswith("(the end)"), rows
                app.screen.action_stop()  # no run in progress: said so
                await pilot.pause(0.2)
                assert any("no run in progress" in n.message for n in app._notifications)
        finally:
            app.shutdown()

    asyncio.run(main())


# -- plots ---------------------------------------------------------------------------------------
def test_plots_have_a_labelled_time_axis_and_plain_tick_numbers():
    from rig.tui.plot import tick_label

    t = [0.004 * i for i in range(6250)]  # 25 s at 250 Hz
    lines = render_plot(
        [Series("F1", t, [-3.0 + (1e-10 if x < 1 else -4e-10) for x in t])],
        40,
        7,
        title="F1 [N]",
        x_label="t [s]",
    ).plain.splitlines()
    assert len(lines) == 7
    axis = lines[-1]
    assert axis.startswith("  t [s]└0")
    assert axis.replace("─", " ").replace("└", " ").split()[2:] == ["0", "10", "20"]
    ticks = [ln[:7].strip() for ln in lines[1:-1] if ln[7] == "┤"]
    assert "-3.0" in ticks and all("e" not in v for v in ticks), ticks
    # a signal at zero with rounding noise: labelled 0 (it used to read -4e-10)
    zero = render_plot([Series("tau", t, [4e-10 * (-1) ** i for i in range(len(t))])], 40, 7)
    ticks = [ln[:7].strip() for ln in zero.plain.splitlines()[1:-1] if ln[7] == "┤"]
    assert "0" in ticks and not any("e-" in v for v in ticks), ticks
    assert tick_label(-4e-10, 0.5) == "0" and tick_label(0.05, 0.05) == "0.05"
    assert tick_label(2.5e5, 5e4) == "2.5e5" and tick_label(10000, 2500) == "10000"


def test_run_screen_plots_show_time_ticks(tmp_path):
    """The Run screen's plots, fed telemetry, show t [s] with ticks at 80 x 24."""

    async def main() -> None:
        app = make_app(tmp_path)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("3")
                for i in range(500):
                    t = 0.01 * i
                    app.history.add(
                        {"t": t, "x": [0.01 * t, 0.0], "x_r": [0.01 * t, 0.0], "F1": 0.0,
                         "F_d": -3.0, "tau": [0.1, -0.1], "k_hat": 1e3, "state": "running"}
                    )  # fmt: skip
                await pilot.pause(0.5)
                plot = app.screen.query_one("#p_F")
                rows = screen_lines(app)[plot.region.y : plot.region.bottom]
                axis = rows[-1][plot.region.x : plot.region.right]
                assert axis.lstrip().startswith("t [s]└0"), rows
                assert {"0", "2", "4"} <= set(axis.replace("─", " ").replace("└", " ").split())
        finally:
            app.shutdown()

    asyncio.run(main())


# -- quitting during a run -----------------------------------------------------------------------
@pytest.mark.slow
def test_q_during_a_run_asks_again_before_it_stops_the_run(tmp_path):
    """A stray ``q`` mid-run quit the app and so ended the run (safely, 0 V) without a word. Now
    the first ``q`` only says how to quit; a second one within 3 s stops the run and quits."""

    async def main() -> None:
        app = make_app(tmp_path, run_rate=250.0, run_duration=300.0, run_mode="lockstep")
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("3", "g")
                assert await wait_for(pilot, lambda: app.runner.running, 30), app.run_message
                lines = app.runner.lines
                started = await wait_for(pilot, lambda: any("loop started" in x for x in lines), 60)
                assert started, list(lines)  # a run stopped before its loop starts keeps nothing
                await pilot.press("q")
                await pilot.pause(0.3)
                assert app.is_running and app.runner.running
                said = [n.message for n in app._notifications]
                assert any("q again within 3 s stops it (outputs 0 V)" in m for m in said), said
                await pilot.press("q")
                # stopped as the Stop key stops it, its report written, then the app ends
                assert await wait_for(pilot, lambda: not app.is_running, 60)
        finally:
            app.shutdown()
        assert not app.runner.running
        metrics = json.loads((app.runner.out_dir / "metrics.json").read_text())
        assert metrics["stop_reason"] == "signal" and metrics["outputs_zeroed"] is True
        assert metrics["stop_message"].startswith("SIGINT"), metrics["stop_message"]

    asyncio.run(main())


# -- a run that ended by itself ------------------------------------------------------------------
@pytest.mark.slow
def test_estop_after_the_run_ended_keeps_its_report(tmp_path):
    """A 1 s lockstep run on the sim rig ends by itself; while ``rig run`` makes its figures
    (metrics.json written, the figures next; held there by SIGSTOP so that the moment is
    certain), the operator presses E-STOP. The report is not killed: rig run exits 0 with the
    figures, and the status says ENDED, not E-STOPPED (the E-STOP used to SIGTERM rig run:
    "ENDED (exit -15)", no figures)."""

    async def main() -> None:
        app = make_app(tmp_path, run_rate=250.0, run_duration=1.0, run_mode="lockstep")
        stopped_pid = None
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("3", "g")
                assert await wait_for(pilot, lambda: app.runner.running, 30), app.run_message
                metrics = app.runner.out_dir / "metrics.json"
                assert await wait_for(
                    pilot, lambda: metrics.exists() or not app.runner.running, 90, 0.005
                ), list(app.runner.lines)
                assert app.runner.running, "rig run finished its report before the test saw it"
                stopped_pid = app.runner.proc.pid
                os.kill(stopped_pid, signal.SIGSTOP)  # rig run holds in its report step
                await pilot.press("e")
                await pilot.pause(0.3)
                os.kill(stopped_pid, signal.SIGCONT)
                stopped_pid = None
                assert await wait_for(pilot, lambda: not app.runner.running, 120)
                out = app.runner.out_dir
                assert app.runner.returncode == 0, list(app.runner.lines)
                assert json.loads(metrics.read_text())["stop_reason"] == "end"
                assert list(out.rglob("*.png")), sorted(p.name for p in out.iterdir())
                await pilot.pause(0.5)
                status = app.screen.query_one("#runstatus")
                first = screen_lines(app)[status.region.y]
                assert first.startswith("ENDED (exit 0)"), first
        finally:
            if stopped_pid is not None:
                os.kill(stopped_pid, signal.SIGCONT)
            app.shutdown()

    asyncio.run(main())


# -- the idle link ---------------------------------------------------------------------------------
def test_idle_link_never_arms_the_watchdog_sim(tmp_path):
    """Idle on the Connect screen (sim rig, lockstep): samples flow, no DA command is sent, the
    rig's watchdog stays IDLE (nothing to time out) and nothing is re-armed."""
    from virtual_hw.watchdog import WatchdogState

    async def main() -> None:
        app = make_app(tmp_path)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("c")
                assert await wait_for(pilot, lambda: (s := app.snapshot()) and s.seq > 20, 30)
                rig = app.worker.link.backend.rig
                seen = set()
                for _ in range(20):
                    seen.add(rig.watchdog.state)
                    await pilot.pause(0.05)
                assert seen == {WatchdogState.IDLE}
                assert rig.watchdog.trips == 0 and rig.da_out == (0.0, 0.0)
                snap = app.snapshot()
                assert snap.watchdog_rearms == 0 and snap.idle_rearms == 0
        finally:
            app.shutdown()

    asyncio.run(main())


def _hold_the_gil(seconds: float) -> None:
    """Stall this process as a full garbage collection does: every thread waits (usleep called
    through ctypes.PyDLL, which keeps the GIL)."""
    ctypes.PyDLL(None).usleep(int(seconds * 1e6))


@pytest.mark.realtime
def test_idle_link_survives_ui_stalls_without_watchdog_trips(tmp_path):
    """A real-time virtual rig process; idle on the Connect screen, the UI process stalls three
    times for 150 ms (three times the rig's 50 ms watchdog). Nothing trips, nothing is re-armed,
    the screen says no "re-armed" (the link used to feed the watchdog from this process, and
    each stall tripped it)."""

    async def main() -> None:
        app = make_app(tmp_path, RigConnection(backend="can", mode="realtime"))
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("c")
                assert await wait_for(
                    pilot, lambda: (s := app.snapshot()) and s.connected and s.seq > 20, 60
                ), app.link_state
                for _ in range(3):
                    _hold_the_gil(0.15)
                    await pilot.pause(0.3)
                await pilot.pause(0.5)
                snap = app.snapshot()
                assert snap.connected and snap.watchdog_rearms == 0 and snap.idle_rearms == 0
                text = "\n".join(screen_lines(app))
                assert "watchdog ok" in text and "re-armed" not in text, text
        finally:
            app.shutdown()
        log = (tmp_path / "virtual-hw.log").read_text()
        assert "TRIPPED" not in log, log

    asyncio.run(main())


def test_runs_started_here_pass_foxglove_through(tmp_path):
    """``rig tui --foxglove``: the runs it starts serve the live view (``rig run --foxglove``)."""
    form = {"experiment": None, "rate": 250.0, "duration": 1.0, "mode": "lockstep",
            "calibration": None, "sets": []}  # fmt: skip
    assert "--foxglove" not in make_app(tmp_path).run_args(**form)
    args = make_app(tmp_path, foxglove=True).run_args(**form)
    assert "--foxglove" in args and args[args.index("--duration") + 1] == "1"


def test_a_run_on_a_connected_rig_asks_for_the_timing_that_rig_reported(tmp_path):
    """``rig run --connect`` takes the rig's own timing; the TUI passes the one its link saw, so
    the run's run.mode (its config.toml, metrics) says what the run had. The Run screen's mode
    was ignored once connected (a run "lockstep" ran real time): another mode than the rig's
    is refused before anything starts, saying which the rig runs. The run names the rig the
    link reached (run.rig_id): over Zenoh its key, and a calibration file's rig."""
    from rig.tui.link import LiveSnapshot

    form = {"experiment": None, "rate": 250.0, "duration": 1.0, "mode": "lockstep",
            "calibration": None, "sets": []}  # fmt: skip
    conn = RigConnection(backend="can", connect=True, mode="realtime", rig_id="off-nominal")
    app = make_app(tmp_path, conn)
    args = app.run_args(**form)
    assert "--connect" in args and "--mode" not in args  # not connected yet: the rig decides
    assert args[args.index("--set") + 1] == "run.rig_id=off-nominal"
    app.current = conn
    app.snapshot = lambda: LiveSnapshot(connected=True, timing="lockstep")
    assert app.run_refusal("lockstep") is None
    args = app.run_args(**form)
    assert "--connect" in args and args[args.index("--mode") + 1] == "lockstep"
    refused = app.run_refusal("realtime")
    assert refused is not None and "the rig connected runs lockstep" in refused
    app.snapshot = lambda: LiveSnapshot(connected=False, error="BackendError: no rig")
    refused = app.run_refusal("lockstep")
    assert refused is not None and refused.startswith("not connected to the rig chosen")
    app.current = None  # disconnected (d): the run starts a virtual rig of its own
    assert app.run_refusal("realtime") is None


def test_a_run_on_an_operators_backend_runs_on_that_backend(tmp_path):
    """``rig tui --backend loopback_daq``: its runs started ``rig run`` with the default can
    backend and a virtual rig of its own (another rig than the one connected); now on the
    backend connected, without the virtual rig's settings (a seed), which rig run refuses."""
    form = {"experiment": None, "rate": 250.0, "duration": 1.0, "mode": "realtime",
            "calibration": None, "sets": []}  # fmt: skip
    args = make_app(tmp_path, RigConnection(backend="loopback_daq")).run_args(**form)
    assert args[args.index("--backend") + 1] == "loopback_daq"
    assert args[args.index("--mode") + 1] == "realtime"
    assert "--seed" not in args and "--transport" not in args


def test_runs_screen_keeps_each_metric_with_its_value(tmp_path):
    """The Runs screen's detail at 80 columns: a metric's name and its value on one row (the
    detail used to wrap between 'achieved_rate_hz' and '250')."""
    run = tmp_path / "runs" / "20260101-000000"
    run.mkdir(parents=True)
    metrics = {
        "stop_reason": "signal", "cycles": 2114, "force_mean_N": -2.793, "force_std_N": 0.3141,
        "force_peak_N": -4.79, "force_overshoot_pct": 18.65, "k_hat_final": 1000.0,
        "k_hat_settle_s": 0.0, "achieved_rate_hz": 246.7, "deadline_misses": 5,
        "lateness_p99_us": 132.1, "compute_p99_us": 674.1, "stop_message": "SIGTERM received",
        "calibration_hash": "sha256:" + "5" * 64,
    }  # fmt: skip
    (run / "metrics.json").write_text(json.dumps(metrics))

    async def main() -> None:
        app = make_app(tmp_path)
        try:
            async with app.run_test(size=SIZE) as pilot:
                await pilot.press("4")
                detail = app.screen.query_one("#detail")
                assert await wait_for(pilot, lambda: "force_mean_N" in str(detail.render()), 5)
                await pilot.pause(0.2)
                rows = screen_lines(app)[detail.region.y : detail.region.bottom]
                text = "\n".join(rows)
                for k in ("force_overshoot_pct 18.65", "achieved_rate_hz 246.7",
                          "compute_p99_us 674.1", "deadline_misses 5"):  # fmt: skip
                    assert k in text, rows
                assert all(len(r.rstrip()) <= SIZE[0] for r in rows)
        finally:
            app.shutdown()

    asyncio.run(main())


def test_quitting_during_a_run_stops_its_loop_once(tmp_path):
    """Quitting the TUI mid-run (``RunController.kill``) sent SIGTERM to the loop and to rig
    run at once, which forwards its own: the loop logged "SIGTERM received again: stopping
    now". Now the loop alone is signalled, and rig run ends the run as after any stop."""
    import time

    from rig.tui.runs import RunController

    runner = RunController()
    out = tmp_path / "run"
    runner.start(["--backend", "sim", "--mode", "lockstep", "--duration", "300", "--no-figures",
                  "--no-telemetry", "-q"], out)  # fmt: skip
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and runner.running:
            if any(ln.startswith("loop started") for ln in list(runner.lines)):
                break
            time.sleep(0.1)
        assert runner.loop_alive(), list(runner.lines)
        time.sleep(0.5)
        runner.kill(timeout_s=30)
        assert runner.returncode is not None
    finally:
        if runner.running:
            os.killpg(runner.proc.pid, signal.SIGKILL)
            runner.wait(10)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stop_reason"] == "signal" and metrics["outputs_zeroed"] is True
    assert "again" not in metrics["stop_message"], metrics["stop_message"]


def test_tui_options_a_connected_or_operators_rig_takes_are_not_refused():
    """``rig tui --connect ...`` was refused before it opened ("--seed is for a virtual rig"):
    the seed it never asked for was its own default. Not given, no seed is passed on."""
    import subprocess
    import sys

    for args in (["--connect", "--can-channel", "239.1.1.1", "--can-port", "40000"],
                 ["--backend", "loopback_daq"]):  # fmt: skip
        r = subprocess.run([sys.executable, "-m", "rig.cli", "tui", *args], capture_output=True,
                           text=True, timeout=60, stdin=subprocess.DEVNULL)  # fmt: skip
        # past the refusals, to the check that it is run in a terminal
        assert r.stderr.strip() == "rig tui needs a terminal (its stdin and stdout are not one)"


@pytest.mark.parametrize(
    ("message", "label"),
    [
        ("SIGINT received", "signal SIGINT (Stop)"),
        ("SIGTERM received", "signal SIGTERM (E-STOP/kill)"),
        ("SIGHUP received", "signal"),
    ],
)
def test_the_runs_list_tells_a_stop_from_an_e_stop(message, label):
    """A run stopped with Stop and one stopped with E-STOP both read "signal" in the Runs list;
    each now says its signal and what sends it."""
    from rig.tui.runs import stop_label

    assert stop_label({"stop_reason": "signal", "stop_message": message}) == label
    assert stop_label({"stop_reason": "limit", "stop_message": "|F1| > 40 N"}) == "limit"
