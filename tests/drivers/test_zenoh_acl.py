"""Zenoh across machines: TLS/mTLS, user/password logins and access control (ACL) of ZenohBus.

The rig session is built by virtual-hw's own ``open_bus`` from its ``--zenoh-*`` flags, in this
process (one test starts ``virtual-hw`` itself); the loop and the intruders are separate
processes (this file run as a script, see :func:`node_main`), each with its own throwaway
certificate from a test CA (``openssl``), every one stopped by the ``processes`` fixture.

Barriers, not sleeps: an intruder's frames count as refused only once the rig has seen the
intruder's link come up (:attr:`ZenohBus.linked_peers`: TLS accepted it, so what stops its frames
is the ACL) and, after the intruder sent them, go away again (the rig has then processed
everything that link carried). With the rig's ACL the intruder's zenoh learns of no subscriber
and sends its frames nowhere; a variant tells every peer of the rig's subscription
(:attr:`ZenohBus.has_subscribers` turns true) so that the frames do reach the rig and its
ingress rule must drop them. The control test shows the same intruder's frames arrive at a rig
without ACL, so the ACL tests fail if the ACL lets them through. A refused TLS handshake or
login is seen at once: such a node tries to connect once and fails to open (``--must-link``).
"""

from __future__ import annotations

import argparse
import json
import queue
import shutil
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest

from drivers.host.ports import free_tcp_port
from drivers.zenoh_bus import ZenohBus
from drivers.zenoh_config import access_control_for, make_config

#: generous waits [s]: a loaded 2-core machine can deschedule a process for seconds; every wait
#: ends as soon as its event happens
WAIT_S = 15.0
TAG = {"loop": 1, "intruder": 2, "nocert": 3, "rogue": 4}


