"""Calibrate screen: the wizard of each procedure, the live value, points, fit and residuals."""

from __future__ import annotations

from typing import Any, ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Header, Input, OptionList, Static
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
from rig.tui.screens.common import SIGNAL_TITLES, RigFooter, RigScreen


class CalibrateScreen(RigScreen):
    """A wizard per signal: prompt, live value, captured points, fit plot, residuals, accept."""

    AUTO_FOCUS = "#signals"

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("enter", "go", "Calibrate", tooltip="calibrate the signal",
                priority=True),
        Binding("enter", "capture", "Done", tooltip="step done: measure (manual)",
                priority=True),
        Binding("a", "accept", "Accept", tooltip="accept the fit"),
        Binding("r", "redo", "Redo", tooltip="redo the procedure"),
        Binding("x", "cancel", "Cancel", tooltip="cancel (discard the result)"),
        Binding("A", "all", "All", tooltip="every procedure in order"),
        Binding("b", "toggle_bench", "Bench", tooltip="bench assist on/off"),
        Binding("s", "save", "Save", tooltip="save the calibration file"),
    ]  # fmt: skip
    #: the actions each wizard state offers (others are hidden from the footer and do nothing)
    STATE_ACTIONS: ClassVar[dict[str, set[str]]] = {
        "idle": {"go", "all", "toggle_bench", "save"},
        "running": {"cancel"},
        "prepare": {"capture", "cancel"},
        "review": {"accept", "redo", "cancel"},
    }
    DEFAULT_CSS = """
    CalibrateScreen #signals { width: 18; height: 1fr; }
    CalibrateScreen #wizard { width: 1fr; }
    CalibrateScreen #title { height: 1; text-wrap: nowrap; text-overflow: ellipsis; }
    CalibrateScreen #prompt { height: 3; }
    CalibrateScreen #live { height: 1; text-wrap: nowrap; text-overflow: ellipsis; }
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
                yield Plot("fit", id="fit", x_label="[V]")
                yield Static("", id="result")
        yield RigFooter()

    def on_mount(self) -> None:
        self.set_interval(0.2, self.refresh_live)
        self._update_texts()

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """The wizard's keys that apply in its state (:data:`STATE_ACTIONS`); Save is shown
        greyed out until a result has been accepted."""
        own = set().union(*self.STATE_ACTIONS.values())
        if action not in own:
            return super().check_action(action, parameters)
        if action not in self.STATE_ACTIONS.get(self.state, set()):
            return False
        if action == "save" and not self.rig.results:
            return None
        return True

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
        self.refresh_bindings()  # the footer shows the keys of the wizard's state
        app = self.rig
        title = self.query_one("#title", Static)
        prompt = self.query_one("#prompt", Static)
        sig = self.active or self.selected_signal()
        mode = "bench (virtual rig)" if app.bench_assist else "manual (a person)"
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
            txt = Text("a: accept  r: redo  x: cancel (discard it)", style="bold")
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
        """Enter while idle: calibrate the highlighted signal."""
        if isinstance(self.focused, Input) or self.state != "idle":
            return
        self.start(self.selected_signal())

    def action_capture(self) -> None:
        """Enter at a manual step: the person has set the rig up; measure."""
        if self.state == "prepare" and self.operator is not None:
            self.state = "running"
            self.operator.answer(None)
            self._update_texts()

    def action_all(self) -> None:
        """Every procedure in order (AD zero, pots, tachos, gauge, motors)."""
        if self.state == "idle":
            self.start(None)

    def start(self, signal: str | None) -> None:
        app = self.rig
        if app.runner.running:
            self.messages.append("a run drives the rig: calibrate once it has ended")
            self._update_texts()
            return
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
