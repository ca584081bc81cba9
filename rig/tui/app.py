"""``rig tui``: the terminal UI for calibration and runs (textual).

Screens (keys 1-4 or F1-F4; every key is in the footer; usable at 80 x 24):

1. **Connect** - backend (can | sim), carrier (udp_multicast | zenoh), start a virtual rig or
   connect to a running one; rig status, liveliness, fault flags, live raw volts and physical
   values of every channel.
2. **Calibrate** - a wizard per signal: the prompt, the live value, the captured points, the fit
   as a plot and its residuals, accept or redo, save (the driver layer's calibration file).
3. **Run** - experiment, rate, duration, mode, calibration; start (g), stop (s), **e-stop (e or
   ctrl+e, from any screen)**; live plots of x and x_r per axis, F1 and F_d, tau, k_hat and the
   path, and a status line (rate, misses, faults).
4. **Runs** - past runs with their metrics and where their figures are.

Process model (docs/design.md §3): the rig link lives in one thread worker that owns the backend
(:mod:`rig.tui.link`); a run is ``rig run`` in its own process whose telemetry publisher connects
to the Zenoh endpoint this app listens on (:mod:`rig.tui.runs`). While a run drives the rig, the
link steps aside (closed) and reconnects afterwards; the virtual rig process the app started
outlives both. Nothing in the UI thread waits for the rig or for a process.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

from textual.app import App
from textual.binding import Binding

from calibration.procedures import CalibrationReport, Context, SignalResult
from calibration.session import RigConnection
from drivers.host.ports import free_tcp_endpoint
from rig.run.run_dir import default_out_dir
from rig.tui.link import LiveSnapshot, RigWorker, VirtualRigHandle
from rig.tui.runs import RunController, RunHistory, TelemetryListener
from rig.tui.screens import CalibrateScreen, ConnectScreen, RunScreen, RunsScreen

#: [s] during a run, ``q`` quits only when pressed again within this time
QUIT_AGAIN_S = 3.0
#: [s] how long quitting waits for a run it stopped to write its report (then: shutdown's kill)
QUIT_RUN_WAIT_S = 15.0


def quick_overrides() -> dict[str, dict[str, Any]]:
    """Fewer gauge presses and motor contacts for demonstrations, with the gain-uncertainty
    limit loosened to match (1 % gauge, 3 % motors; the file states the uncertainty reached)."""
    from calibration.fitting import Tolerance

    gauge = Tolerance(
        max_nonlinearity=0.03,
        max_gain_rel_stderr=0.01,
        max_offset_stderr=0.02,
        max_repeatability=0.15,
        min_points=4,
    )
    motor = Tolerance(max_nonlinearity=0.03, max_gain_rel_stderr=0.03, min_points=4)
    return {
        "F1": {"repeats": 20, "repeat_count": 20, "tolerance": gauge},
        "tau1": {"contacts": 10, "tolerance": motor},
        "tau2": {"contacts": 10, "tolerance": motor},
    }


class RigTui(App):
    """The rig's terminal UI (see the module docstring)."""

    TITLE = "rig tui"
    SUB_TITLE = "Lanzon 1997 compliant-motion rig"
    MODES: ClassVar[dict[str, Any]] = {
        "connect": ConnectScreen,
        "calibrate": CalibrateScreen,
        "run": RunScreen,
        "runs": RunsScreen,
    }
    DEFAULT_MODE = "connect"
    ENABLE_COMMAND_PALETTE = False  # a screen of textual's own: one fewer place without help
    _SCREENS = Binding.Group("Screens", compact=True)
    _FKEYS = Binding.Group("Screens", compact=False)
    BINDINGS: ClassVar[list[Binding]] = [
        # E-STOP from anywhere, even a screen of textual's own; every screen of ours also has
        # e/escape and shows the key in its footer (rig.tui.screens.common.ESTOP_BINDINGS)
        Binding("ctrl+e", "estop", "E-STOP", show=False, priority=True),
        Binding("1", "switch_mode('connect')", "Connect", group=_SCREENS),
        Binding("2", "switch_mode('calibrate')", "Calibrate", group=_SCREENS),
        Binding("3", "switch_mode('run')", "Run", group=_SCREENS),
        Binding("4", "switch_mode('runs')", "Runs", group=_SCREENS),
        Binding("f1", "switch_mode('connect')", "Connect", show=False, group=_FKEYS),
        Binding("f2", "switch_mode('calibrate')", "Calibrate", show=False, group=_FKEYS),
        Binding("f3", "switch_mode('run')", "Run", show=False, group=_FKEYS),
        Binding("f4", "switch_mode('runs')", "Runs", show=False, group=_FKEYS),
        Binding("question_mark", "help", "Help", key_display="?"),
        Binding("q", "quit", "Quit"),
    ]

    def __init__(
        self,
        conn: RigConnection | None = None,
        *,
        calibration: Path | None = None,
        cal_out: Path = Path("calibration.toml"),
        runs_dir: Path = Path("runs"),
        telemetry_endpoint: str | None = None,
        auto_connect: bool = False,
        quick: bool = False,
        experiment: str | None = None,
        run_rate: float = 250.0,
        run_duration: float = 25.0,
        run_mode: str = "realtime",
        reconnect_after_run: bool = True,
        log_dir: Path | None = None,
        foxglove: bool = False,
    ) -> None:
        super().__init__()
        self.conn_defaults = conn or RigConnection(mode="realtime")
        self.base_cal = None
        self.ctx = Context()
        if calibration is not None:
            from drivers.calibration_file import load_calibration

            self.base_cal = load_calibration(calibration)
            self.ctx = Context.from_calibration(self.base_cal)
        self.last_calibration: Path | None = calibration
        self.cal_out = Path(cal_out)
        self.runs_dir = Path(runs_dir)
        self.telemetry_endpoint = telemetry_endpoint or free_tcp_endpoint()
        self.auto_connect = auto_connect
        self.procedure_overrides = quick_overrides() if quick else {}
        self.experiment = experiment
        self.run_rate = run_rate
        self.run_duration = run_duration
        self.run_mode = run_mode
        self.reconnect_after_run = reconnect_after_run
        self.log_dir = log_dir
        #: runs started here also serve a Foxglove live view (``rig run --foxglove``)
        self.foxglove = foxglove
        self.results: dict[str, SignalResult] = {}
        self.rejected: dict[str, SignalResult] = {}
        #: signals whose accepted fit is not in a saved file yet
        self.unsaved: set[str] = set()
        self.bench_assist = True
        self.worker: RigWorker | None = None
        self.vrig: VirtualRigHandle | None = None
        self.current: RigConnection | None = None
        self.link_state = ""
        self.last_found = ""
        self.runner = RunController()
        self._quit_asked_at = -1e9  # when q was last pressed during a run (monotonic [s])
        self.history = RunHistory()
        self.telemetry = TelemetryListener(self.telemetry_endpoint)
        self.run_message = ""
        self._resume_after_run: RigConnection | None = None
        #: the mode of the run last started here (its status line: no rate in lockstep)
        self.run_mode_started = run_mode
        self._run_watch = False

    # -- lifecycle ------------------------------------------------------------------------------
    def on_mount(self) -> None:
        gc.freeze()  # see _open_worker
        self.run_worker(self._start_telemetry, thread=True, group="telemetry", exit_on_error=False)
        self.set_interval(0.5, self._watch_run)
        if self.auto_connect:
            c = self.conn_defaults
            self.connect_rig(
                backend=c.backend,
                transport=c.transport,
                connect=c.connect,
                mode=c.mode,
                can_channel=c.can_channel,
                can_port=c.can_port,
                endpoint=c.endpoint,
                seed=c.seed,
                virtual_config=c.virtual_config,
            )

    def _start_telemetry(self) -> None:
        if not self.telemetry.start():
            self.run_message = self.telemetry.error or "telemetry listener failed"
            said = (
                f"{self.run_message}: runs started here show no live values (their logs are whole)"
            )
            with contextlib.suppress(Exception):  # said on whichever screen is up, at start
                self.call_from_thread(self.notify, said, severity="error", timeout=20)

    def on_unmount(self) -> None:
        self.shutdown()

    def quit_would_lose(self) -> str | None:
        """What quitting now would end or lose, said to the operator (None: nothing): a run, a
        calibration in progress, accepted fits not saved."""
        if self.runner.running:
            return "a run is in progress: q again within {s} s stops it (outputs 0 V) and quits"
        job = self.snapshot().job if self.worker is not None else None
        names = ", ".join(sorted(self.unsaved))
        unsaved = f" ({names} accepted, not saved)" if self.unsaved else ""
        if job:
            return (
                f"{job} is in progress{unsaved}: q again within {{s}} s cancels it (outputs 0 V) "
                "and quits"
            )
        if self.unsaved:
            return (
                f"fits accepted but not saved: {names} (s on the Calibrate screen saves them): "
                "q again within {s} s quits without them"
            )
        return None

    def action_quit(self) -> None:
        """Quit; during a run or a calibration, or with accepted fits not saved, only when asked
        twice within :data:`QUIT_AGAIN_S` (a stray ``q`` would end the run or the calibration:
        safely, 0 V, but unasked). Quitting stops a run as the Stop key does and waits for its
        report; it cancels a calibration (outputs 0 V) and waits for it to end; then the app
        ends (:meth:`shutdown`). The waiting is a task of its own: the E-STOP keys still work."""
        now = time.monotonic()
        lose = self.quit_would_lose()
        if lose is not None and now - self._quit_asked_at > QUIT_AGAIN_S:
            self._quit_asked_at = now
            self.notify(lose.format(s=f"{QUIT_AGAIN_S:g}"), severity="warning")
            return
        self._quit_asked_at = -1e9
        self.run_worker(self._quit_when_stopped(), group="quit", exclusive=True)

    async def _quit_when_stopped(self) -> None:
        if self.runner.running:  # as the Stop key stops it (SIGINT); its report is written
            self.runner.stop()
            self.notify("stopping the run (outputs 0 V); quitting once its report is written")
            deadline = time.monotonic() + QUIT_RUN_WAIT_S
            while self.runner.running and time.monotonic() < deadline:
                await asyncio.sleep(0.1)
        worker = self.worker
        if worker is not None and not worker.finished.is_set() and worker.snapshot().job:
            worker.estop()  # the job is cancelled and the outputs go to 0 V at its next exchange
            deadline = time.monotonic() + QUIT_AGAIN_S
            while worker.snapshot().job and time.monotonic() < deadline:
                await asyncio.sleep(0.05)  # the job's last calls into the UI still get answers
        self.exit()

    def action_help_quit(self) -> None:
        """ctrl+c (textual's copy key in a text field) does not quit: say what does."""
        self.notify(
            "q quits (asked again during a run or a calibration); ctrl+e or escape is the E-STOP",
            title="Quit?",
            markup=False,
        )

    def shutdown(self) -> None:
        """Stop the run, the link and the virtual rig (each with a timeout). Idempotent."""
        with contextlib.suppress(Exception):
            self.runner.kill()
        if self.worker is not None:
            self.worker.stop()
            self.worker.finished.wait(5.0)
        if self.vrig is not None:
            self.vrig.stop()
            self.vrig = None
        self.telemetry.close()

    # -- rig link -------------------------------------------------------------------------------
    def snapshot(self) -> LiveSnapshot | None:
        return self.worker.snapshot() if self.worker is not None else None

    def connect_rig(self, **form: Any) -> None:
        """Start (or connect to) the rig and the link worker; never blocks the UI."""
        if self.runner.running:
            self.notify("a run is driving the rig; wait for it to end", severity="warning")
            return
        if self.worker is not None and not self.worker.finished.is_set():
            self.notify("already connected (d disconnects)")
            return
        base = replace(self.conn_defaults)
        for k, v in form.items():
            if hasattr(base, k):
                setattr(base, k, v)
        if not base.connect:  # the virtual rig started here is the one its TOML names (rig run)
            from rig.connection.virtual_rig import started_rig_id

            base.rig_id = started_rig_id(base.virtual_config)
        self.link_state = f"connecting: {base.describe()} ..."
        # the bench actions stand in for a person's hands only on a virtual rig
        self.bench_assist = base.backend == "sim" or (base.backend == "can" and not base.connect)

        def open_link() -> None:
            conn, started = base, None
            if base.backend == "can" and not base.connect:
                if self.vrig is None or not self.vrig.alive():
                    log = None
                    if self.log_dir is not None:
                        self.log_dir.mkdir(parents=True, exist_ok=True)
                        log = self.log_dir / "virtual-hw.log"
                    self.vrig = started = VirtualRigHandle(base, log)
                conn = self.vrig.connection
            if not self._open_worker(conn) and started is not None and self.vrig is started:
                # no link to it (another rig on its address, a port in use): not left running
                self.vrig = None
                started.stop()

        self.run_worker(open_link, thread=True, group="link-open", exit_on_error=False)

    def _open_worker(self, conn: RigConnection) -> bool:
        """Open the link to ``conn`` (waits: a worker thread's); True once it is connected."""
        label, serving = conn.describe(), None
        if self.vrig is not None and conn.connect and self.vrig.connection == conn:
            label = label.replace("rig already running", f"virtual rig pid {self.vrig.pid}")
            serving = self.vrig.process
        worker = RigWorker(conn, self.ctx, label, serving=serving)
        self.worker = worker
        self.current = conn
        self.run_worker(worker.run, thread=True, group="link", exit_on_error=False)
        worker.opened.wait(conn.startup_timeout_s + 5)
        # The start-up objects (textual, the backend's imports) live as long as the app: frozen,
        # a full collection no longer walks them, so its pause, which holds the link's thread as
        # well (one GIL), stays short (rig.tui.link: a 101 ms gen-2 collection before this).
        gc.freeze()
        snap = worker.snapshot()
        self.link_state = "" if snap.connected else f"connection failed: {snap.error}"
        if snap.connected and worker.found:
            self.last_found = worker.found
        return snap.connected

    def disconnect_rig(self, stop_virtual: bool = True) -> None:
        if self.worker is not None:
            self.worker.stop()
        if stop_virtual and self.vrig is not None and not self.runner.running:
            vrig, self.vrig = self.vrig, None
            threading.Thread(target=vrig.stop, name="stop-virtual-hw", daemon=True).start()
        self.current = None  # no rig chosen: a run starts its own (run_args)
        self.link_state = ""

    def run_refusal(self, mode: str) -> str | None:
        """Why a run cannot start against the rig chosen (None: it can): the link to it failed
        or dropped (a run would wait for it in vain), or it runs another timing than ``mode``."""
        if self.current is None:
            return None  # never connected, or disconnected: rig run starts its own rig
        snap = self.snapshot()
        if snap is None or not snap.connected:
            why = f" ({snap.error})" if snap is not None and snap.error else ""
            return (
                f"not connected to the rig chosen{why}: c on the Connect screen connects again, "
                "d disconnects (a run then starts a virtual rig of its own)"
            )
        if snap.timing in ("lockstep", "realtime") and snap.timing != mode:
            return (
                f"mode {mode}: the rig connected runs {snap.timing}; choose {snap.timing}, or "
                f"connect a rig in {mode} (Connect screen: timing)"
            )
        return None

    # -- calibration ----------------------------------------------------------------------------
    def record_result(self, r: SignalResult) -> None:
        if r.ok:
            self.results[r.signal] = r
            self.rejected.pop(r.signal, None)
            self.unsaved.add(r.signal)
        else:
            self.rejected[r.signal] = r
        with contextlib.suppress(Exception):
            self.screen._refresh_list()  # the Calibrate screen's ticks

    def save_calibration(self) -> Path | None:
        from calibration.session import build_calibration, report_dict
        from drivers.calibration_file import save_calibration

        if not self.results:
            self.notify("nothing accepted yet to save", severity="warning")
            return None
        report = CalibrationReport(list(self.results.values()), self.ctx, self.ctx.zero)
        rig_id = self.current.rig_id if self.current is not None else "virtual"
        rep = self.cal_out.with_name(self.cal_out.name + ".report.json")
        kept: Path | None = None
        try:
            cal = build_calibration(report, rig_id=rig_id, operator="rig tui", base=self.base_cal)
            self.cal_out.parent.mkdir(parents=True, exist_ok=True)
            if self.cal_out.exists() and self.last_calibration != self.cal_out:
                # a file this session did not write (the calibration in use): kept beside
                stamp = time.strftime("%Y%m%d-%H%M%S")
                kept = self.cal_out.with_name(f"{self.cal_out.name}.{stamp}.bak")
                self.cal_out.replace(kept)
                if rep.exists():
                    rep.replace(rep.with_name(f"{rep.name}.{stamp}.bak"))
            save_calibration(cal, self.cal_out)
            rep.write_text(json.dumps(report_dict(report, cal), indent=2) + "\n")
        except Exception as exc:
            self.notify(f"not saved: {exc}", severity="error")
            return None
        self.last_calibration = self.cal_out
        self.unsaved.clear()
        also = f"; the earlier file kept as {kept.name}" if kept else ""
        self.notify(f"saved {self.cal_out} ({cal.content_hash[:19]}...){also}")
        return self.cal_out

    # -- runs -----------------------------------------------------------------------------------
    def run_args(
        self,
        *,
        experiment: str | None,
        rate: float,
        duration: float,
        mode: str,
        calibration: str | None,
        sets: list[str],
    ) -> list[str]:
        args: list[str] = []
        conn = self.current if self.current is not None else self.conn_defaults
        if conn.backend == "sim":
            args += ["--backend", "sim", "--mode", "lockstep", "--seed", str(conn.seed)]
            if conn.virtual_config:
                args += ["--virtual-config", str(conn.virtual_config)]
        elif conn.backend == "can" and conn.connect:
            # the rig the link reached, by its id (over Zenoh its key; a calibration file's
            # rig), in the timing its link saw (run_refusal: the form's mode is that one);
            # not connected yet, the rig decides
            args += ["--connect", "--transport", conn.transport]
            snap = self.snapshot()
            if snap is not None and snap.connected and snap.timing in ("lockstep", "realtime"):
                args += ["--mode", mode]
            args += ["--set", f"run.rig_id={conn.rig_id}"]
            if conn.transport == "zenoh":
                args += ["--endpoint", str(conn.endpoint)]
            else:
                args += ["--can-interface", conn.can_interface]
                if conn.can_channel:
                    args += ["--can-channel", str(conn.can_channel)]
                if conn.can_port:
                    args += ["--can-port", str(conn.can_port)]
        elif conn.backend != "can":  # an operator's backend: its own rig, its own settings
            args += ["--backend", conn.backend, "--mode", mode]
        else:  # rig run starts its own virtual rig
            args += ["--transport", conn.transport, "--mode", mode, "--seed", str(conn.seed)]
            if conn.virtual_config:
                args += ["--virtual-config", str(conn.virtual_config)]
        if experiment:
            args += ["--config", experiment]
        args += ["--rate", f"{rate:g}", "--duration", f"{duration:g}"]
        if calibration:
            args += ["--calibration", calibration]
        args += ["--telemetry", "--telemetry-endpoint", self.telemetry_endpoint]
        args += ["--set", "telemetry.telemetry_mode=connect", "-q"]
        if self.foxglove:
            args += ["--foxglove"]
        for s in sets:
            args += ["--set", s]
        return args

    def start_run(self, **form: Any) -> None:
        if self.runner.running:
            self.notify("a run is already in progress")
            return
        refused = self.run_refusal(form["mode"])
        if refused is not None:
            self.notify(f"not started: {refused}", severity="error")
            return
        args = self.run_args(**form)
        self.run_mode_started = form["mode"]
        self.history.clear()
        self.run_message = "starting rig run ..."
        resume = None
        if self.worker is not None and not self.worker.finished.is_set():
            resume = self.current
        worker = self.worker

        def launch() -> None:
            if worker is not None:
                worker.stop()  # the link steps aside while the run drives the rig
                worker.finished.wait(5.0)
            self._resume_after_run = resume if self.reconnect_after_run else None
            try:
                out = default_out_dir(self.runs_dir)  # a new directory, also within one second
                self.runner.start(args, out)
                self.run_message = " ".join(self.runner.cmd[2:])
            except Exception as exc:
                self.run_message = f"cannot start the run: {exc}"
            self._run_watch = True

        self.run_worker(launch, thread=True, group="run", exit_on_error=False)

    def stop_run(self) -> None:
        if self.runner.running:
            self.runner.stop()
            self.notify("stopping the run: its loop puts the outputs at 0 V and the report is kept")
        else:
            self.notify("no run in progress (g starts one)")

    def action_estop(self) -> None:
        """E-STOP (ctrl+e anywhere; e or escape without a text field focused): a run's loop is
        terminated (its safe stop zeroes the outputs), the link zeroes its own outputs and
        cancels a calibration in progress. A run whose loop has already ended keeps writing its
        report (:meth:`rig.tui.runs.RunController.estop`)."""
        said = []
        what = self.runner.estop()
        if what == "loop":
            said.append("run stopped (SIGTERM to its loop)")
        elif what == "run":
            said.append("run start abandoned")
        elif what == "ended":
            said.append("the run had already ended (outputs 0 V); its report is being written")
        if self.worker is not None and not self.worker.finished.is_set():
            self.worker.estop()
            said.append("link outputs zeroed")
        hit = what in ("loop", "run") or "link outputs zeroed" in said
        head = "E-STOP: outputs to 0 V" if hit else "E-STOP"
        self.notify(
            f"{head}; {'; '.join(said) if said else 'nothing was driving the rig'}",
            severity="error" if hit else "warning",
        )

    def action_help(self) -> None:
        """``?``: the help screen with every key."""
        from rig.tui.screens.common import HelpScreen, key_rows

        if isinstance(self.screen, HelpScreen):
            self.screen.dismiss(None)
            return
        sections = [("Every screen", key_rows(self.BINDINGS, self))]
        for i, (name, cls) in enumerate(self.MODES.items(), 1):
            sections.append((f"{i} {name.capitalize()} screen", key_rows(cls.BINDINGS, self)))
        self.push_screen(HelpScreen(sections))

    def get_key_display(self, binding: Binding) -> str:
        """How a key is shown in the footer; the E-STOP entry names the keys that work now
        (``esc/e`` without a text field focused, ``^e`` while one has focus)."""
        if binding.id == "estop" and binding.key_display is None:
            from rig.tui.screens.common import text_field_focused

            return "^e" if text_field_focused(self.screen) else "esc/e"
        return super().get_key_display(binding)

    def pump_telemetry(self) -> int:
        msgs = self.telemetry.drain()
        for m in msgs:
            self.history.add(m)
        return len(msgs)

    def _watch_run(self) -> None:
        if not self._run_watch or self.runner.running:
            return
        self._run_watch = False
        rc = self.runner.returncode
        if self.runner.discard_refused():
            self.run_message = "run refused (exit 2): nothing kept"
        else:
            self.run_message = f"run ended (exit {rc}) in {self.runner.out_dir}"
        resume, self._resume_after_run = self._resume_after_run, None
        if resume is not None:
            self.run_worker(
                lambda: self._open_worker(resume), thread=True, group="link", exit_on_error=False
            )


def main_app(**kwargs: Any) -> RigTui:
    return RigTui(**kwargs)