# ---- the peer processes ------------------------------------------------------------------------
def node_main(argv: list[str]) -> int:
    """A zenoh bus node driven over stdin/stdout (this file run as a script).

    Prints ``open <zid>`` (or, ``--must-link`` and its link refused, ``refused <why>`` and exits
    3); then ``linked``/``nolink`` (``--link-zid``: a link to that session came up) and
    ``peer``/``nopeer`` (``--wait-peer``: that node's liveliness token was seen). Commands:
    ``send N`` (N frames, id 0x100 + tag, data tag, n & 0xFF, n >> 8; prints ``sent N``),
    ``recv N T`` (waits up to T s for N frames; prints ``got K``), ``matching T`` (waits up to
    T s until zenoh knows a subscriber elsewhere for its frames; prints ``matching`` or
    ``nomatching``). Exits 0 at the end of stdin.
    """
    ap = argparse.ArgumentParser()
    ap.add_argument("--channel", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--node", required=True)
    ap.add_argument("--tag", type=int, required=True)
    ap.add_argument("--bus", default="{}", help="JSON: further ZenohBus keywords")
    ap.add_argument("--link-zid", default=None)
    ap.add_argument("--wait-peer", default=None)
    ap.add_argument("--must-link", action="store_true", help="one connect try, else exit 3")
    ap.add_argument(
        "--can-ini",
        default=None,
        help="open the bus as the loop does: a python-can "
        "config file (section [loop]) through drivers.backends.can_backend.open_bus",
    )
    a = ap.parse_args(argv)
    options = json.loads(a.bus)
    if a.must_link:  # zenoh.open fails unless the (single) first connection succeeds
        options["settings"] = {"connect/timeout_ms": 0, "connect/exit_on_failure": True}
    given = {"channel": a.channel, "connect": a.connect, "node": a.node, **options}
    try:
        if a.can_ini:
            from drivers.backends.can_backend import open_bus

            bus = open_bus(config_file=a.can_ini, context="loop", **given)
        else:
            bus = ZenohBus(**given)
    except can.CanInitializationError as exc:
        print("refused", exc, flush=True)
        return 3
    try:
        print("open", bus.zid, flush=True)
        if a.link_zid:
            deadline = time.monotonic() + WAIT_S
            while a.link_zid not in bus.linked_peers and time.monotonic() < deadline:
                time.sleep(0.01)
            print("linked" if a.link_zid in bus.linked_peers else "nolink", flush=True)
        if a.wait_peer:
            print("peer" if bus.wait_for_peer(WAIT_S, a.wait_peer) else "nopeer", flush=True)
        sent = 0
        for line in sys.stdin:
            cmd, *args = line.split()
            if cmd == "send":
                for _ in range(int(args[0])):
                    data = [a.tag, sent & 0xFF, sent >> 8]
                    bus.send(can.Message(arbitration_id=0x100 + a.tag, data=data))
                    sent += 1
                print("sent", args[0], flush=True)
            elif cmd == "recv":
                n, deadline, got = int(args[0]), time.monotonic() + float(args[1]), 0
                while got < n and (left := deadline - time.monotonic()) > 0:
                    got += bus.recv(left) is not None
                print("got", got, flush=True)
            elif cmd == "matching":
                deadline = time.monotonic() + float(args[0])
                while not bus.has_subscribers and time.monotonic() < deadline:
                    time.sleep(0.01)
                print("matching" if bus.has_subscribers else "nomatching", flush=True)
    finally:
        bus.shutdown()
    return 0


@dataclass
class Node:
    """One :func:`node_main` process: its stdout lines arrive on a queue (reader thread)."""

    proc: subprocess.Popen
    name: str
    lines: queue.Queue[str] = field(default_factory=queue.Queue)
    seen: list[str] = field(default_factory=list)
    zid: str = ""
    refused: str = ""

    def expect(self, *words: str, timeout: float = WAIT_S) -> str:
        """The next stdout line, which must start with one of ``words``."""
        try:
            line = self.lines.get(timeout=timeout)
        except queue.Empty:
            line = "(nothing)"
        if not line.startswith(words):
            raise AssertionError(
                f"{self.name}: expected {words}, got {line!r}; before: {self.seen}"
            )
        return line

    def do(self, command: str, *answers: str) -> str:
        """Send one command; its answer line (which starts with one of ``answers``)."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return self.expect(*answers, timeout=2 * WAIT_S)

    def finish(self) -> int:
        """End of stdin: the node closes its session and exits."""
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        return self.proc.wait(WAIT_S)


def start_node(processes, name: str, **options) -> Node:
    cmd = [sys.executable, __file__]
    for key, value in options.items():
        flag = f"--{key.replace('_', '-')}"
        cmd += [flag] if value is True else [flag, str(value)]
    proc = processes.start(
        cmd,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        bufsize=1,
        timeout_s=3.0,
    )
    node = Node(proc, name)

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            node.seen.append(line.strip())
            node.lines.put(line.strip())

    threading.Thread(target=reader, daemon=True).start()
    first = node.expect("open", "refused")
    node.zid = first.split()[1] if first.startswith("open") else ""
    node.refused = first if first.startswith("refused") else ""
    return node


# ---- throwaway certificates ----------------------------------------------------------------------
def _openssl(*args: str | Path) -> None:
    subprocess.run(["openssl", *map(str, args)], check=True, capture_output=True, timeout=30)


_EC = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
_CA_EXT = (
    "-addext",
    "basicConstraints=critical,CA:TRUE",
    "-addext",
    "keyUsage=critical,keyCertSign",
)
_LEAF_EXT = (
    "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=critical,CA:FALSE\n"
    "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
)


def make_pki(root: Path, ca_name: str, names: dict[str, str]) -> dict[str, dict[str, str]]:
    """A test CA ``ca_name`` and, per ``name -> common name``, a certificate it signed for
    127.0.0.1 and localhost (EC P-256, valid 1 day): ``{name: {"tls_root_ca", "tls_cert",
    "tls_key"}}`` (ZenohBus keywords)."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is needed to make test certificates")
    ca, ca_key = root / f"{ca_name}.pem", root / f"{ca_name}.key"
    _openssl(
        "req",
        "-x509",
        *_EC,
        "-keyout",
        ca_key,
        "-out",
        ca,
        "-days",
        "1",
        "-subj",
        f"/CN={ca_name}",
        *_CA_EXT,
    )
    ext = root / "leaf.ext"
    ext.write_text(_LEAF_EXT)
    out = {}
    for name, cn in names.items():
        cert, key, csr = root / f"{name}.pem", root / f"{name}.key", root / f"{name}.csr"
        _openssl("req", *_EC, "-keyout", key, "-out", csr, "-subj", f"/CN={cn}")
        _openssl(
            "x509",
            "-req",
            "-in",
            csr,
            "-CA",
            ca,
            "-CAkey",
            ca_key,
            "-CAcreateserial",
            "-out",
            cert,
            "-days",
            "1",
            "-extfile",
            ext,
        )
        out[name] = {"tls_root_ca": str(ca), "tls_cert": str(cert), "tls_key": str(key)}
    return out


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, dict[str, str]]:
    root = tmp_path_factory.mktemp("pki")
    cns = {"rig": "rig.lab", "loop": "loop1.lab", "intruder": "intruder.lab"}
    pki = make_pki(root, "rig-test-ca", cns)
    # a certificate with the loop's very name, from a CA the rig does not know
    pki.update(make_pki(root, "rogue-ca", {"rogue": "loop1.lab"}))
    return pki


