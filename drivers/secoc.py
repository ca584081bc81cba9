"""Message authentication of the rig's command frames, in the manner of AUTOSAR SecOC.

On a bus that other nodes share, a lease session id (``rig.dbc``) tells the loop's frames from a
confused neighbour's, but anyone who can read the bus can copy it. With a shared key (a key file
given to both the loop and the rig) every SAMPLE_REQUEST, DA_COMMAND and LOOP_HEARTBEAT carries a
16-bit truncated MAC, and the state-changing MAINT_REQUESTs carry one in place of their session::

    mac = HMAC-SHA256(key, id (2 bytes LE) + authenticated payload + freshness (8 bytes LE))[:2]

The freshness value is never sent whole: as in SecOC's truncated freshness, both ends count
(the request number since RESYNC, whose low 4 bits are the frame counter; the heartbeat number),
so a recorded frame replayed later fails. A 16-bit MAC is weak against an attacker who may try
many frames; the loop stops safely after ``safety.foreign_frames_max`` refused frames, which
bounds the tries per run. Off by default (mac = 0); cost per frame in ``rig bench``.

Key file: hex digits (at least 32, i.e. 128 bits; whitespace and a trailing newline ignored).
"""

from __future__ import annotations

import hmac
import os
import stat
from pathlib import Path

from drivers import protocol as p
from drivers.errors import AuthKeyError

__all__ = ["MIN_KEY_BYTES", "FrameAuthenticator", "load_key"]

MIN_KEY_BYTES = 16


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The key in ``path`` (hex); raises :class:`AuthKeyError` naming the file and the reason."""
    f = Path(path).expanduser()
    try:
        st = f.stat()
        if not stat.S_ISREG(st.st_mode):
            raise AuthKeyError(f"auth key file {f}: not a regular file")
        text = f.read_text(encoding="ascii")
    except AuthKeyError:
        raise
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise AuthKeyError(f"auth key file {f}: cannot read it ({exc})") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise AuthKeyError(
            f"auth key file {f}: readable by group or others (mode {stat.S_IMODE(st.st_mode):o});"
            " chmod 600 it"
        )
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise AuthKeyError(f"auth key file {f}: not hex digits") from None
    if len(key) < MIN_KEY_BYTES:
        raise AuthKeyError(
            f"auth key file {f}: {len(key)} bytes, at least {MIN_KEY_BYTES} (32 hex digits) needed"
        )
    return key


class FrameAuthenticator:
    """Sign and verify frames with one key (see the module docstring)."""

    def __init__(self, key: bytes) -> None:
        if len(key) < MIN_KEY_BYTES:
            raise AuthKeyError(f"auth key of {len(key)} bytes; at least {MIN_KEY_BYTES} needed")
        self._key = bytes(key)

    def mac(self, frame_id: int, authenticated: bytes | bytearray, freshness: int) -> int:
        """The 16-bit truncated MAC of ``authenticated`` bytes of frame ``frame_id``."""
        msg = (
            frame_id.to_bytes(2, "little")
            + bytes(authenticated)
            + (freshness & 0xFFFFFFFFFFFFFFFF).to_bytes(8, "little")
        )
        d = hmac.digest(self._key, msg, "sha256")
        return d[0] | d[1] << 8

    # -- cyclic frames: the mac field follows the bytes it covers (protocol.MAC_OFFSET) ----------
    def sign(self, frame_id: int, data: bytes | bytearray, freshness: int) -> bytes:
        """``data`` of a SAMPLE_REQUEST / DA_COMMAND / LOOP_HEARTBEAT with its mac field set."""
        at = p.MAC_OFFSET[frame_id]
        m = self.mac(frame_id, data[:at], freshness)
        return bytes(data[:at]) + bytes((m & 0xFF, m >> 8)) + bytes(data[at + 2 :])

    def verify(self, frame_id: int, data: bytes | bytearray, freshness: int) -> bool:
        """Whether the mac field of ``data`` is right for ``freshness``."""
        at = p.MAC_OFFSET[frame_id]
        got = data[at] | data[at + 1] << 8
        return hmac.compare_digest(
            got.to_bytes(2, "little"),
            self.mac(frame_id, data[:at], freshness).to_bytes(2, "little"),
        )

    # -- MAINT_REQUEST: the mac takes the session's place (bytes 2..3) -------------------------
    def _maint_mac(self, data: bytes | bytearray, session: int, freshness: int) -> int:
        covered = bytes(data[0:2]) + bytes(data[4:8]) + session.to_bytes(2, "little")
        return self.mac(p.MAINT_REQUEST_ID, covered, freshness)

    def sign_maintenance(self, data: bytes | bytearray, session: int, freshness: int) -> bytes:
        """MAINT_REQUEST ``data`` with bytes 2..3 set to the MAC (session implicit)."""
        m = self._maint_mac(data, session, freshness)
        return bytes(data[0:2]) + bytes((m & 0xFF, m >> 8)) + bytes(data[4:8])

    def verify_maintenance(self, data: bytes | bytearray, session: int, freshness: int) -> bool:
        got = (data[2] | data[3] << 8).to_bytes(2, "little")
        want = self._maint_mac(data, session, freshness).to_bytes(2, "little")
        return hmac.compare_digest(got, want)
