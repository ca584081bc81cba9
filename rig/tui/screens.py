"""The four screens of ``rig tui``: Connect, Calibrate, Run, Runs (keyboard first, 80 x 24).

Every screen reads the rig through the app's :class:`rig.tui.link.RigWorker` snapshot (polled on
a timer) or the run's telemetry (drained on a timer); no handler waits for the rig or a process.
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import DataTable, Footer, Header, Input, OptionList, Select, Static
from textual.widgets.option_list import Option

from calibration.errors import CalibrationAbortedError
from calibration.procedures import (
    AD_CHANNELS,
    CALIBRATED_SIGNALS,
    GAIN_UNIT,
    NOMINAL,
    OFFSET_UNIT,
    PHYS_UNIT,
    Point,
    SignalResult,
    Step,
    calibrate,
    default_procedures,
)
from rig.tui.plot import Plot, Series

if TYPE_CHECKING:
    from rig.tui.app import RigTui

SIGNAL_TITLES = {
    "q1": "q1 pot",
    "q2": "q2 pot",
    "q1_dot": "q1 tacho",
    "q2_dot": "q2 tacho",
    "F1": "F1 gauge",
    "tau1": "tau1 motor",
    "tau2": "tau2 motor",
}


def _f(v: Any, fmt: str = "+.4f", none: str = "-") -> str:
    if v is None:
        return none
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return none if not math.isfinite(x) else format(x, fmt)


class RigScreen(Screen):
    """Common chrome: header, footer, the app."""

    @property
    def rig(self) -> RigTui:
        return self.app  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# Connect
# ---------------------------------------------------------------------------------------------


class ConnectScreen(RigScreen):
    """Choose backend and carrier; rig status, liveliness, fault flags, live values."""

    AUTO_FOCUS = ""  # no text field grabs the single-key bindings

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("c", "connect", "Connect"),
        Binding("d", "disconnect", "Disconnect"),
        Binding("tab", "app.focus_next", "Edit", show=False),
    ]
    DEFAULT_CSS = """
    ConnectScreen #form { height: 2; }
    ConnectScreen #form Horizontal { height: 1; }
    ConnectScreen Select { width: 1fr; }
    ConnectScreen Input { width: 1fr; }
    ConnectScreen #status { height: 3; }
    ConnectScreen #channels { height: 10; }
    ConnectScreen #flags { height: 4; }
    """

    def compose(self) -> ComposeResult:
        app = self.rig
        c = app.conn_defaults
        yield Header(show_clock=False)
        with Vertical(id="form"):
            with Horizontal():
                yield Select(
                    [("can", "can"), ("sim", "sim")],
                    value=c.backend if c.backend in ("can", "sim") else "can",
                    allow_blank=False,
                    compact=True,
                    id="backend",
                )
                yield Select(
                    [("udp_multicast", "udp_multicast"), ("zenoh", "zenoh")],
                    value="zenoh" if c.transport == "zenoh" else "udp_multicast",
                    allow_blank=False,
                    compact=True,
                    id="transport",
                )
                yield Select(
                    [("start virtual rig", "start"), ("connect to rig", "connect")],
                    value="connect" if c.connect else "start",
                    allow_blank=False,
                    compact=True,
                    id="who",
                )
                yield Select(
                    [("realtime", "realtime"), ("lockstep", "lockstep")],
                    value=c.mode,
                    allow_blank=False,
                    compact=True,
                    id="mode",
                )
            with Horizontal():
                yield Input(c.can_channel or "", placeholder="channel", compact=True, id="channel")
                yield Input(str(c.can_port or ""), placeholder="port", compact=True, id="port")
                yield Input(c.endpoint or "", placeholder="zenoh endpoint", compact=True, id="ep")
                yield Input(str(c.seed), placeholder="seed", compact=True, id="seed")
                yield Input(
                    c.virtual_config or "", placeholder="virtual rig TOML", compact=True, id="vcfg"
                )
        yield Static("not connected - press c to connect", id="status")
        table = DataTable(id="channels", cursor_type="none", zebra_stripes=True)
        yield table
        yield Static("", id="flags")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        t = self.query_one("#channels", DataTable)
        t.add_column("signal", key="signal", width=8)
        t.add_column("ch", key="ch", width=4)
        t.add_column("raw V", key="volts", width=9)
        t.add_column("physical", key="phys", width=11)
        t.add_column("unit", key="unit", width=6)
        t.add_column("scaling (gain, offset)", key="scale")
        for name, ch in AD_CHANNELS.items():
            t.add_row(name, f"AD{ch}", "-", "-", PHYS_UNIT[name], "", key=name)
        t.add_row("tau1", "DA0", "-", "-", "N m", "", key="tau1")
        t.add_row("tau2", "DA1", "-", "-", "N m", "", key="tau2")
        self.set_interval(0.2, self.refresh_live)

    def form(self) -> dict[str, Any]:
        def val(id_: str) -> str:
            return self.query_one(f"#{id_}", Input).value.strip()

        def sel(id_: str) -> str:
            return str(self.query_one(f"#{id_}", Select).value)

        port = val("port")
        seed = val("seed")
        return {
            "backend": sel("backend"),
            "transport": "zenoh" if sel("transport") == "zenoh" else "can",
            "connect": sel("who") == "connect",
            "mode": sel("mode"),
            "can_channel": val("channel") or None,
            "can_port": int(port) if port.isdigit() else None,
            "endpoint": val("ep") or None,
            "seed": int(seed) if seed.lstrip("-").isdigit() else 1,
            "virtual_config": val("vcfg") or None,
        }

    def action_connect(self) -> None:
        self.rig.connect_rig(**self.form())

    def action_disconnect(self) -> None:
        self.rig.disconnect_rig()

    def refresh_live(self) -> None:
        app = self.rig
        snap = app.snapshot()
        status = self.query_one("#status", Static)
        flags = self.query_one("#flags", Static)
        t = self.query_one("#channels", DataTable)
        ctx = app.ctx
        for name in [*AD_CHANNELS, "tau1", "tau2"]:
            g, o = ctx.gains[name], ctx.offsets[name]
            mark = "*" if name in ctx.calibrated or name in ctx.base else " "
            t.update_cell(name, "scale", f"{mark}{g:.5g} {GAIN_UNIT[name]}, {o:+.4g}")
        if snap is None or not snap.connected:
            err = snap.error if snap is not None else None
            text = Text("not connected", style="bold yellow")
            if app.link_state:
                text = Text(app.link_state, style="bold cyan")
            if err:
                text.append(f"\n{err}", style="red")
            if app.vrig is not None:
                state = "running" if app.vrig.alive() else "exited"
                text.append(f"\nvirtual rig process: {state} ({app.vrig.conn.describe()})")
            status.update(text)
            flags.update(self._found_text())
            return
        text = Text()
        text.append("connected ", style="bold green")
        text.append(snap.description)
        if app.last_found:
            text.append("\n" + app.last_found, style="cyan")
        if snap.job:
            text.append(f"\nbusy: {snap.job}", style="cyan")
        if snap.error:
            text.append(f"\n{snap.error}", style="red")
        status.update(text)
        if snap.volts is not None:
            for name, ch in AD_CHANNELS.items():
                t.update_cell(name, "volts", f"{snap.volts[ch]:+.4f}")
                t.update_cell(name, "phys", f"{snap.physical.get(name, float('nan')):+.4f}")
            for i, name in enumerate(("tau1", "tau2")):
                v = snap.da[i]
                t.update_cell(name, "volts", f"{v:+.4f}")
                g, o = ctx.gains[name], ctx.offsets[name]
                t.update_cell(name, "phys", f"{(-v - o) / g:+.4f}")
        st = snap.status
        ft = Text()

        def flag(label: str, bad: bool, warn: bool = False) -> None:
            style = "bold white on red" if bad else ("black on yellow" if warn else "green")
            ft.append(f" {label} ", style=style)
            ft.append(" ")

        if st is not None:
            wd = "TRIPPED" if st.watchdog_tripped else "ok"
            if snap.watchdog_rearms and not st.watchdog_tripped:
                wd += f" (re-armed x{snap.watchdog_rearms} at 0 V)"
            flag("watchdog " + wd, st.watchdog_tripped, bool(snap.watchdog_rearms))
            flag("sensor " + ("FAULT" if st.sensor_fault else "ok"), st.sensor_fault)
            flag("amplifier " + ("FAULT" if st.amplifier_fault else "ok"), st.amplifier_fault)
            flag("bench" if st.bench_mode else "no bench", False, st.bench_mode)
            flag("lockstep" if st.lockstep else "realtime", False)
            if getattr(st, "fault_injected", False):
                flag("fault injected", False, True)
        age = snap.age_s
        alive = age is not None and age < 1.0
        ft.append("\n")
        ft.append("alive" if alive else "NO SAMPLES", style="green" if alive else "bold red")
        ft.append(f" | last sample {_f(None if age is None else age * 1e3, '.0f')} ms")
        ft.append(f" | {snap.rate_hz:.0f} samples/s | seq {snap.seq} | t {snap.hw_time_s:.2f} s")
        if st is not None:
            ft.append(f" | rig rx errors {st.rx_errors}")
        if snap.peers is not None:
            ft.append(f" | zenoh peers: {', '.join(snap.peers) or 'none'}")
        elif snap.heartbeat_age_s is not None:
            ft.append(f" | heartbeat {snap.heartbeat_age_s * 1e3:.0f} ms ago")
        if snap.rig_da is not None:
            ft.append(f"\nrig DA outputs {snap.rig_da[0]:+.3f} V {snap.rig_da[1]:+.3f} V")
        flags.update(ft)

    def _found_text(self) -> Text:
        found = self.rig.last_found
        if not found:
            return Text("")
        return Text(found, style="cyan")


# ---------------------------------------------------------------------------------------------
# Calibrate
# ---------------------------------------------------------------------------------------------


class CalibrateScreen(RigScreen):
    """A wizard per signal: prompt, live value, captured points, fit plot, residuals, accept."""

    AUTO_FOCUS = "#signals"

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("enter", "go", "Go/Capture", priority=True),
        Binding("a", "accept", "Accept"),
        Binding("r", "redo", "Redo"),
        Binding("x", "cancel", "Cancel"),
        Binding("A", "all", "All"),
        Binding("b", "toggle_bench", "Bench"),
        Binding("s", "save", "Save"),
    ]
    DEFAULT_CSS = """
    CalibrateScreen #signals { width: 18; height: 1fr; }
    CalibrateScreen #wizard { width: 1fr; }
    CalibrateScreen #title { height: 1; }
    CalibrateScreen #prompt { height: 3; }
    CalibrateScreen #live { height: 1; }
    CalibrateScreen #fit { height: 1fr; min-height: 5; }
    CalibrateScreen #result { height: 5; }
    """

    def __init__(self) -> None:
        super().__init__()
        self.operator: Any = None
        self.active: str | None = None
        self.state = "idle"  # idle | running | prepare | review
        self.points: list[Point] = []
        self.result: SignalResult | None = None
        self.step_info = ""
        self.messages: list[str] = []

    def compose(self) -> ComposeResult:
        yield Header(show_clock=False)
        with Horizontal():
            yield OptionList(
                *[Option(self._label(s), id=s) for s in CALIBRATED_SIGNALS], id="signals"
            )
            with Vertical(id="wizard"):
                yield Static("", id="title")
                yield Static("", id="prompt")
                yield Static("", id="live")
                yield Plot("fit", id="fit")
                yield Static("", id="result")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        self.set_interval(0.2, self.refresh_live)
        self._update_texts()

    def _label(self, s: str) -> str:
        app = self.rig
        mark = "  "
        if s in app.results:
            mark = "✓ "
        elif s in app.rejected:
            mark = "✗ "
        elif s in app.ctx.base:
            mark = "f "
        return f"{mark}{SIGNAL_TITLES[s]}"

    def selected_signal(self) -> str:
        ol = self.query_one("#signals", OptionList)
        idx = ol.highlighted if ol.highlighted is not None else 0
        return CALIBRATED_SIGNALS[idx]

    def _refresh_list(self) -> None:
        ol = self.query_one("#signals", OptionList)
        for i, s in enumerate(CALIBRATED_SIGNALS):
            ol.replace_option_prompt_at_index(i, self._label(s))

    # -- worker callbacks (called in the UI thread through call_from_thread) ----------------
    def on_prompt(self, kind: str, payload: Any) -> None:
        if kind in ("prepare", "step"):
            index, step = payload
            self._show_step(index, step, waiting=kind == "prepare")
        elif kind == "review":
            self.result = payload
            self.state = "review"
            self._show_result()
        elif kind == "notify":
            self.messages.append(str(payload))
            self.messages = self.messages[-3:]
        self._update_texts()

    def on_point(self, p: Point, k: int, n: int) -> None:
        if p.step.signal not in CALIBRATED_SIGNALS:  # the AD zero procedure: no fit of its own
            self.step_info = "AD channel offsets measured"
            self._update_texts()
            return
        if p.step.signal != self.active:
            self.active = p.step.signal  # "all": the next procedure began
            self.points = []
            self.result = None
            self.query_one("#result", Static).update("")
        self.points.append(p)
        self.step_info = f"step {k + 1}/{n}, {len(self.points)} points"
        self._plot_points()
        self._update_texts()

    def on_done(self, error: str | None) -> None:
        self.state = "idle"
        self.operator = None
        if error:
            self.messages.append(error)
        self._refresh_list()
        self._update_texts()

    # -- display -----------------------------------------------------------------------------
    def _show_step(self, index: int, step: Step, waiting: bool) -> None:
        self.state = "prepare" if waiting else "running"
        self._step = step
        self._step_index = index
        self._waiting = waiting

    def _update_texts(self) -> None:
        app = self.rig
        title = self.query_one("#title", Static)
        prompt = self.query_one("#prompt", Static)
        sig = self.active or self.selected_signal()
        mode = "scripted bench (virtual rig)" if app.bench_assist else "manual (a person)"
        title.update(
            Text.assemble(
                (f"{SIGNAL_TITLES[sig]}", "bold"),
                f"  [{self.state}]  {self.step_info}  ",
                (f"operator: {mode}", "dim"),
            )
        )
        if self.state == "idle":
            txt = Text(
                "Enter: calibrate the highlighted signal; b: bench assist on/off; s: save the "
                f"accepted results to {app.cal_out}",
                style="dim",
            )
            if self.messages:
                txt.append("\n" + self.messages[-1], style="yellow")
        elif self.state == "review":
            txt = Text("a: accept  r: redo  x: discard", style="bold")
        else:
            step = getattr(self, "_step", None)
            txt = Text(step.prompt if step is not None else "")
            if self.state == "prepare":
                txt.append("\nEnter when done", style="bold cyan")
        prompt.update(txt)

    def refresh_live(self) -> None:
        snap = self.rig.snapshot()
        live = self.query_one("#live", Static)
        sig = self.active or self.selected_signal()
        if snap is None or not snap.connected or snap.volts is None:
            live.update(Text("no rig connected (Connect screen, key 1)", style="yellow"))
            return
        if sig in AD_CHANNELS:
            ch = AD_CHANNELS[sig]
            live.update(
                Text.assemble(
                    ("live ", "dim"),
                    (
                        f"{sig} = {snap.physical.get(sig, float('nan')):+.4f} {PHYS_UNIT[sig]}",
                        "bold",
                    ),
                    f"  ({snap.volts[ch]:+.4f} V)  F1 {snap.physical.get('F1', 0):+.3f} N",
                )
            )
        else:
            i = 0 if sig == "tau1" else 1
            live.update(
                Text.assemble(
                    ("live ", "dim"),
                    (f"DA{i} = {snap.da[i]:+.3f} V", "bold"),
                    f"  F1 {snap.physical.get('F1', 0):+.3f} N  q1 {snap.physical['q1']:+.3f}"
                    f"  q2 {snap.physical['q2']:+.3f} rad",
                )
            )

    def _plot_points(self) -> None:
        plot = self.query_one("#fit", Plot)
        pts = [p for p in self.points if p.step.record]
        series = []
        if any(p.series for p in pts):
            xs = [x for p in pts for x, _ in p.series]
            ys = [y for p in pts for _, y in p.series]
        else:
            xs = [p.x for p in pts]
            ys = [p.y for p in pts]
        r = self.result
        if r is not None and r.fit.x:
            x0, x1 = min(r.fit.x), max(r.fit.x)
            series.append(
                Series(
                    "fit",
                    [x0, x1],
                    [r.fit.gain * x0 + r.fit.offset, r.fit.gain * x1 + r.fit.offset],
                    "green",
                )
            )
        series.append(Series(f"{len(xs)} points", xs, ys, "yellow", points=True))
        sig = self.active or ""
        xr = f" x {min(xs):+.3g}..{max(xs):+.3g} V" if xs else ""
        ylab = PHYS_UNIT.get(sig, "") if sig else ""
        plot.title_text = f"{sig} [{ylab}] vs reading{xr}"
        plot.set_series(series)

    def _show_result(self) -> None:
        r = self.result
        box = self.query_one("#result", Static)
        if r is None:
            box.update("")
            return
        self._plot_points()
        ng = NOMINAL[r.signal][0]
        res = " ".join(f"{e:+.1e}" for e in r.fit.residuals[:6])
        txt = Text()
        txt.append(
            f"gain {r.gain:.6g} {GAIN_UNIT[r.signal]} ({100 * (r.gain / ng - 1):+.2f} % vs nom.) "
            f"+-{100 * r.gain_rel_stderr:.2f} %  offset {r.offset:+.5f} {OFFSET_UNIT[r.signal]}\n"
        )
        txt.append(f"residuals [{r.phys_unit}]: {res}  rms {r.residual:.3g}\n")
        if r.ok:
            txt.append("within tolerance", style="bold green")
        else:
            txt.append("REJECTED: " + "; ".join(r.verdict.reasons), style="bold red")
        box.update(txt)

    # -- actions -------------------------------------------------------------------------------
    def action_go(self) -> None:
        if isinstance(self.focused, Input):
            return
        if self.state == "prepare" and self.operator is not None:
            self.state = "running"
            self.operator.answer(None)
            self._update_texts()
            return
        if self.state != "idle":
            return
        self.start(self.selected_signal())

    def action_all(self) -> None:
        """Every procedure in order (AD zero, pots, tachos, gauge, motors)."""
        if self.state == "idle":
            self.start(None)

    def start(self, signal: str | None) -> None:
        app = self.rig
        if app.worker is None or not app.snapshot().connected:
            self.messages.append("connect to a rig first (key 1, then c)")
            self._update_texts()
            return
        from calibration.prompts import QueueOperator

        self.points = []
        self.result = None
        self.step_info = ""
        self.query_one("#result", Static).update("")
        self._plot_points()
        self.state = "running"
        wanted = [signal] if signal else None
        procs = default_procedures(wanted, overrides=app.procedure_overrides)
        procs = [p for p in procs if p.signal != "zero" or app.ctx.zero is None or not signal]
        signal = signal or "all"
        self.active = procs[0].signal if procs[0].signal in CALIBRATED_SIGNALS else procs[1].signal
        worker = app.worker

        def cb(kind: str, payload: Any) -> None:
            app.call_from_thread(self.on_prompt, kind, payload)

        assist = worker.link.backend if (app.bench_assist and worker.link) else None
        op = QueueOperator(cb, assist=assist, auto_prepare=app.bench_assist)
        self.operator = op

        def job(sampler) -> None:
            worker.cancel_job = op.cancel
            error = None
            try:
                calibrate(
                    procs,
                    sampler,
                    op,
                    app.ctx,
                    on_result=lambda r: app.call_from_thread(app.record_result, r),
                    on_point=lambda p, k, n: app.call_from_thread(self.on_point, p, k, n),
                )
            except CalibrationAbortedError as exc:
                error = f"{signal}: {exc}"
            except Exception as exc:
                error = f"{signal}: {type(exc).__name__}: {exc}"
            app.call_from_thread(self.on_done, error)

        worker.submit(f"calibrating {signal}", job)
        self._update_texts()

    def action_accept(self) -> None:
        if self.state == "review" and self.operator is not None:
            self.state = "running"
            self.operator.answer("accept")
            self._update_texts()

    def action_redo(self) -> None:
        if self.state == "review" and self.operator is not None:
            self.points = []
            self.result = None
            self.state = "running"
            self.operator.answer("redo")
            self._update_texts()

    def action_cancel(self) -> None:
        if self.operator is not None:
            self.operator.cancel()

    def action_toggle_bench(self) -> None:
        self.rig.bench_assist = not self.rig.bench_assist
        self._update_texts()

    def action_save(self) -> None:
        self.rig.save_calibration()
        self._update_texts()


# ---------------------------------------------------------------------------------------------
# Run
# ---------------------------------------------------------------------------------------------


class RunScreen(RigScreen):
    """Start/stop/e-stop a run (``rig run`` in its own process) and watch its telemetry."""

    AUTO_FOCUS = ""  # no text field grabs the single-key bindings

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("g", "start", "Start"),
        Binding("s", "stop", "Stop"),
    ]
    DEFAULT_CSS = """
    RunScreen #runform { height: 1; }
    RunScreen #runform Input { width: 1fr; }
    RunScreen #runform Select { width: 14; }
    RunScreen #runstatus { height: 2; }
    RunScreen #plots { height: 1fr; }
    RunScreen #plots Vertical { width: 1fr; }
    RunScreen Plot { height: 1fr; min-height: 4; }
    """

    def compose(self) -> ComposeResult:
        app = self.rig
        yield Header(show_clock=False)
        with Horizontal(id="runform"):
            yield Input(app.experiment or "", placeholder="experiment TOML", compact=True, id="exp")
            yield Input(f"{app.run_rate:g}", placeholder="Hz", compact=True, id="rate")
            yield Input(f"{app.run_duration:g}", placeholder="s", compact=True, id="dur")
            yield Select(
                [("realtime", "realtime"), ("lockstep", "lockstep")],
                value=app.run_mode,
                allow_blank=False,
                compact=True,
                id="rmode",
            )
            yield Input("", placeholder="calibration TOML", compact=True, id="cal")
            yield Input("", placeholder="--set k=v ...", compact=True, id="sets")
        yield Static("", id="runstatus")
        with Horizontal(id="plots"):
            with Vertical():
                yield Plot("x1 [m]", id="p_x1")
                yield Plot("F1 [N]", id="p_F")
                yield Plot("k_hat [N/m]", id="p_k")
            with Vertical():
                yield Plot("x2 [m]", id="p_x2")
                yield Plot("tau [N m]", id="p_tau")
                yield Plot("path x1-x2", id="p_path")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        self.set_interval(0.2, self.refresh_plots)

    def on_screen_resume(self) -> None:
        cal = self.query_one("#cal", Input)
        if not cal.value and self.rig.last_calibration is not None:
            cal.value = str(self.rig.last_calibration)

    def form(self) -> dict[str, Any]:
        def val(id_: str) -> str:
            return self.query_one(f"#{id_}", Input).value.strip()

        def num(id_: str, default: float) -> float:
            try:
                return float(val(id_))
            except ValueError:
                return default

        return {
            "experiment": val("exp") or None,
            "rate": num("rate", 250.0),
            "duration": num("dur", 25.0),
            "mode": str(self.query_one("#rmode", Select).value),
            "calibration": val("cal") or None,
            "sets": val("sets").split(),
        }

    def action_start(self) -> None:
        self.rig.start_run(**self.form())

    def action_stop(self) -> None:
        self.rig.stop_run()

    def refresh_plots(self) -> None:
        app = self.rig
        app.pump_telemetry()
        h = app.history
        t = list(h.t)
        last = h.last
        st = self.query_one("#runstatus", Static)
        runner = app.runner
        state = last.get("state", "-") if last else "-"
        if runner.running and state == "stopped":
            head = Text("STOPPED, writing the run directory ", style="bold yellow")
        elif runner.running:
            head = Text("RUNNING ", style="bold green")
        elif runner.proc is not None:
            rc = runner.returncode
            reason = str(last.get("reason") or "") if last else ""
            by_estop = runner.estopped and (not reason or "signal" in reason)
            head = Text(
                "E-STOPPED " if by_estop else f"ENDED (exit {rc}) ",
                style="bold red" if by_estop or rc else "bold",
            )
        else:
            head = Text("idle (g: start) ", style="dim")
        head.append(
            f"t {_f(last.get('t'), '.2f')} s | {_f(last.get('rate_hz'), '.0f')} Hz | misses "
            f"{last.get('misses', '-')} | faults {last.get('faults', '-')} | F1 "
            f"{_f(last.get('F1'), '+.2f')} N | k_hat {_f(last.get('k_hat'), '.3g')} | {state}"
        )
        if last.get("reason"):
            head.append(f" ({last['reason']})")
        tail = runner.lines[-1] if runner.lines else (app.run_message or "")
        head.append("\n" + tail[:200], style="dim")
        st.update(head)
        if not t:
            return
        s = h.series
        self.query_one("#p_x1", Plot).set_series(
            [Series("x_r1", t, s("x_r1"), "cyan"), Series("x1", t, s("x1"), "yellow")]
        )
        self.query_one("#p_x2", Plot).set_series(
            [Series("x_r2", t, s("x_r2"), "cyan"), Series("x2", t, s("x2"), "yellow")]
        )
        self.query_one("#p_F", Plot).set_series(
            [Series("F_d", t, s("F_d"), "cyan"), Series("F1", t, s("F1"), "red")]
        )
        self.query_one("#p_tau", Plot).set_series(
            [Series("tau1", t, s("tau1"), "magenta"), Series("tau2", t, s("tau2"), "green")]
        )
        self.query_one("#p_k", Plot).set_series([Series("k_hat", t, s("k_hat"), "white")])
        self.query_one("#p_path", Plot).set_series(
            [
                Series("ref", s("x_r2"), s("x_r1"), "cyan"),
                Series("x", s("x2"), s("x1"), "yellow"),
            ]
        )


# ---------------------------------------------------------------------------------------------
# Runs
# ---------------------------------------------------------------------------------------------


class RunsScreen(RigScreen):
    """Past runs with their metrics and where their figures are."""

    AUTO_FOCUS = "#runs"

    BINDINGS: ClassVar[list[Binding]] = [Binding("r", "refresh", "Refresh")]
    DEFAULT_CSS = """
    RunsScreen #runs { height: 1fr; }
    RunsScreen #detail { height: 9; }
    """

    def compose(self) -> ComposeResult:
        yield Header(show_clock=False)
        yield DataTable(id="runs", cursor_type="row", zebra_stripes=True)
        yield Static("", id="detail")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        t = self.query_one("#runs", DataTable)
        t.add_column("run", key="run")
        t.add_column("stop", key="stop")
        t.add_column("cycles", key="cycles")
        t.add_column("F err N", key="ferr")
        t.add_column("track mm", key="track")
        t.add_column("k_hat", key="khat")
        t.add_column("cal", key="cal")
        self.action_refresh()

    def on_screen_resume(self) -> None:
        self.action_refresh()

    def action_refresh(self) -> None:
        from rig.tui.runs import list_runs

        t = self.query_one("#runs", DataTable)
        t.clear()
        self.infos = {}
        for info in list_runs(self.rig.runs_dir):
            m = info.metrics
            tr = m.get("tracking_rms_m")
            track = (
                "/".join(f"{1e3 * v:.2f}" for v in tr)
                if isinstance(tr, list) and all(isinstance(v, int | float) for v in tr)
                else "-"
            )
            key = str(info.path)
            self.infos[key] = info
            t.add_row(
                info.name,
                str(m.get("stop_reason", "-")),
                str(m.get("cycles", "-")),
                _f(m.get("force_mean_error_N"), "+.3f"),
                track,
                _f(m.get("k_hat_final"), ".3g"),
                "yes" if m.get("calibration_hash") else "nominal",
                key=key,
            )
        if not self.infos:
            self.query_one("#detail", Static).update(
                Text(f"no runs in {self.rig.runs_dir} yet (Run screen, key 3)", style="dim")
            )

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        info = self.infos.get(str(event.row_key.value)) if event.row_key else None
        if info is None:
            return
        m = info.metrics
        when = dt.datetime.fromtimestamp(info.mtime).strftime("%Y-%m-%d %H:%M:%S")
        txt = Text()
        txt.append(f"{info.path}  ({when})\n", style="bold")
        keys = (
            "force_mean_N", "force_std_N", "force_peak_N", "force_overshoot_pct",
            "k_hat_final", "k_hat_settle_s", "achieved_rate_hz", "deadline_misses",
            "lateness_p99_us", "compute_p99_us",
        )  # fmt: skip
        txt.append(
            "  ".join(f"{k} {_f(m.get(k), '.4g')}" for k in keys if k in m) + "\n", style="dim"
        )
        if m.get("stop_message"):
            txt.append(f"stop: {m['stop_message']}\n")
        if info.calibration:
            txt.append(f"calibration {info.calibration}\n")
        figs = info.figures
        if figs:
            txt.append("figures: " + ", ".join(str(p.relative_to(info.path)) for p in figs[:8]))
            txt.append(f"\n  in {figs[0].parent}", style="dim")
        else:
            txt.append("no figures", style="dim")
        self.query_one("#detail", Static).update(txt)


def default_runs_dir() -> Path:
    return Path("runs")