@pytest.fixture
def rig_id() -> str:
    return f"a{uuid.uuid4().hex[:8]}"


def cli_rig(rig_id: str, endpoint: str, *flags: str) -> ZenohBus:
    """The rig's bus exactly as ``virtual-hw --transport zenoh ...`` opens it."""
    from virtual_hw.cli import parse_args
    from virtual_hw.process import open_bus

    args = parse_args(["--transport", "zenoh", "--endpoint", endpoint, "--rig-id", rig_id, *flags])
    bus = open_bus(args, rig_id)
    assert isinstance(bus, ZenohBus)
    return bus


def tls_flags(files: dict[str, str]) -> list[str]:
    return [
        "--zenoh-tls-ca",
        files["tls_root_ca"],
        "--zenoh-tls-cert",
        files["tls_cert"],
        "--zenoh-tls-key",
        files["tls_key"],
    ]


def drain(bus: ZenohBus, until: int | None = None, timeout: float = WAIT_S) -> list[bytes]:
    """Frames (data) on ``bus``: until ``until`` of them arrived (or ``timeout``), or, with
    ``until=None``, those already queued."""
    got: list[bytes] = []
    deadline = time.monotonic() + timeout
    while until is None or len(got) < until:
        left = 0.0 if until is None else deadline - time.monotonic()
        msg = bus.recv(max(left, 0.0))
        if msg is None:
            break
        got.append(bytes(msg.data))
    return got


