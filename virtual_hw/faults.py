"""Fault injection of the virtual rig (docs/design.md §5; ``drivers.protocol.FaultKind``).

Kinds (``value`` meaning): DROP (share 0..1 of cyclic frames dropped: sample replies the rig does
not send and DA commands it does not take), DELAY (ms added before every sample reply is sent),
CORRUPT (share 0..1 of sample replies sent with one random payload bit flipped), STUCK (AD channel
whose code freezes), DISCONNECT (AD channel reading the rail), AMPLIFIER (1 = both amplifiers
faulted, 0 = healthy), NOISE_BURST (extra white noise of ``value`` V rms on every AD channel for
``noise_burst_s``; 0 ends it). The frame-level kinds (DROP, DELAY, CORRUPT) are carried out by the
server (``virtual_hw.server``) with the rig's ``frame_rng``; the in-process ``sim`` backend may
honour them too. Maintenance frames are never dropped, delayed or corrupted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.protocol import FaultKind

__all__ = ["FAULT_NAMES", "FaultState", "fault_kind"]

#: names accepted by :func:`fault_kind` (and by ``VirtualRig.inject_fault``)
FAULT_NAMES: dict[str, FaultKind] = {
    "drop": FaultKind.DROP,
    "delay": FaultKind.DELAY,
    "corrupt": FaultKind.CORRUPT,
    "stuck": FaultKind.STUCK,
    "disconnect": FaultKind.DISCONNECT,
    "amplifier": FaultKind.AMPLIFIER,
    "noise_burst": FaultKind.NOISE_BURST,
}


def fault_kind(kind: str | int) -> FaultKind:
    """A FaultKind from its name ("drop", "stuck", ...) or number; KeyError if unknown."""
    if isinstance(kind, str):
        key = kind.lower().removeprefix("faultkind.")
        if key in FAULT_NAMES:
            return FAULT_NAMES[key]
        raise KeyError(f"unknown fault kind {kind!r} (known: {', '.join(FAULT_NAMES)})")
    try:
        return FaultKind(int(kind))
    except ValueError:
        raise KeyError(f"unknown fault kind {kind!r}") from None


@dataclass
class FaultState:
    """The faults in force. Sensor/amplifier faults are applied by the rig, frame faults by the
    server."""

    drop_share: float = 0.0
    delay_ms: float = 0.0
    corrupt_share: float = 0.0
    stuck: set[int] = field(default_factory=set)
    disconnected: set[int] = field(default_factory=set)
    amplifier: bool = False
    noise_burst_rms_v: float = 0.0
    noise_burst_end_step: int = 0

    def any(self, step: int) -> bool:
        return bool(
            self.drop_share
            or self.delay_ms
            or self.corrupt_share
            or self.stuck
            or self.disconnected
            or self.amplifier
            or self.burst_active(step)
        )

    def burst_active(self, step: int) -> bool:
        return self.noise_burst_rms_v > 0.0 and step < self.noise_burst_end_step

    def sensor_fault(self, step: int) -> bool:
        return bool(self.stuck or self.disconnected or self.burst_active(step))

    def frame_faults(self) -> bool:
        return bool(self.drop_share or self.delay_ms or self.corrupt_share)

    # -- frame-level decisions (server) --------------------------------------------------------
    def drop(self, rng: np.random.Generator) -> bool:
        return self.drop_share > 0.0 and float(rng.random()) < self.drop_share

    def corrupt(self, data: bytes, rng: np.random.Generator) -> bytes:
        """``data`` with one random bit flipped with probability corrupt_share."""
        if self.corrupt_share <= 0.0 or float(rng.random()) >= self.corrupt_share or not data:
            return data
        bit = int(rng.integers(0, 8 * len(data)))
        b = bytearray(data)
        b[bit // 8] ^= 1 << (bit % 8)
        return bytes(b)


def check_share(value: float) -> float:
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"share = {value} must satisfy 0 <= share <= 1")
    return float(value)


def check_channel(value: float, n: int = 5) -> int:
    if not (math.isfinite(value) and float(value).is_integer() and 0 <= int(value) < n):
        raise ValueError(f"channel = {value} must be an AD channel 0..{n - 1}")
    return int(value)
