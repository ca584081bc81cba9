"""Runs screen: past run directories with their metrics and figures."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.widgets import DataTable, Header, Static

from rig.tui.screens.common import RigFooter, RigScreen, fmt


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
        yield RigFooter()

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
        from rig.tui.runs import list_runs, stop_label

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
                stop_label(m),
                str(m.get("cycles", "-")),
                fmt(m.get("force_mean_error_N"), "+.3f"),
                track,
                fmt(m.get("k_hat_final"), ".3g"),
                ("yes" if m.get("calibration_hash") else "nominal") if m else "-",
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
        if not m:
            txt.append(
                f"no metrics.json: rig report {info.path} makes it from the log (a run killed "
                f"before its end: rig recover {info.path} first)\n",
                style="yellow",
            )
        keys = (
            "force_mean_N", "force_std_N", "force_peak_N", "force_overshoot_pct",
            "k_hat_final", "k_hat_settle_s", "achieved_rate_hz", "deadline_misses",
            "lateness_p99_us", "compute_p99_us",
        )  # fmt: skip
        # rows of "name value" pairs, a pair never split across rows
        width = max(20, self.query_one("#detail", Static).size.width or 80)
        row = ""
        for k in (k for k in keys if k in m):
            pair = f"{k} {fmt(m.get(k), '.4g')}"
            if row and len(row) + 2 + len(pair) > width:
                txt.append(row + "\n", style="dim")
                row = ""
            row = f"{row}  {pair}" if row else pair
        if row:
            txt.append(row + "\n", style="dim")
        if m.get("stop_message"):
            txt.append(f"stop: {m['stop_message']}\n")
        if info.calibration:
            txt.append(f"calibration {str(info.calibration)[:23]}...\n")
        figs = info.figures
        if figs:
            txt.append("figures: " + ", ".join(str(p.relative_to(info.path)) for p in figs[:8]))
            txt.append(f"\n  in {figs[0].parent}", style="dim")
        else:
            txt.append("no figures", style="dim")
        self.query_one("#detail", Static).update(txt)


def default_runs_dir() -> Path:
    return Path("runs")