def wait_until(cond, timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.fixture
def shutdown() -> Iterator[list[ZenohBus]]:
    buses: list[ZenohBus] = []
    yield buses
    for b in reversed(buses):
        b.shutdown()


# ---- the tests ---------------------------------------------------------------------------------
def told_everyone(rig_id: str, acl: dict) -> dict:
    """``acl`` plus one rule: every peer is told of the rig's subscription to
    ``rig/<id>/can/*``, so an intruder's zenoh does send its frames to the rig (with
    :func:`access_control_for` alone it learns of no subscriber and sends them nowhere), and
    what stops them is the rig's ``put`` rule on ingress."""
    rule = {
        "id": "tell_everyone",
        "permission": "allow",
        "flows": ["egress"],
        "messages": ["declare_subscriber"],
        "key_exprs": [f"rig/{rig_id}/can/*"],
    }
    return {
        **acl,
        "rules": [*acl["rules"], rule],
        "subjects": [*acl["subjects"], {"id": "anyone"}],  # no property: every peer
        "policies": [*acl["policies"], {"rules": ["tell_everyone"], "subjects": ["anyone"]}],
    }


@pytest.mark.parametrize("acl", ["flags", "told-everyone-file"])
def test_only_the_named_loop_may_publish_to_the_rig(
    pki, rig_id, processes, shutdown, tmp_path, acl
):
    """mTLS + ACL. The loop (its TLS settings in a python-can config file, opened as the loop
    opens its bus) gets its frames to the rig and the rig's back. An intruder with a valid
    certificate of the same CA but another common name gets a link and publishes on the loop's
    very key ``rig/<id>/can/loop1`` (and declares its liveliness token): the rig's subscriber
    gets none of it and the intruder hears nothing. A certificate with the loop's common name
    from another CA gets no link.

    ``flags``: the ACL of ``--zenoh-allow-loop/--zenoh-allow-cn``; ``told-everyone-file``: the
    same plus :func:`told_everyone`, as an ``access_control`` section in a ``--zenoh-config``
    file, so the intruder's frames do reach the rig's zenoh and its ingress rule drops them."""
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    if acl == "flags":
        acl_flags = ["--zenoh-allow-loop", "loop1", "--zenoh-allow-cn", "loop1.lab"]
    else:
        section = told_everyone(
            rig_id, access_control_for(rig_id, "loop1", cert_common_names="loop1.lab")
        )
        config = tmp_path / "rig.json5"
        config.write_text("// the rig's ACL\n" + json.dumps({"access_control": section}, indent=1))
        acl_flags = ["--zenoh-config", str(config)]
    rig = cli_rig(rig_id, endpoint, *tls_flags(pki["rig"]), *acl_flags)
    shutdown.append(rig)
    ini = tmp_path / "can.ini"
    ini.write_text(
        "[loop]\ninterface = zenoh\nfollow_reader_priority = false\n"
        + "".join(f"{k} = {v}\n" for k, v in pki["loop"].items())
    )
    common = {"channel": rig_id, "connect": endpoint, "node": "loop1", "link_zid": rig.zid}
    loop = start_node(
        processes, "loop", **common, tag=TAG["loop"], can_ini=ini, wait_peer=f"{rig_id}-rig"
    )
    intruder = start_node(
        processes, "intruder", **common, tag=TAG["intruder"], bus=json.dumps(pki["intruder"])
    )
    rogue = start_node(
        processes,
        "rogue",
        **common,
        tag=TAG["rogue"],
        bus=json.dumps({**pki["rogue"], "tls_root_ca": pki["rig"]["tls_root_ca"]}),
        must_link=True,
    )
    loop.expect("linked")
    loop.expect("peer")  # liveliness passes the ACL both ways
    intruder.expect("linked")  # TLS let it in: what stops its frames below is the ACL
    assert wait_until(lambda: {loop.zid, intruder.zid} <= rig.linked_peers)
    assert rig.wait_for_peer(WAIT_S, "loop1")
    assert "UnknownCA" in rogue.refused, rogue.refused
    if acl == "flags":  # the rig tells it of no subscriber: its zenoh sends its frames nowhere
        assert intruder.do("matching 0.5", "matching", "nomatching") == "nomatching"
    else:  # its zenoh sends them to the rig
        assert intruder.do(f"matching {WAIT_S}", "matching", "nomatching") == "matching"

    intruder.do("send 50", "sent")
    loop.do("send 20", "sent")
    got = drain(rig, until=20)
    assert [g for g in got if g[0] == TAG["loop"]] == [
        bytes([TAG["loop"], n, 0]) for n in range(20)
    ]

    for n in range(5):
        rig.send(can.Message(arbitration_id=0x200, data=[9, n]))
    assert loop.do("recv 5 15", "got") == "got 5"
    assert intruder.do("recv 1 0.5", "got") == "got 0"  # the rig sends it nothing

    assert intruder.finish() == 0
    assert wait_until(lambda: intruder.zid not in rig.linked_peers)  # its link is processed
    got += drain(rig)
    assert not [g for g in got if g[0] != TAG["loop"]], "the intruder's frames reached the rig"
    assert len(got) == 20 and rig.rx_errors == 0
    assert rig.peers == {"loop1"}
    assert loop.finish() == 0


def test_control_tls_without_acl(pki, rig_id, processes, shutdown):
    """The same intruder against a rig with mTLS but no ACL: its frames arrive (so the ACL test
    above can fail). A process without a certificate gets no link at all (mTLS), though the
    same single-try connect succeeds with one."""
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    rig = cli_rig(rig_id, endpoint, *tls_flags(pki["rig"]))
    shutdown.append(rig)
    common = {"channel": rig_id, "connect": endpoint, "node": "loop1", "link_zid": rig.zid}
    intruder = start_node(
        processes,
        "intruder",
        **common,
        tag=TAG["intruder"],
        bus=json.dumps(pki["intruder"]),
        must_link=True,
    )
    no_cert = {"tls_root_ca": pki["loop"]["tls_root_ca"]}
    nocert = start_node(
        processes, "nocert", **common, tag=TAG["nocert"], bus=json.dumps(no_cert), must_link=True
    )
    assert not intruder.refused, intruder.refused
    intruder.expect("linked")
    assert intruder.do(f"matching {WAIT_S}", "matching", "nomatching") == "matching"
    intruder.do("send 20", "sent")
    assert drain(rig, until=20) == [bytes([TAG["intruder"], n, 0]) for n in range(20)]
    assert "CertificateRequired" in nocert.refused, nocert.refused
    assert nocert.proc.wait(WAIT_S) == 3
    assert intruder.finish() == 0


def test_logins_and_acl_over_tcp(tmp_path, rig_id, processes, shutdown):
    """user/password logins (``transport/auth/usrpwd``) + ACL by user name: the loop's frames
    arrive; a valid login with another name links but is refused by the ACL; a wrong password
    gets no link."""
    logins = tmp_path / "logins.txt"
    logins.write_text("loop1:s3cret-loop\nother:s3cret-other\n")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    rig = cli_rig(
        rig_id,
        endpoint,
        "--zenoh-auth-dictionary",
        str(logins),
        "--zenoh-allow-loop",
        "loop1",
        "--zenoh-allow-user",
        "loop1",
    )
    shutdown.append(rig)
    common = {"channel": rig_id, "connect": endpoint, "node": "loop1", "link_zid": rig.zid}

    def login(user: str, password: str) -> str:
        return json.dumps({"user": user, "password": password, "listen": ""})

    loop = start_node(
        processes,
        "loop",
        **common,
        tag=TAG["loop"],
        bus=login("loop1", "s3cret-loop"),
        wait_peer=f"{rig_id}-rig",
    )
    other = start_node(
        processes, "other", **common, tag=TAG["intruder"], bus=login("other", "s3cret-other")
    )
    wrong = start_node(
        processes, "wrong", **common, tag=TAG["nocert"], bus=login("loop1", "guess"), must_link=True
    )
    loop.expect("linked")
    loop.expect("peer")
    other.expect("linked")
    assert other.do("matching 0.5", "matching", "nomatching") == "nomatching"
    assert wrong.refused and wrong.proc.wait(WAIT_S) == 3
    other.do("send 30", "sent")
    loop.do("send 10", "sent")
    got = drain(rig, until=10)
    assert other.finish() == 0
    assert wait_until(lambda: other.zid not in rig.linked_peers)  # its link is processed
    got += drain(rig)
    assert got == [bytes([TAG["loop"], n, 0]) for n in range(10)]
    assert loop.finish() == 0


@pytest.mark.parametrize("loop_acl", [False, True], ids=["loop-without-acl", "loop-with-acl"])
def test_a_listening_loop_relays_for_its_clients_unless_it_has_an_acl(
    pki, rig_id, processes, shutdown, loop_acl
):
    """Zenoh applies an ACL on the node that has it: a loop that also listens, without an ACL of
    its own, forwards the frames of a client that connected to it to the rig, as its own. With
    the loop's own ACL (trusting only the rig's common name) the client's frames stop there."""
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    loop_endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    rig = cli_rig(
        rig_id,
        endpoint,
        *tls_flags(pki["rig"]),
        "--zenoh-allow-loop",
        "loop1",
        "--zenoh-allow-cn",
        "loop1.lab",
    )
    shutdown.append(rig)
    acl = {"acl_node": f"{rig_id}-rig", "acl_cert_common_names": "rig.lab"} if loop_acl else {}
    loop = ZenohBus(
        rig_id, connect=endpoint, listen=loop_endpoint, node="loop1", **pki["loop"], **acl
    )
    shutdown.append(loop)
    assert rig.wait_for_peer(WAIT_S, "loop1") and loop.wait_for_peer(WAIT_S, f"{rig_id}-rig")
    client = start_node(
        processes,
        "client",
        channel=rig_id,
        connect=loop_endpoint,
        node="loop1",  # the loop's key: the rig lets the loop put on no other
        tag=TAG["intruder"],
        link_zid=loop.zid,
        bus=json.dumps({**pki["intruder"], "mode": "client"}),
    )
    client.expect("linked")
    if loop_acl:  # the loop tells it of no subscriber
        assert client.do("matching 0.5", "matching", "nomatching") == "nomatching"
    else:
        assert client.do(f"matching {WAIT_S}", "matching", "nomatching") == "matching"
    client.do("send 5", "sent")
    if not loop_acl:
        assert drain(rig, until=5) == [bytes([TAG["intruder"], n, 0]) for n in range(5)]
    assert client.finish() == 0
    assert wait_until(lambda: client.zid not in loop.linked_peers)  # the loop processed its link
    loop.send(can.Message(arbitration_id=0x101, data=[TAG["loop"], 0, 0]))  # after, same link
    got = drain(rig, until=1)
    assert got == [bytes([TAG["loop"], 0, 0])]


def test_virtual_hw_over_tls_serves_the_named_loop(pki, rig_id, processes, monkeypatch):
    """The README example end to end: ``virtual-hw`` with TLS and ACL flags; the loop through
    ``load_backend("can", interface="zenoh", channel=..., connect=...)`` as ``rig run`` calls
    it, its node name and TLS files in python-can's ``CAN_CONFIG`` environment variable: the rig
    answers (timing probe, a sample)."""
    from drivers.backends import load_backend

    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    cmd = [
        sys.executable,
        "-m",
        "virtual_hw",
        "--transport",
        "zenoh",
        "--endpoint",
        endpoint,
        "--rig-id",
        rig_id,
        "--mode",
        "lockstep",
        *tls_flags(pki["rig"]),
        "--zenoh-allow-loop",
        "loop1",
        "--zenoh-allow-cn",
        "loop1.lab",
    ]
    proc = processes.start(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    log: list[str] = []
    serving = threading.Event()

    def reader() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            log.append(line)
            if "serving on" in line:
                serving.set()

    threading.Thread(target=reader, daemon=True).start()
    assert wait_until(lambda: serving.is_set() or proc.poll() is not None, 60), "".join(log)
    assert serving.is_set(), "".join(log)
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"node": "loop1", **pki["loop"]}))
    be = load_backend(
        "can", interface="zenoh", channel=rig_id, endpoint=endpoint, open_timeout_s=WAIT_S
    )
    try:
        be.open()
        assert be.timing == "lockstep"
        be.request_sample(0.001)
        sample = be.read_sample(WAIT_S)
        assert sample is not None and sample.seq == 1
    finally:
        be.close()


