"""Waiting on a textual Pilot for a condition (the TUI tests)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any


async def wait_for(pilot: Any, cond: Callable[[], Any], timeout: float = 20.0,
                   step: float = 0.05) -> bool:  # fmt: skip
    """Poll ``cond`` every ``step`` [s] while the app runs, up to ``timeout`` [s]."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while loop.time() < end:
        if cond():
            return True
        await pilot.pause(step)
    return bool(cond())
