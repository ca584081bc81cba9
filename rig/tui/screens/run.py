"""Run screen: the experiment's options, start/stop/E-STOP, live plots from the telemetry."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Footer, Header, Input, Select, Static

from rig.tui.plot import Plot, Series
from rig.tui.screens.common import RigScreen, fmt

if TYPE_CHECKING:
    pass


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
            f"t {fmt(last.get('t'), '.2f')} s | {fmt(last.get('rate_hz'), '.0f')} Hz | misses "
            f"{last.get('misses', '-')} | faults {last.get('faults', '-')} | F1 "
            f"{fmt(last.get('F1'), '+.2f')} N | k_hat {fmt(last.get('k_hat'), '.3g')} | {state}"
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
