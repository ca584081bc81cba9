"""The emulated DT2801 card of the virtual rig (Appendix D.2), using the codec of ``drivers.card``.

AD side: channel c at programmable gain g reports ``volts_to_code_nearest(v, g)`` (12 bits, clamped
to the +-10 V rails after the gain): the nearest code, as a real mid-tread ADC converts, so
``code_to_volts`` of it is an unbiased reading (+-1/2 LSB). TRUNC (``volts_to_code``) is what
Appendix D's software does to compute a DAC value (``Out_Voltage``), i.e. the DA direction only; on
the AD side it would bias every reading by -1/2 LSB (2.4 mV: 0.5 mrad on a potentiometer, 0.1-0.3
mm at the tip, as much as the 0.3 mm penetration that holds 3 N on the 1e4 N/m wall). A *stuck*
channel repeats the code it had when it got stuck; a *disconnected* channel reads the rail (its
input floats to ``disconnect_rail_v``). DA side: the 12-bit DA codes of a DA_COMMAND (encoded by
the loop with TRUNC) become volts with ``code_to_volts`` (0..4095 -> -10..+10 V).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers.card import CODE_ZERO, code_to_volts, volts_to_code_nearest

__all__ = ["EmulatedCard"]


class EmulatedCard:
    """AD conversion (nearest code) with per-channel gains and sensor faults; DA code -> volts."""

    def __init__(self, ad_gains: tuple[int, ...] = (1, 1, 1, 1, 1)) -> None:
        self.ad_gains = tuple(ad_gains)
        #: the last code of every channel (a stuck channel repeats it)
        self.codes: list[int] = [CODE_ZERO] * len(ad_gains)
        self.stuck: set[int] = set()
        self.disconnected: set[int] = set()
        self.disconnect_rail_v = 10.0

    def convert(self, volts: Sequence[float]) -> np.ndarray:
        """AD-convert the sensor volts (5,) -> codes (5,) int64 (a fresh array)."""
        return np.array(self.convert_codes(volts), dtype=np.int64)

    def convert_codes(self, volts: Sequence[float]) -> list[int]:
        """:meth:`convert` as a list of int codes, each 0..4095 (a fresh list)."""
        if self.stuck or self.disconnected:
            out = self.codes
            for ch, g in enumerate(self.ad_gains):
                if ch in self.stuck:
                    continue  # holds the previous code
                v = self.disconnect_rail_v if ch in self.disconnected else float(volts[ch])
                out[ch] = volts_to_code_nearest(v, g)
        else:  # no sensor fault: every channel converts (the common case, without the lookups)
            gains = self.ad_gains
            self.codes = [
                volts_to_code_nearest(float(v), g) for v, g in zip(volts, gains, strict=True)
            ]
        return list(self.codes)

    def code_volts(self, ch: int, code: int) -> float:
        """Volts the card reports for ``code`` on AD channel ``ch`` (at that channel's gain)."""
        return code_to_volts(int(code), self.ad_gains[ch])

    @staticmethod
    def da_volts(codes: tuple[int, int] | list[int]) -> tuple[float, float]:
        """DA codes -> output volts (D.2 ``Out_Voltage_Both`` inverted)."""
        return code_to_volts(int(codes[0])), code_to_volts(int(codes[1]))