# ---- option checks (no network) ----------------------------------------------------------------
def test_tls_options_are_checked(pki, tmp_path):
    rig, loop = pki["rig"], pki["loop"]
    tls_ep = ["tls/127.0.0.1:1"]
    cfg = make_config(listen=tls_ep, **rig)
    key = "transport/link/tls"
    assert json.loads(cfg.get_json(f"{key}/enable_mtls")) is True
    assert json.loads(cfg.get_json(f"{key}/listen_certificate")) == rig["tls_cert"]
    assert json.loads(cfg.get_json(f"{key}/connect_private_key")) == rig["tls_key"]
    assert json.loads(cfg.get_json(f"{key}/root_ca_certificate")) == rig["tls_root_ca"]
    assert json.loads(make_config(connect=tls_ep, **loop).get_json("listen/endpoints")) == []
    with pytest.raises(ValueError, match="needs tls_root_ca"):
        make_config(connect=tls_ep, tls_cert=loop["tls_cert"], tls_key=loop["tls_key"])
    with pytest.raises(ValueError, match="needs tls_cert and tls_key"):
        make_config(listen=tls_ep, tls_root_ca=rig["tls_root_ca"])
    with pytest.raises(ValueError, match="go together"):
        make_config(listen=tls_ep, tls_root_ca=rig["tls_root_ca"], tls_cert=rig["tls_cert"])
    with pytest.raises(ValueError, match=r"mTLS to .* needs tls_cert"):
        make_config(connect=tls_ep, tls_root_ca=rig["tls_root_ca"], tls_mtls=True)
    with pytest.raises(ValueError, match="plain TCP"):
        make_config(connect=["tcp/127.0.0.1:1"], **loop)
    with pytest.raises(ValueError, match=r"tls_key = .*no such file"):
        make_config(listen=tls_ep, **{**rig, "tls_key": str(tmp_path / "missing.key")})
    with pytest.raises(ValueError, match="not a PEM private key"):
        make_config(listen=tls_ep, **{**rig, "tls_key": rig["tls_cert"]})
    with pytest.raises(ValueError, match="not a PEM certificate"):
        make_config(listen=tls_ep, **{**rig, "tls_root_ca": rig["tls_key"]})
    encrypted = tmp_path / "enc.key"
    encrypted.write_text("-----BEGIN ENCRYPTED PRIVATE KEY-----\nAAAA\n")
    with pytest.raises(ValueError, match="encrypted key"):
        make_config(listen=tls_ep, **{**rig, "tls_key": str(encrypted)})
    # a node's certificate with another node's key: every handshake failed, said by neither side
    with pytest.raises(ValueError, match=r"tls_key = .* is not the private key of tls_cert"):
        make_config(connect=tls_ep, **{**loop, "tls_key": rig["tls_key"]})


