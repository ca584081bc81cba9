"""End-to-end protection of a sample pair (``rig.dbc``: SAMPLE_META ``e2e_crc``).

A sample is two frames, AD_SAMPLE and SAMPLE_META; SAMPLE_META carries the CRC-8 SAE J1850 of
both (AUTOSAR E2E profile 1 style): over the AD_SAMPLE id (2 bytes LE) and the lease session of
the request answered (2 bytes LE, the data ID), the AD_SAMPLE payload, and the SAMPLE_META
payload with its ``e2e_crc`` field (bits 44..51) zeroed. The receiver (:mod:`drivers.backends
.session`) drops a pair whose CRC does not match: a corrupted pair, or one sent to another
session, is never taken for this loop's sample.

Every sample of the control cycle goes through :func:`sample_crc` (rig side to seal it, loop
side to check it), so it runs the table over the 16 payload bytes only: the CRC state after the
id and session, the same for every pair of a session, is computed once per session.
"""

from __future__ import annotations

from functools import lru_cache

from drivers.protocol import AD_SAMPLE_ID

#: bit mask of SAMPLE_META without its e2e_crc field (bits 44..51)
_CRC_CLEAR = ~(0xFF << 44) & 0xFFFFFFFFFFFFFFFF


def _crc8_table(poly: int = 0x1D) -> bytes:
    table = bytearray(256)
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[b] = c
    return bytes(table)


_CRC8 = _crc8_table()


def _crc8_run(crc: int, data: bytes | bytearray) -> int:
    """The CRC-8 register after ``data``, from register ``crc`` (no final xor)."""
    t = _CRC8
    for b in data:
        crc = t[crc ^ b]
    return crc


def crc8_sae_j1850(data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 as in AUTOSAR ``Crc_CalculateCRC8`` (poly 0x1D, init 0xFF, final xor
    0xFF; check value of b"123456789" = 0x4B)."""
    return _crc8_run(0xFF, data) ^ 0xFF


@lru_cache(maxsize=64)
def _after_data_id(session: int) -> int:
    """The CRC register after the AD_SAMPLE id and the session (the pair's data ID)."""
    head = AD_SAMPLE_ID.to_bytes(2, "little") + (session & 0xFFFF).to_bytes(2, "little")
    return _crc8_run(0xFF, head)


def sample_crc(ad_data: bytes | bytearray, meta_data: bytes | bytearray, session: int) -> int:
    """The E2E CRC-8 of a sample pair answering a request of lease ``session`` (the module
    docstring: the data ID, the AD_SAMPLE payload, the SAMPLE_META payload with ``e2e_crc``
    zeroed). The session binds the pair to the request it answers: a pair sent to another
    session (a stale lease, another loop on the same bus) fails the check of this one, like a
    corrupted pair."""
    t = _CRC8
    crc = _crc8_run(_after_data_id(session), ad_data)
    m0, m1, m2, m3, m4, m5, m6, m7 = meta_data
    # e2e_crc is bits 44..51: the high nibble of byte 5 and the low nibble of byte 6
    for b in (m0, m1, m2, m3, m4, m5 & 0x0F, m6 & 0xF0, m7):
        crc = t[crc ^ b]
    return crc ^ 0xFF


def seal_sample_meta(
    ad_data: bytes | bytearray, meta_data: bytes | bytearray, session: int
) -> bytes:
    """``meta_data`` with its ``e2e_crc`` field set to :func:`sample_crc` of the pair (the reply
    to a request of lease ``session``)."""
    x = int.from_bytes(meta_data, "little") & _CRC_CLEAR
    return (x | sample_crc(ad_data, meta_data, session) << 44).to_bytes(8, "little")
