"""Sensors of the true rig: strain-gauge amplifier, potentiometers and tacho generators.

Each AD signal s has a nominal scaling (docs/design.md §4, Appendix D.1 ``AD_convert``)

    physical = g_nom volts + o_nom:  F1 9 N/V;  q1 (pi/2)/7.5 rad/V + pi/2 rad;
        q1_dot 5/3 rad/s/V;  q2 (pi/2)/7.5 rad/V;  q2_dot 5/3 rad/s/V,

and a TRUE scaling g = (1 + gain_error) g_nom, o = o_nom + offset_error, which is what a
calibration measures. The sensor outputs

    volts = (physical - o) / g + n,      n ~ N(0, noise_rms_v^2) (white, seeded),

plus, during a noise burst (fault), extra white noise of the burst's rms on every channel. The
errors left unset in the configuration are drawn once from the seed: gain_error uniform in
+-gain_error_spread, offset_error uniform in +-offset_error_spread_v volts (times g_nom). Both
spreads are 0 by default: the default rig's true scaling IS the nominal one (the thesis's constants
are its calibration); ``virtual_hw/rig_off_nominal.toml`` is a rig to calibrate.
The card (``virtual_hw.card``) then applies its gain, clamps and quantises to 12 bits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from virtual_hw.config import SIGNALS, SensorsConfig

__all__ = ["NOMINAL", "SensorBank"]

#: nominal (gain, offset) of each AD signal, channel order (docs/design.md §4)
NOMINAL: dict[str, tuple[float, float]] = {
    "F1": (9.0, 0.0),
    "q1": ((math.pi / 2) / 7.5, math.pi / 2),
    "q1_dot": (5.0 / 3.0, 0.0),
    "q2": ((math.pi / 2) / 7.5, 0.0),
    "q2_dot": (5.0 / 3.0, 0.0),
}


class SensorBank:
    """The five AD sensors with their true gains/offsets and noise.

    ``params_rng`` draws the unset errors once; ``noise_rng`` draws the noise of every sample.
    """

    def __init__(
        self,
        config: SensorsConfig,
        params_rng: np.random.Generator,
        noise_rng: np.random.Generator,
    ) -> None:
        self.config = config
        self._rng = noise_rng
        gains, offsets, noise, ad_gains = [], [], [], []
        for name in SIGNALS:
            ch = config.channel(name)
            g_nom, o_nom = NOMINAL[name]
            # always draw both numbers so a set value does not shift the other channels' draws
            ge_draw = float(params_rng.uniform(-1.0, 1.0)) * config.gain_error_spread
            oe_draw = float(params_rng.uniform(-1.0, 1.0)) * config.offset_error_spread_v * g_nom
            ge = ch.gain_error if ch.gain_error is not None else ge_draw
            oe = ch.offset_error if ch.offset_error is not None else oe_draw
            gains.append(g_nom * (1.0 + ge))
            offsets.append(o_nom + oe)
            noise.append(ch.noise_rms_v)
            ad_gains.append(ch.ad_gain)
        self.true_gain = np.array(gains)
        self.true_offset = np.array(offsets)
        self.noise_rms_v = np.array(noise)
        self.ad_gains = tuple(ad_gains)
        self._inv_gain = 1.0 / self.true_gain
        # the same numbers as plain floats, for the per-sample arithmetic
        self._per_channel = tuple(
            zip(self.true_offset.tolist(), self._inv_gain.tolist(), noise, strict=True)
        )

    def true_scaling(self) -> dict[str, tuple[float, float]]:
        """{signal: (gain, offset)} of the true sensors, calibration-file convention."""
        return {
            s: (float(self.true_gain[i]), float(self.true_offset[i])) for i, s in enumerate(SIGNALS)
        }

    def volts(self, physical: Sequence[float], burst_rms_v: float = 0.0) -> list[float]:
        """Sensor output volts (5,) for the physical values (5,) [N, rad, rad/s, rad, rad/s]:
        ``(x - offset) / gain + noise`` per channel, in plain floats (the noise draws come from
        the generator as five at a time, a burst's five more after them)."""
        z = self._rng.standard_normal(5).tolist()
        v = [
            (float(x) - o) * ig + zi * n
            for x, (o, ig, n), zi in zip(physical, self._per_channel, z, strict=True)
        ]
        if burst_rms_v > 0.0:
            zb = self._rng.standard_normal(5).tolist()
            v = [vi + zi * burst_rms_v for vi, zi in zip(v, zb, strict=True)]
        return v
