"""Run screen: the experiment's options, start/stop/E-STOP, live plots from the telemetry."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any, ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Header, Input, Select, Static

from rig.tui.plot import Plot, Series
from rig.tui.screens.common import FIELD_CSS, RigFooter, RigScreen, field, fmt
from rig.tui.screens.forms import FormError, form_number


class RunScreen(RigScreen):
    """Start/stop/e-stop a run (``rig run`` in its own process) and watch its telemetry."""

    AUTO_FOCUS = ""  # no text field grabs the single-key bindings
    _taken_experiment = ""  # the experiment file whose [run] the fields last took

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("g", "start", "Start"),
        Binding("s", "stop", "Stop"),
    ]
    DEFAULT_CSS = (
        FIELD_CSS
        + """
    RunScreen #runform { height: 2; }
    RunScreen #runform > Horizontal { height: 1; }
    RunScreen #f_rate, RunScreen #f_dur { width: 19; }
    RunScreen #f_mode { width: 20; }
    RunScreen #runstatus { height: 4; text-wrap: nowrap; text-overflow: ellipsis; }
    RunScreen #plots { height: 1fr; }
    RunScreen #plots Vertical { width: 1fr; }
    RunScreen Plot { height: 1fr; min-height: 4; }
    """
    )

    def compose(self) -> ComposeResult:
        app = self.rig

        def text(value: str, hint: str, id_: str) -> Input:
            return Input(value, placeholder=hint, compact=True, id=id_)

        yield Header(show_clock=False)
        with Vertical(id="runform"):
            with Horizontal():
                yield field("experiment [TOML]", text(app.experiment or "", "Appendix D", "exp"))
                rate, length = f"{app.run_rate:g}", f"{app.run_duration:g}"
                yield field("rate [Hz]", text(rate, rate, "rate"), id="f_rate")  # empty: this
                yield field("length [s]", text(length, length, "dur"), id="f_dur")
            with Horizontal():
                yield field(
                    "mode",
                    Select(
                        [("realtime", "realtime"), ("lockstep", "lockstep")],
                        value=app.run_mode,
                        allow_blank=False,
                        compact=True,
                        id="rmode",
                    ),
                    id="f_mode",
                )
                yield field("calibration [TOML]", text("", "nominal", "cal"))
                yield field("--set", text("", "key=value ...", "sets"))
        yield Static("", id="runstatus")
        with Horizontal(id="plots"):
            with Vertical():
                yield Plot("x1 [m]", id="p_x1", x_label="t [s]")
                yield Plot("F1 [N]", id="p_F", x_label="t [s]")
                yield Plot("k_hat [N/m]", id="p_k", x_label="t [s]")
            with Vertical():
                yield Plot("x2 [m]", id="p_x2", x_label="t [s]")
                yield Plot("tau [N m]", id="p_tau", x_label="t [s]")
                yield Plot("path x1 [m] vs", id="p_path", x_label="x2 [m]")
        yield RigFooter()

    def on_mount(self) -> None:
        self.set_interval(0.2, self.refresh_plots)

    def on_screen_resume(self) -> None:
        cal = self.query_one("#cal", Input)
        if not cal.value and self.rig.last_calibration is not None:
            cal.value = str(self.rig.last_calibration)
        snap = self.rig.snapshot()
        if snap is not None and snap.connected and snap.timing in ("realtime", "lockstep"):
            self.query_one("#rmode", Select).value = snap.timing  # the connected rig's timing

    def on_input_submitted(self, event: Input.Submitted) -> None:
        if event.input.id == "exp":
            self.take_experiment_run(event.value.strip())

    def on_descendant_blur(self, event: Any) -> None:
        if getattr(event.widget, "id", None) == "exp":
            self.take_experiment_run(event.widget.value.strip())

    def take_experiment_run(self, path: str) -> None:
        """An experiment file named in its field: the rate, length and mode fields take its
        ``[run]`` values, so that the form shows what will run (the fields are passed to
        ``rig run`` over the file's). A file that cannot be read changes nothing here; the run
        refuses it with the reason."""
        from rig.config import ConfigError, read_toml

        if not path or path == self._taken_experiment:
            return
        self._taken_experiment = path
        try:
            run = read_toml(Path(path)).get("run", {})
        except ConfigError:
            return
        taken = []
        for key, id_ in (("rate_hz", "rate"), ("duration_s", "dur")):
            if isinstance(run.get(key), int | float) and not isinstance(run[key], bool):
                self.query_one(f"#{id_}", Input).value = f"{run[key]:g}"
                taken.append(key)
        if run.get("mode") in ("realtime", "lockstep"):
            self.query_one("#rmode", Select).value = run["mode"]
            taken.append("mode")
        if taken:
            self.notify(f"from {path}: {', '.join(taken)} (the fields below it are what runs)")

    def form(self) -> dict[str, Any]:
        """The run's options from the fields (an empty number: ``rig tui``'s --rate/--duration);
        a field that is not a number is :class:`FormError`."""

        def val(id_: str) -> str:
            return self.query_one(f"#{id_}", Input).value.strip()

        app = self.rig
        return {
            "experiment": val("exp") or None,
            "rate": form_number(val("rate"), "rate [Hz]", app.run_rate),
            "duration": form_number(val("dur"), "length [s]", app.run_duration),
            "mode": str(self.query_one("#rmode", Select).value),
            "calibration": val("cal") or None,
            "sets": val("sets").split(),
        }

    def action_start(self) -> None:
        try:
            form = self.form()
        except FormError as err:  # a run of the wrong length is worse than no run
            self.notify(f"not started: {err}", severity="error")
            return
        self.rig.start_run(**form)

    def action_stop(self) -> None:
        self.rig.stop_run()

    def status_text(self) -> Text:
        """The status line, three rows that never wrap: the run's state with its stop reason,
        the live numbers (SI units), the last line ``rig run`` printed (once it has ended: its
        line saying why it stopped)."""
        app = self.rig
        runner = app.runner
        last = app.history.last
        state = last.get("state", "-") if last else "-"
        reason = str(last.get("reason") or "") if last else ""
        why = f" ({reason})" if reason else ""
        if runner.running and state == "stopped":
            head = Text(f"STOPPED{why}, writing the report", style="bold yellow")
        elif runner.running:
            head = Text("RUNNING" + (" - E-STOP sent" if runner.estopped else ""), "bold green")
        elif runner.proc is not None:
            rc = runner.returncode
            by_estop = runner.estopped and (not reason or "signal" in reason)
            if by_estop and runner.estop_kind == "run" and not reason:
                why = " (before its loop started)"
            by_operator = runner.stopped and not by_estop and reason in ("", "signal")
            ended = f"ENDED (exit {rc})" + (f": {reason}" if reason else "")
            if by_operator:  # the Stop key: not a failure (rig run exits 1 on any stop)
                head = Text("STOPPED by the operator", style="bold yellow")
            else:
                head = Text(
                    f"E-STOPPED{why}" if by_estop else ended,
                    style="bold red" if by_estop or rc else "bold",
                )
        else:
            head = Text("idle - g starts a run", style="dim")
        if runner.out_dir is not None:
            head.append(f"  {runner.out_dir}", style="dim")
        lockstep = app.run_mode_started == "lockstep"  # cycles/s there is the wall clock's
        rate = "lockstep" if lockstep else f"{fmt(last.get('rate_hz'), '.0f')} Hz"
        nums = Text(
            f"t {fmt(last.get('t'), '.2f')} s | {rate} | misses "
            f"{last.get('misses', '-')} | faults {last.get('faults', '-')} | F1 "
            f"{fmt(last.get('F1'), '+.2f')} N | k_hat {fmt(last.get('k_hat'), '.3g')} N/m"
        )
        tail = runner.lines[-1] if runner.lines else (app.run_message or "")
        if runner.proc is not None and not runner.running:
            # ended: why it stopped, which rig run says before its report and clean-up lines
            # ("stopped (hw_fault): the rig is in bench (maintenance) mode; not running")
            stops = [ln for ln in runner.lines if ln.lstrip().startswith("stopped (")]
            tail = stops[-1] if stops else tail
            if app.run_message.startswith("run refused"):  # refused before it ran: no cycle
                head = Text(f"REFUSED (exit {runner.returncode}): nothing kept", style="bold red")
                tail = next((ln for ln in runner.lines if "error" in ln), tail)
        width = max(20, self.query_one("#runstatus", Static).size.width or 80)
        rows = textwrap.wrap(tail.strip(), width) or [""]
        if len(rows) > 2:  # a long reason or remedy (a config error): two rows, then "..."
            rows = [rows[0], textwrap.shorten(" ".join(rows[1:]), width, placeholder=" ...")]
        return Text("\n").join([head, nums, *(Text(r, style="dim") for r in rows)])

    def refresh_plots(self) -> None:
        app = self.rig
        app.pump_telemetry()
        h = app.history
        t = list(h.t)
        st = self.query_one("#runstatus", Static)
        st.update(self.status_text())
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