def test_acl_options_are_checked(pki, tmp_path):
    rig = pki["rig"]
    acl = access_control_for("r1", "loop1", cert_common_names="loop1.lab,loop1b.lab")
    assert acl["subjects"] == [{"id": "loop1", "cert_common_names": ["loop1.lab", "loop1b.lab"]}]
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    puts_in = [r for r in acl["rules"] if r["flows"] == ["ingress"] and "put" in r["messages"]]
    assert [r["key_exprs"] for r in puts_in] == [["rig/r1/can/loop1"]]
    with pytest.raises(ValueError, match="needs the peer's identity"):
        access_control_for("r1", "loop1")
    with pytest.raises(ValueError, match="acl_node"):
        access_control_for("r1", "loop/1", usernames="x")
    tls_ep = ["tls/127.0.0.1:1"]
    with pytest.raises(ValueError, match="only with mTLS"):
        make_config(listen=tls_ep, **rig, tls_mtls=False, access_control=acl)
    with pytest.raises(ValueError, match="no link is tls"):
        make_config(listen=["tcp/127.0.0.1:1"], access_control=acl)
    users = access_control_for("r1", "loop1", usernames=["loop1"])
    with pytest.raises(ValueError, match="auth_dictionary"):
        make_config(access_control=users)
    # as a JSON5 file or text
    path = tmp_path / "acl.json5"
    path.write_text("// the rig's ACL\n" + json.dumps(acl))
    for given in (str(path), json.dumps(acl)):
        cfg = make_config(listen=tls_ep, **rig, access_control=given)
        (subject,) = json.loads(cfg.get_json("access_control"))["subjects"]
        assert subject["cert_common_names"] == ["loop1.lab", "loop1b.lab"]
    with pytest.raises(ValueError, match="access_control"):
        make_config(access_control=str(tmp_path / "none.json5"))
    with pytest.raises(ValueError, match="not both"):
        ZenohBus("r1", access_control=acl, acl_node="loop1", acl_usernames="u")
    with pytest.raises(ValueError, match="need acl_node"):
        ZenohBus("r1", acl_cert_common_names="loop1.lab")


