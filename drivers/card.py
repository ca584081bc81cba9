"""DT2801-style AD/DA card: the 12-bit bipolar +-10 V codec and the card interface.

Ground truth is the Borland Pascal unit ``DT2801`` of Appendix D.2 (thesis p. 99-101)::

    Offset = 10; Factor = 4096.0; Range = 20.0;
    DAC_Value := ((Voltage + Offset) * Factor) / Range;       { Out_Voltage, Out_Voltage_Both }
    High := TRUNC(DAC_Value / 256); Low := TRUNC(DAC_Value - High * 256);
    In_Voltage := (Range * (High * 256 + Low) / Factor - Offset) / Gain;   { In_Voltage }

so a DA code is ``TRUNC((V + 10) * 4096 / 20)`` and an AD code ``c`` reads back as
``(c * 20 / 4096 - 10) / gain`` volts. The AD gain byte is ``log2(gain)`` with gain in 1/2/4/8: the
card amplifies the input by ``gain`` before converting, so the emulated converter maps an input of
``v`` volts to the code nearest ``(v * gain + 10) * 4096 / 20`` (see below). The Pascal does not
clamp (a code of 4096 would overflow the high byte); here every code is clamped to 0..4095, i.e. a
12-bit card saturates at ``-10 V`` and ``+10 V - 1 LSB`` (1 LSB = 20/4096 V = 4.883 mV at gain 1).

Two conversions, one per direction:

* DA (what Appendix D's software computes, ``Out_Voltage``): :func:`volts_to_code` /
  :func:`volts_to_codes`, TRUNC (for ``V >= -10`` the argument is non-negative, so TRUNC is
  floor): a read-back ``code_to_volts(volts_to_code(v))`` lies in ``(v - 1 LSB, v]``. The loop side
  encodes its DA commands with it, and the emulated DAC decodes them with :func:`code_to_volts`.
* AD (what the converter chip does): :func:`volts_to_code_nearest` /
  :func:`volts_to_codes_nearest`, an ADC's conversion: mid-tread, unbiased. A real ADC's code
  transitions sit at +-1/2 LSB around ``code * LSB``, so ``code_to_volts`` of its code is an
  unbiased reading (error within +-1/2 LSB); TRUNC there would add a -1/2 LSB bias (2.4 mV, i.e.
  0.5 mrad on a potentiometer) that no real card has.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

#: AD programmable gains of the DT2801 (gain byte = log2(gain)).
AD_GAINS: tuple[int, ...] = (1, 2, 4, 8)
#: D.2 constants: ``Offset`` [V], ``Factor`` [codes], ``Range`` [V].
OFFSET_V: float = 10.0
FACTOR: float = 4096.0
RANGE_V: float = 20.0
CODE_MIN: int = 0
CODE_MAX: int = 4095
#: code of 0 V (exact: (0 + 10) * 4096 / 20 = 2048).
CODE_ZERO: int = 2048
#: one least significant bit at gain 1 [V].
LSB_V: float = RANGE_V / FACTOR
#: number of DA channels and AD channels used by the rig (D.1 uses AD 0..4, DA 0..1).
N_DA: int = 2
N_AD: int = 5

_SCALE = FACTOR / RANGE_V  # 204.8 codes per volt


def _check_gain(gain: int) -> None:
    if gain not in AD_GAINS:
        raise ValueError(f"AD gain = {gain!r} must be one of {AD_GAINS} (DT2801 gain byte = log2)")


def volts_to_code(v: float, gain: int = 1) -> int:
    """Volts -> 12-bit code, ``TRUNC((v*gain + 10)*4096/20)`` clamped to 0..4095.

    D.2 ``Out_Voltage``: ``DAC_Value := ((Voltage+Offset)*Factor)/Range`` then TRUNC. ``gain`` is
    the AD programmable gain (1 for the DA). Raises ``ValueError`` on NaN/inf: a non-finite value
    never becomes a code.
    """
    if gain != 1:
        _check_gain(gain)
    x = (v * gain + OFFSET_V) * _SCALE
    if not math.isfinite(x):
        raise ValueError(f"volts = {v!r} is not finite; refusing to convert to a card code")
    if x <= 0.0:
        return CODE_MIN
    if x >= CODE_MAX:
        return CODE_MAX
    return int(x)  # TRUNC (x > 0 here)


def volts_to_code_nearest(v: float, gain: int = 1) -> int:
    """Volts -> 12-bit code as an ADC converts: the nearest code, clamped to 0..4095.

    An ADC's conversion: mid-tread, unbiased. ``floor((v*gain + 10)*4096/20 + 1/2)``: the code
    transitions sit at +-1/2 LSB around ``code_to_volts(code, gain)``, so the read-back error lies
    in ``[-1/2, +1/2) LSB`` (unlike the DA direction's TRUNC, :func:`volts_to_code`). ``gain`` is
    the AD programmable gain (1/2/4/8), applied before the conversion (D.2 ``In_Voltage``).
    Raises ``ValueError`` on NaN/inf.
    """
    if gain != 1:
        _check_gain(gain)
    x = (v * gain + OFFSET_V) * _SCALE + 0.5
    if not math.isfinite(x):
        raise ValueError(f"volts = {v!r} is not finite; refusing to convert to a card code")
    if x <= 0.0:
        return CODE_MIN
    if x >= CODE_MAX:
        return CODE_MAX
    return int(x)  # floor (x > 0 here)


def code_to_volts(code: int, gain: int = 1) -> float:
    """12-bit code -> volts, ``(code*20/4096 - 10)/gain`` (D.2 ``In_Voltage``)."""
    if gain != 1:
        _check_gain(gain)
    if not 0 <= code <= CODE_MAX:
        raise ValueError(f"code = {code!r} must satisfy 0 <= code <= {CODE_MAX} (12-bit card)")
    return (RANGE_V * code / FACTOR - OFFSET_V) / gain


def volts_to_codes(v: Sequence[float] | np.ndarray, gain: int = 1) -> np.ndarray:
    """Vectorised :func:`volts_to_code` (int64 array); ``ValueError`` on any non-finite value."""
    if gain != 1:
        _check_gain(gain)
    x = (np.asarray(v, dtype=float) * gain + OFFSET_V) * _SCALE
    if not np.all(np.isfinite(x)):
        raise ValueError(f"volts = {v!r} contain a non-finite value; refusing to convert")
    return np.clip(np.trunc(np.clip(x, 0.0, float(CODE_MAX))), CODE_MIN, CODE_MAX).astype(np.int64)


def volts_to_codes_nearest(v: Sequence[float] | np.ndarray, gain: int = 1) -> np.ndarray:
    """Vectorised :func:`volts_to_code_nearest` (an ADC's conversion: mid-tread, unbiased)."""
    if gain != 1:
        _check_gain(gain)
    x = (np.asarray(v, dtype=float) * gain + OFFSET_V) * _SCALE + 0.5
    if not np.all(np.isfinite(x)):
        raise ValueError(f"volts = {v!r} contain a non-finite value; refusing to convert")
    return np.floor(np.clip(x, 0.0, float(CODE_MAX))).astype(np.int64)


def codes_to_volts(codes: Sequence[int] | np.ndarray, gain: int = 1) -> np.ndarray:
    """Vectorised :func:`code_to_volts` (float array)."""
    if gain != 1:
        _check_gain(gain)
    c = np.asarray(codes)
    if c.size and (c.min() < CODE_MIN or c.max() > CODE_MAX):
        raise ValueError(f"codes = {codes!r} must lie in 0..{CODE_MAX} (12-bit card)")
    return (RANGE_V * c.astype(float) / FACTOR - OFFSET_V) / gain


class Card(ABC):
    """An AD/DA card seen in volts (the interface of the Pascal unit DT2801, Appendix D.2).

    ``read_volts`` is ``In_Voltage(Channel, Gain)``, ``write_volts`` is ``Out_Voltage(Channel, V)``
    and :meth:`exchange` is one control cycle: write both DA channels (``Out_Voltage_Both``), then
    read the AD channels (D.1 ``AD_convert`` reads channels 0..4 at gain 1). Subclasses implement
    the two single-channel primitives and may override :meth:`exchange` with a batched transfer.
    """

    n_ad: int = N_AD
    n_da: int = N_DA

    @abstractmethod
    def read_volts(self, channel: int, gain: int = 1) -> float:
        """Read AD ``channel`` at programmable ``gain`` (1/2/4/8); volts at the input [V]."""

    @abstractmethod
    def write_volts(self, channel: int, v: float) -> None:
        """Set DA ``channel`` to ``v`` volts (held until the next write), clamped like the DAC."""

    def exchange(
        self, da_volts: Sequence[float] | np.ndarray, gains: Sequence[int] | None = None
    ) -> np.ndarray:
        """Write every DA channel, then read AD channels ``0..n_ad-1``; volts, shape (n_ad,)."""
        da = np.asarray(da_volts, dtype=float)
        if da.shape != (self.n_da,):
            raise ValueError(f"da_volts shape {da.shape} must be ({self.n_da},)")
        for ch, v in enumerate(da):
            self.write_volts(ch, float(v))
        g = gains if gains is not None else (1,) * self.n_ad
        return np.array([self.read_volts(ch, g[ch]) for ch in range(self.n_ad)])

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the card (default: nothing)."""


class CodeCard(Card):
    """A card held as codes in memory: DA writes are quantised, AD inputs are set by the owner.

    Handy for tests and as the converter of an emulated rig: ``set_input(channel, volts)`` puts an
    analog value on an AD pin; :meth:`read_volts` returns what the 12-bit card would report (the
    ADC's nearest code, :func:`volts_to_code_nearest`); :attr:`da_codes` holds what the DAC
    outputs (TRUNC, :func:`volts_to_code`, as D.2 ``Out_Voltage``).
    """

    def __init__(self, n_ad: int = N_AD, n_da: int = N_DA) -> None:
        self.n_ad = n_ad
        self.n_da = n_da
        self.ad_inputs = np.zeros(n_ad)
        self.da_codes = np.full(n_da, CODE_ZERO, dtype=np.int64)

    def set_input(self, channel: int, volts: float) -> None:
        """Put ``volts`` on AD input ``channel``."""
        self.ad_inputs[channel] = volts

    def read_volts(self, channel: int, gain: int = 1) -> float:
        return code_to_volts(volts_to_code_nearest(float(self.ad_inputs[channel]), gain), gain)

    def write_volts(self, channel: int, v: float) -> None:
        if not 0 <= channel < self.n_da:
            raise ValueError(f"DA channel = {channel} must be in 0..{self.n_da - 1}")
        self.da_codes[channel] = volts_to_code(v)

    @property
    def da_volts(self) -> np.ndarray:
        """The DAC outputs [V]."""
        return codes_to_volts(self.da_codes)
