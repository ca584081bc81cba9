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

import contextlib
import json
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

from textual.app import App
from textual.binding import Binding

from calibration.procedures import CalibrationReport, Context, SignalResult
from calibration.session import RigConnection
from drivers.host.ports import free_tcp_endpoint
from rig.run.supervise import default_out_dir
from rig.tui.link import LiveSnapshot, RigWorker, VirtualRigHandle
from rig.tui.runs import RunController, RunHistory, TelemetryListener
from rig.tui.screens import CalibrateScreen, ConnectScreen, RunScreen, RunsScreen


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
    BINDINGS: ClassVar[list[Binding]] = [
        Binding("1", "switch_mode('connect')", "Conn", show=True),
        Binding("2", "switch_mode('calibrate')", "Cal", show=True),
        Binding("3", "switch_mode('run')", "Run", show=True),
        Binding("4", "switch_mode('runs')", "Runs", show=True),
        Binding("escape", "blur", "Keys", show=False),
        Binding("f1", "switch_mode('connect')", "Connect", show=False),
        Binding("f2", "switch_mode('calibrate')", "Calibrate", show=False),
        Binding("f3", "switch_mode('run')", "Run", show=False),
        Binding("f4", "switch_mode('runs')", "Runs", show=False),
        Binding("e", "estop", "E-STOP", show=True),
        Binding("ctrl+e", "estop", "E-STOP", show=False, priority=True),
        Binding("q", "quit", "Quit", show=True),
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
        self.results: dict[str, SignalResult] = {}
        self.rejected: dict[str, SignalResult] = {}
        self.bench_assist = True
        self.worker: RigWorker | None = None
        self.vrig: VirtualRigHandle | None = None
        self.current: RigConnection | None = None
        self.link_state = ""
        self.last_found = ""
        self.runner = RunController()
        self.history = RunHistory()
        self.telemetry = TelemetryListener(self.telemetry_endpoint)
        self.run_message = ""
        self._resume_after_run: RigConnection | None = None
        self._run_watch = False

    # -- lifecycle ------------------------------------------------------------------------------
    def on_mount(self) -> None:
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

    def on_unmount(self) -> None:
        self.shutdown()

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
        self.link_state = f"connecting: {base.describe()} ..."
        # the bench actions stand in for a person's hands only on a virtual rig
        self.bench_assist = base.backend == "sim" or (base.backend == "can" and not base.connect)

        def open_link() -> None:
            conn = base
            if base.backend == "can" and not base.connect:
                if self.vrig is None or not self.vrig.alive():
                    log = None
                    if self.log_dir is not None:
                        self.log_dir.mkdir(parents=True, exist_ok=True)
                        log = self.log_dir / "virtual-hw.log"
                    self.vrig = VirtualRigHandle(base, log)
                conn = self.vrig.connection
            self._open_worker(conn)

        self.run_worker(open_link, thread=True, group="link-open", exit_on_error=False)

    def _open_worker(self, conn: RigConnection) -> None:
        label = conn.describe()
        if self.vrig is not None and conn.connect and self.vrig.connection == conn:
            label = label.replace("rig already running", f"virtual rig pid {self.vrig.pid}")
        worker = RigWorker(conn, self.ctx, label)
        self.worker = worker
        self.current = conn
        self.run_worker(worker.run, thread=True, group="link", exit_on_error=False)
        worker.opened.wait(conn.startup_timeout_s + 5)
        snap = worker.snapshot()
        self.link_state = "" if snap.connected else f"connection failed: {snap.error}"
        if snap.connected and worker.found:
            self.last_found = worker.found

    def disconnect_rig(self, stop_virtual: bool = True) -> None:
        if self.worker is not None:
            self.worker.stop()
        if stop_virtual and self.vrig is not None and not self.runner.running:
            vrig, self.vrig = self.vrig, None
            threading.Thread(target=vrig.stop, name="stop-virtual-hw", daemon=True).start()
        self.link_state = ""

    # -- calibration ----------------------------------------------------------------------------
    def record_result(self, r: SignalResult) -> None:
        if r.ok:
            self.results[r.signal] = r
            self.rejected.pop(r.signal, None)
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
        try:
            cal = build_calibration(report, rig_id=rig_id, operator="rig tui", base=self.base_cal)
            self.cal_out.parent.mkdir(parents=True, exist_ok=True)
            save_calibration(cal, self.cal_out)
            rep = self.cal_out.with_name(self.cal_out.name + ".report.json")
            rep.write_text(json.dumps(report_dict(report, cal), indent=2) + "\n")
        except Exception as exc:
            self.notify(f"not saved: {exc}", severity="error")
            return None
        self.last_calibration = self.cal_out
        self.notify(f"saved {self.cal_out} ({cal.content_hash[:19]}...)")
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
            args += ["--connect", "--transport", conn.transport]
            if conn.transport == "zenoh":
                args += ["--endpoint", str(conn.endpoint)]
            else:
                args += ["--can-interface", conn.can_interface]
                if conn.can_channel:
                    args += ["--can-channel", str(conn.can_channel)]
                if conn.can_port:
                    args += ["--can-port", str(conn.can_port)]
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
        for s in sets:
            args += ["--set", s]
        return args

    def start_run(self, **form: Any) -> None:
        if self.runner.running:
            self.notify("a run is already in progress")
            return
        args = self.run_args(**form)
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
            self.notify("stopping the run (SIGINT)")

    def action_blur(self) -> None:
        """Leave a text field, so that the single-key bindings work again."""
        self.screen.set_focus(None)

    def action_estop(self) -> None:
        """E-stop: the run's loop is terminated (it zeroes the outputs), the link zeroes its own
        outputs and cancels a calibration in progress."""
        hit = False
        if self.runner.running:
            self.runner.estop()
            hit = True
        if self.worker is not None and not self.worker.finished.is_set():
            self.worker.estop()
            hit = True
        self.notify("E-STOP: outputs to 0 V" if hit else "E-STOP (nothing was driving the rig)",
                    severity="error")  # fmt: skip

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
        self.run_message = f"run ended (exit {rc}) in {self.runner.out_dir}"
        resume, self._resume_after_run = self._resume_after_run, None
        if resume is not None:
            self.run_worker(
                lambda: self._open_worker(resume), thread=True, group="link", exit_on_error=False
            )


def main_app(**kwargs: Any) -> RigTui:
    return RigTui(**kwargs)