def test_login_and_settings_are_checked(tmp_path):
    with pytest.raises(ValueError, match="both user and password"):
        make_config(user="loop1")
    with pytest.raises(ValueError) as err:
        make_config(user="loop1", password="hunter2", settings={"transport/auth/usrpwd/x": 1})
    assert "hunter2" not in str(err.value)
    with pytest.raises(ValueError, match="auth_dictionary"):
        make_config(auth_dictionary=str(tmp_path / "none.txt"))
    cfg = make_config(
        settings={"transport/link/tx/queue/congestion_control/drop/wait_before_drop": 7}
    )
    assert (
        json.loads(cfg.get_json("transport/link/tx/queue/congestion_control/drop/wait_before_drop"))
        == 7
    )


def test_zenoh_config_file_is_the_base(tmp_path, pki):
    """``--zenoh-config`` / ``zenoh_config``: a zenoh JSON5 file under the explicit settings; its
    connect endpoints stay unless given."""
    rig = pki["rig"]
    f = tmp_path / "rig.json5"
    f.write_text(
        "{ // TLS from the file\n connect: {endpoints: ['tls/127.0.0.1:9']},\n"
        f" transport: {{link: {{tls: {{root_ca_certificate: '{rig['tls_root_ca']}',"
        f" connect_certificate: '{rig['tls_cert']}', connect_private_key: '{rig['tls_key']}',"
        " enable_mtls: true}}, auth: {usrpwd: {user: 'rig', password: 'pw'}}},\n}\n"
    )
    from virtual_hw.cli import parse_args
    from virtual_hw.process import ZENOH_TX_SETTINGS, zenoh_security

    args = parse_args(
        [
            "--zenoh-config",
            str(f),
            "--zenoh-allow-loop",
            "l1",
            "--zenoh-allow-cn",
            "l1.lab",
            "--zenoh-allow-cn",
            "x",
        ]
    )
    opts = zenoh_security(args)
    assert opts == {
        "zenoh_config": str(f),
        "acl_node": "l1",
        "acl_cert_common_names": ["l1.lab", "x"],
    }
    cfg = make_config(config_file=opts["zenoh_config"], settings=ZENOH_TX_SETTINGS, lease_ms=700)
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tls/127.0.0.1:9"]
    assert json.loads(cfg.get_json("listen/endpoints")) == []  # TLS on: no plain-TCP listener
    assert json.loads(cfg.get_json("transport/auth/usrpwd/user")) == "rig"
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 700
    assert json.loads(cfg.get_json("transport/link/tx/queue/size/real_time")) == 16
    bad = tmp_path / "bad.json5"
    bad.write_text("{ transport: { nonsense: 1 } }")
    with pytest.raises(ValueError, match="refused"):
        make_config(config_file=str(bad))


if __name__ == "__main__":
    sys.exit(node_main(sys.argv[1:]))


def test_virtual_hw_access_control_flags_that_cannot_work_are_said_by_flag(tmp_path):
    """A loop's certificate name without its node was said with the bus's keywords
    (acl_cert_common_names/... need acl_node); a login the dictionary does not hold was taken."""
    from virtual_hw.cli import parse_args
    from virtual_hw.process import zenoh_security

    base = ["--transport", "zenoh", "--endpoint", "tcp/127.0.0.1:1"]
    with pytest.raises(ValueError, match=r"give --zenoh-allow-loop NODE too"):
        zenoh_security(parse_args([*base, "--zenoh-allow-cn", "loop1.lab"]))
    logins = tmp_path / "logins.txt"
    logins.write_text("loop1:s3cret\n")
    flags = [*base, "--zenoh-auth-dictionary", str(logins), "--zenoh-allow-loop", "loop1"]
    with pytest.raises(ValueError, match=r"--zenoh-allow-user loop9: no such login .* loop1\)"):
        zenoh_security(parse_args([*flags, "--zenoh-allow-user", "loop9"]))
    assert zenoh_security(parse_args([*flags, "--zenoh-allow-user", "loop1"]))["acl_usernames"]
