"""Connect screen: backend and carrier, start or connect a rig, status and live channels."""

from __future__ import annotations

from typing import Any, ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import DataTable, Header, Input, Select, Static

from calibration.procedures import (
    AD_CHANNELS,
    GAIN_UNIT,
    PHYS_UNIT,
)
from drivers.host.cli import DEFAULT_SEED
from rig.tui.screens.common import FIELD_CSS, RigFooter, RigScreen, field, fmt
from rig.tui.screens.forms import FormError, form_number


class ConnectScreen(RigScreen):
    """Choose backend and carrier; rig status, liveliness, fault flags, live values."""

    AUTO_FOCUS = ""  # no text field grabs the single-key bindings

    BINDINGS: ClassVar[list[Binding]] = [
        Binding("c", "connect", "Connect"),
        Binding("d", "disconnect", "Disconnect"),
    ]
    DEFAULT_CSS = (
        FIELD_CSS
        + """
    ConnectScreen #form { height: 4; }
    ConnectScreen #form > Horizontal { height: 1; }
    ConnectScreen #f_mode { width: 22; }
    ConnectScreen #f_seed { width: 14; }
    ConnectScreen #f_port { width: 16; }
    ConnectScreen #status { height: 3; text-wrap: nowrap; text-overflow: ellipsis; }
    ConnectScreen #channels { height: 8; }
    ConnectScreen #flags { height: 4; text-wrap: nowrap; text-overflow: ellipsis; }
    """
    )

    def compose(self) -> ComposeResult:
        app = self.rig
        c = app.conn_defaults

        def select(options: list[tuple[str, str]], value: str, id_: str) -> Select:
            return Select(options, value=value, allow_blank=False, compact=True, id=id_)

        def text(value: str, hint: str, id_: str) -> Input:
            return Input(value, placeholder=hint, compact=True, id=id_)

        yield Header(show_clock=False)
        with Vertical(id="form"):
            with Horizontal():
                yield field(
                    "backend",
                    select(
                        [("can (rig protocol)", "can"), ("sim (in-process)", "sim")],
                        c.backend if c.backend in ("can", "sim") else "can",
                        "backend",
                    ),
                )
                yield field(
                    "carrier",
                    select(
                        [("udp_multicast", "udp_multicast"), ("zenoh", "zenoh")],
                        "zenoh" if c.transport == "zenoh" else "udp_multicast",
                        "transport",
                    ),
                )
            with Horizontal():
                yield field(
                    "rig",
                    select(
                        [("start a virtual rig", "start"), ("connect to a rig", "connect")],
                        "connect" if c.connect else "start",
                        "who",
                    ),
                )
                yield field(
                    "timing",
                    select([("realtime", "realtime"), ("lockstep", "lockstep")], c.mode, "mode"),
                    id="f_mode",
                )
                yield field("seed", text(str(c.seed), "int", "seed"), id="f_seed")
            with Horizontal():
                yield field("CAN channel", text(c.can_channel or "", "auto", "channel"))
                yield field("port", text(str(c.can_port or ""), "auto", "port"), id="f_port")
                yield field("zenoh endpoint", text(c.endpoint or "", "auto", "ep"))
            with Horizontal():
                yield field(
                    "virtual rig config [TOML]",
                    text(c.virtual_config or "", "virtual_hw/rig_default.toml", "vcfg"),
                )
        yield Static("not connected - press c to connect", id="status")
        table = DataTable(id="channels", cursor_type="none", zebra_stripes=True)
        yield table
        yield Static("", id="flags")
        yield RigFooter()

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

        connect = sel("who") == "connect"
        vcfg = val("vcfg") or None
        if vcfg is not None and not connect:
            _check_virtual_config(vcfg)
        return {
            "backend": sel("backend"),
            "transport": "zenoh" if sel("transport") == "zenoh" else "can",
            "connect": connect,
            "mode": sel("mode"),
            "can_channel": val("channel") or None,
            "can_port": form_number(val("port"), "port", None, integer=True, low=1, high=65535),
            "endpoint": val("ep") or None,
            "seed": form_number(val("seed"), "seed", DEFAULT_SEED, integer=True, low=0),
            "virtual_config": vcfg,
        }

    def action_connect(self) -> None:
        try:
            form = self.form()
        except FormError as err:
            self.notify(f"not connected: {err}", severity="error")
            return
        self.rig.connect_rig(**form)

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
            scale = f"{mark}{g:.5g} {GAIN_UNIT[name]}, {o:+.4g}"
            t.update_cell(name, "scale", scale, update_width=True)  # never cut: the offset
        if snap is None or not snap.connected:
            err = snap.error if snap is not None else None
            text = Text("not connected - c connects", style="bold yellow")
            if app.runner.running:
                text = Text(
                    "a run drives the rig: the link steps aside and reconnects after it",
                    style="bold cyan",
                )
                err = None
            elif app.link_state:
                text = Text(app.link_state, style="bold cyan")
            if err:
                text.append(f"\n{err}", style="red")
            if app.vrig is not None:
                state = "running" if app.vrig.alive() else "exited"
                text.append(f"\nvirtual rig process: {state} ({app.vrig.conn.describe()})")
            status.update(text)
            flags.update(self._found_text())
            for name in [*AD_CHANNELS, "tau1", "tau2"]:  # no reading shown without a link
                t.update_cell(name, "volts", "-")
                t.update_cell(name, "phys", "-")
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
                t.update_cell(name, "phys", f"{(-v - o) / g + 0.0:+.4f}")  # + 0.0: no -0.0000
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
        ft.append(f" | last sample {fmt(None if age is None else age * 1e3, '.0f')} ms")
        ft.append(f" | {snap.rate_hz:.0f} samples/s | seq {snap.seq} | t {snap.hw_time_s:.2f} s")
        ft.append("\n")
        if st is not None:
            ft.append(f"rig rx errors {st.rx_errors} | ")
        if snap.peers is not None:
            ft.append(f"zenoh peers: {', '.join(snap.peers) or 'none'} | ")
        elif snap.heartbeat_age_s is not None:
            ft.append(f"heartbeat {snap.heartbeat_age_s * 1e3:.0f} ms ago | ")
        if snap.rig_da is not None:
            ft.append(f"rig DA outputs {snap.rig_da[0]:+.3f} V {snap.rig_da[1]:+.3f} V")
        flags.update(ft)

    def _found_text(self) -> Text:
        found = self.rig.last_found
        if not found:
            return Text("")
        return Text(found, style="cyan")


def _check_virtual_config(path: str) -> None:
    """The virtual rig's TOML before its process starts (:class:`FormError`), as ``rig run``
    checks it."""
    from rig.connection.virtual_rig import virtual_config_error

    err = virtual_config_error(path)
    if err is not None:
        raise FormError(f"virtual rig config {path!r}: {err}")
