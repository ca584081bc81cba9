"""drivers.secoc: key files, MACs and their freshness."""

from __future__ import annotations

import os

import pytest

from drivers import protocol as p
from drivers.backends.session import LoopSession
from drivers.errors import AuthKeyError
from drivers.secoc import FrameAuthenticator, load_key

KEY = bytes(range(32))


def _key_file(tmp_path, text: str, mode: int = 0o600):
    f = tmp_path / "rig.key"
    f.write_text(text)
    os.chmod(f, mode)
    return f


def test_load_key(tmp_path):
    assert load_key(_key_file(tmp_path, KEY.hex() + "\n")) == KEY
    for text, mode, why in [
        (KEY.hex(), 0o644, "readable by group or others"),
        ("zz" * 16, 0o600, "not hex"),
        ("00" * 8, 0o600, "at least 16"),
    ]:
        with pytest.raises(AuthKeyError, match=why):
            load_key(_key_file(tmp_path, text, mode))
    with pytest.raises(AuthKeyError, match="cannot read"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(AuthKeyError, match="not a regular file"):
        load_key(tmp_path)


def test_sign_and_verify_with_freshness():
    auth = FrameAuthenticator(KEY)
    fid, data = p.encode_payload(p.DaCommand(3, (100, 200), 0, 0x1234))
    signed = auth.sign(fid, data, 19)
    assert signed[:6] == data[:6] and signed[6:] != b"\0\0"
    assert auth.verify(fid, signed, 19)
    assert not auth.verify(fid, signed, 19 + 16)  # a replay 16 cycles later
    assert not FrameAuthenticator(bytes(16)).verify(fid, signed, 19)  # another key
    for i in range(48):  # any bit of the covered payload
        bad = (int.from_bytes(signed, "little") ^ (1 << i)).to_bytes(8, "little")
        assert not auth.verify(fid, bad, 19)
    assert p.decode_payload(fid, signed).mac == int.from_bytes(signed[6:], "little")


def test_the_loop_session_signs_what_the_rig_checks():
    auth = FrameAuthenticator(KEY)
    s = LoopSession(session=0x0ABC, auth=auth)
    req = s.encode(s.request(0.004))
    assert auth.verify(p.SAMPLE_REQUEST_ID, req.data, 0)
    hb = s.encode(s.heartbeat())
    assert auth.verify(p.LOOP_HEARTBEAT_ID, hb.data, 1)
    m = s.encode(p.MaintenanceRequest(p.MaintOp.HOLD_JOINT, 1, 0.5, 2, s.session))
    assert m.data[2:4] != (0x0ABC).to_bytes(2, "little")  # the MAC takes the session's place
    assert auth.verify_maintenance(m.data, 0x0ABC, 0)
    ping = s.encode(p.MaintenanceRequest(p.MaintOp.PING, 0, 0.0, 3, s.session))
    assert ping.data[2:4] == (0x0ABC).to_bytes(2, "little")  # read-only: not signed
    plain = LoopSession(session=0x0ABC).encode(p.DaCommand(0, (1, 2), 0, 0x0ABC))
    assert plain.data[6:8] == b"\0\0"  # authentication off: mac = 0
