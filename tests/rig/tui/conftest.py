"""Shared by the TUI tests: key presses without textual's idle wait."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _key_presses_without_idle_wait(monkeypatch):
    """``Pilot.press`` waits, twice per key, for the process to look idle (textual's
    ``wait_for_idle``: CPU time vs wall clock, up to 1 s). The rig link's worker thread keeps this
    process busy, so every key press cost ~2 s of waiting for an idleness that never comes. The
    tests synchronise on Pilot's wait for the screen's queued messages (which follows every
    press) and on explicit conditions (``tui_pilot.wait_for``), so the idle wait is capped at
    50 ms."""
    import textual.app

    idle = getattr(textual.app, "wait_for_idle", None)
    if idle is None:  # another textual: keep its behaviour (slower, same result)
        return

    async def capped(min_sleep: float = 0.02, max_sleep: float = 1.0) -> None:
        await idle(min_sleep, min(max_sleep, 0.05))

    monkeypatch.setattr(textual.app, "wait_for_idle", capped)
