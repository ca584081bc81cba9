"""A third-party I/O backend, as an operator's package would ship one (NI-DAQmx, Comedi, ...).

It is found by ``drivers.backends.load_backend("loopback_daq")`` through the entry point group
``rig.io_backends`` declared in this distribution's own pyproject.toml, without touching the rig's
code. The "hardware" is a wire loop: DA0 is wired to AD0 and AD1, DA1 to AD2..AD4, through a
DT2801-style 12-bit card (``drivers.card``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from drivers.backends.base import AdSample, BackendError, IoBackend, RigStatus, check_da_volts
from drivers.card import CodeCard

__all__ = ["LoopbackDaqBackend"]


class LoopbackDaqBackend(IoBackend):
    """DA outputs looped back to the AD inputs; real-time (no plant)."""

    name = "loopback_daq"
    timing = "realtime"

    def __init__(self, device: str = "Dev1", **options: Any) -> None:
        self.device = device
        self.options = options
        self._card: CodeCard | None = None
        self._seq = -1
        self._t0 = 0
        self._requested = False
        self.counts = {"samples": 0, "timeouts": 0}

    def open(self) -> None:
        if self._card is None:
            self._card = CodeCard()
            self._t0 = time.perf_counter_ns()

    def _card_or_raise(self) -> CodeCard:
        if self._card is None:
            raise BackendError("loopback_daq is not open")
        return self._card

    def request_sample(self, step_s: float) -> None:
        self._card_or_raise()
        self._requested = True

    def read_sample(self, timeout_s: float) -> AdSample | None:
        card = self._card_or_raise()
        if not self._requested:
            self.counts["timeouts"] += 1
            return None
        self._requested = False
        da = card.da_volts
        for ch, src in enumerate((0, 0, 1, 1, 1)):
            card.set_input(ch, float(da[src]))
        volts = np.array([card.read_volts(ch) for ch in range(5)])
        codes = np.round((volts + 10.0) * 4096 / 20).astype(np.int64)
        self._seq += 1
        self.counts["samples"] += 1
        now = time.perf_counter_ns()
        return AdSample(self._seq, (now - self._t0) * 1e-9, codes, volts, RigStatus(), now)

    def write_da(self, volts: np.ndarray) -> None:
        card = self._card_or_raise()
        v = check_da_volts(volts)
        card.write_volts(0, float(v[0]))
        card.write_volts(1, float(v[1]))

    def zero_outputs(self) -> None:
        if self._card is not None:
            self.write_da(np.zeros(2))

    def close(self) -> None:
        self.zero_outputs()
        self._card = None

    def stats(self) -> dict[str, int]:
        return dict(self.counts)
