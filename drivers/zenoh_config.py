"""Zenoh session configuration of the rig's carrier (:class:`drivers.zenoh_bus.ZenohBus`) and of the
run telemetry: zenoh >= 1.0 configuration keys, explicit endpoints, no multicast scouting.

Session settings (zenoh >= 1.0 configuration keys):

- ``mode`` = ``"peer"`` (or ``"router"``/``"client"`` when asked);
- ``connect/endpoints`` and ``listen/endpoints`` are explicit. Without ``listen`` the node listens
  on ``tcp/127.0.0.1:0`` (loopback, any free port) so that gossip can mesh three or more nodes
  without leaving the machine; nothing listens on a routable interface unless told to;
- ``scouting/multicast/enabled`` = ``false`` unless ``multicast_scouting=True`` (gossip over the
  established links stays on);
- ``transport/link/tx/lease`` = ``lease_ms`` (default 1000 ms) and ``transport/link/tx/keep_alive``
  = ``keep_alive`` (default 4 keep-alives per lease): a hung or dead peer's link expires, and its
  liveliness token disappears, within about 1 s;
- ``transport/link/tx/queue/size/real_time`` = ``tx_queue`` (default 16 batches, zenoh's maximum;
  zenoh's default is 2): the bus publishes at ``Priority.REAL_TIME``, and a burst of three frames
  (the rig's AD_SAMPLE + SAMPLE_META + RIG_HEARTBEAT) made the third ``send`` wait ~0.1 ms for
  zenoh's tx thread with 2 batches (with ``DROP``: lost it when that thread was not scheduled
  within 1 ms), ~3 us with 16.

Across machines (zenoh's own TLS, logins and access control; README "Zenoh across machines").
The defaults above keep every node on loopback; a rig reached over a network listens on a
``tls/<addr>:<port>`` endpoint and the loop connects to it::

    rig  = can.Bus(interface="zenoh", channel="rig1", node="rig1-rig",
                   listen="tls/0.0.0.0:7447", tls_root_ca="ca.pem",
                   tls_cert="rig.pem", tls_key="rig.key",
                   acl_node="loop1", acl_cert_common_names="loop1.lab")
    loop = can.Bus(interface="zenoh", channel="rig1", node="loop1",
                   connect="tls/rig.lab:7447", tls_root_ca="ca.pem",
                   tls_cert="loop1.pem", tls_key="loop1.key")

- ``tls_root_ca``, ``tls_cert``, ``tls_key`` (PEM files; the key unencrypted) fill
  ``transport/link/tls`` (``root_ca_certificate``, ``listen_``/``connect_certificate`` and
  ``_private_key``); ``tls_mtls`` (``enable_mtls``) is on whenever a certificate is given, so
  each side must show a certificate of the CA; ``tls_verify_name`` (``verify_name_on_connect``,
  zenoh's default on) checks that the rig's certificate names the host in ``connect``.
- ``user``/``password`` (``transport/auth/usrpwd``) log this node in; ``auth_dictionary`` (a
  file of ``user:password`` lines) is what a node accepts. Without TLS the frames themselves
  still travel in clear.
- ``acl_node`` + ``acl_cert_common_names`` and/or ``acl_usernames`` enable zenoh's
  ``access_control`` (:func:`access_control_for`): default deny, and only the subject with that
  certificate common name (needs mTLS) or login may ``put`` on ``rig/<channel>/can/<acl_node>``,
  declare its liveliness token and subscriptions, and be sent this node's frames. Any other
  peer's frames are dropped by zenoh before they reach the subscriber, even on the trusted
  node's key; it is told of no subscription and sent nothing. ``access_control`` takes a whole
  hand-written section instead (mapping, JSON5 text or file).
- ``zenoh_config`` (or ``config_file``) is a zenoh JSON5 configuration file applied first;
  ``settings`` (key path -> value) over it; then the keywords above, then the session settings.
- With TLS configured a node opens no plain ``tcp/127.0.0.1:0`` listener unless ``listen``
  names one. Options that cannot work raise ``ValueError`` before zenoh starts: a ``tls/``
  endpoint without the needed certificate, key or CA; certificates but no ``tls/`` endpoint;
  a missing or non-PEM file; an ACL on common names without mTLS or on user names without
  ``auth_dictionary``; a user without a password.

Zenoh enforces the ACL on the node that has it, on each link: a node without an ACL that others
can connect to forwards for its clients. So the loop connects and listens on nothing (the
default with TLS), or has an ACL of its own (``acl_node=<the rig's node>``, the rig's common
name).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

from drivers.host.ports import is_host_port

__all__ = [
    "access_control_for",
    "as_bool",
    "check_endpoint",
    "key_chunk",
    "make_config",
    "parse_endpoints",
]

_FORBIDDEN = set("/*$#?")  # not allowed in a zenoh key chunk


def parse_endpoints(value: str | Sequence[str] | None) -> list[str] | None:
    """``"a,b"`` or ``["a", "b"]`` -> ``["a", "b"]`` (python-can config files give strings)."""
    if value is None:
        return None
    if isinstance(value, str):
        return [v.strip() for v in value.split(",") if v.strip()]
    return [str(v) for v in value]


_ENDPOINT = re.compile(r"(?P<proto>[a-z0-9-]+)/(?P<addr>[^?#]+)(?:[?#].*)?")
#: locator protocols whose address is HOST:PORT
_HOST_PORT = frozenset({"tcp", "udp", "tls", "quic", "ws"})


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """``endpoint`` if it is a zenoh locator, ``<protocol>/<address>`` (HOST:PORT with a port
    1..65535 for tcp, udp, tls, quic, ws), else ``ValueError`` naming it (checked before zenoh
    starts: zenoh itself only checks the ``/``, and its message carries its source paths)."""
    m = _ENDPOINT.fullmatch(endpoint.strip()) if isinstance(endpoint, str) else None
    ok = m is not None
    if ok and m["proto"] in _HOST_PORT:
        ok = is_host_port(m["addr"])
    if not ok:
        port = m["addr"].rpartition(":")[2] if m is not None else ""
        why = (
            f": its port {port} is not one of 1..65535 (zenoh needs the port to listen on or "
            "connect to; rig run picks a free one when --endpoint is not given)"
            if port.isdigit()
            else ": <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
        )
        raise ValueError(f"{what} = {endpoint!r} is not a zenoh endpoint{why}")
    return endpoint


def as_bool(value: Any) -> bool:
    if isinstance(value, str):
        return value.strip().lower() in ("1", "true", "yes", "on")
    return bool(value)


def key_chunk(name: str, value: str) -> str:
    if not value or _FORBIDDEN & set(value):
        raise ValueError(f"{name} = {value!r} must be one non-empty key chunk (no / * $ # ?)")
    return value


#: zenoh 1.x TLS settings (``transport/link/tls/...``): the node's own certificate and key are
#: used both for listening (server side) and for connecting (client side, mTLS)
_TLS = "transport/link/tls"
_TLS_FILES = {  # zenoh key -> (what the file holds, the keyword that sets it)
    "root_ca_certificate": ("certificate", "tls_root_ca"),
    "listen_certificate": ("certificate", "tls_cert"),
    "connect_certificate": ("certificate", "tls_cert"),
    "listen_private_key": ("private key", "tls_key"),
    "connect_private_key": ("private key", "tls_key"),
}
_SECURE_PROTOCOLS = ("tls/", "quic/")

#: what :func:`access_control_for` lets the one trusted peer and this node exchange on the rig's
#: ``can/*`` and ``alive/*`` keys, besides frames and liveliness tokens: subscriptions and the
#: liveliness history query and its replies
_ACL_INTEREST = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "reply")


def _strings(name: str, value: str | Sequence[str] | None) -> list[str]:
    """``"a,b"`` or ``["a", "b"]`` -> ``["a", "b"]``; ``ValueError`` on an empty entry."""
    out = parse_endpoints(value) or []
    for v in out:
        if not v or v != v.strip():
            raise ValueError(f"{name} = {value!r}: empty or padded entry {v!r}")
    return out


def _path(option: str, value: str) -> str:
    """``value`` (``~`` expanded) as an absolute path; ``ValueError`` if it is not a file."""
    path = os.path.abspath(os.path.expanduser(str(value)))
    if not os.path.isfile(path):
        raise ValueError(f"{option} = {value!r}: no such file")
    return path


def _check_key_pair(cert: str, key: str) -> None:
    """``ValueError`` unless the private key ``key`` belongs to the certificate ``cert`` (a node
    with another's key would only fail its TLS handshakes, said by neither side: checked here,
    with Python's own TLS, before zenoh starts). Files that are not PEM are left to
    :func:`_check_pem`'s message."""
    import ssl

    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT).load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        if "KEY_VALUES_MISMATCH" in str(exc) or "key values mismatch" in str(exc):
            raise ValueError(
                f"tls_key = {key!r} is not the private key of tls_cert = {cert!r} (this "
                "node's certificate and its own key go together)"
            ) from None
    except OSError:
        pass


def _check_pem(option: str, path: str, kind: str) -> None:
    """``ValueError`` unless ``path`` is a readable PEM file holding a ``kind`` (certificate or
    unencrypted private key, the forms zenoh's TLS link loads)."""
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            text = f.read(1 << 20)
    except OSError as exc:
        raise ValueError(f"{option} = {path!r}: cannot read it ({exc.strerror or exc})") from exc
    if kind == "certificate":
        ok = "-----BEGIN CERTIFICATE-----" in text
    else:
        if "ENCRYPTED PRIVATE KEY" in text or "Proc-Type: 4,ENCRYPTED" in text:
            raise ValueError(f"{option} = {path!r}: an encrypted key (zenoh needs it unencrypted)")
        ok = re.search(r"-----BEGIN (RSA |EC )?PRIVATE KEY-----", text) is not None
    if not ok:
        raise ValueError(f"{option} = {path!r} is not a PEM {kind} file")


def _get(cfg: Any, key: str) -> Any:
    return json.loads(cfg.get_json(key))


def _insert(cfg: Any, key: str, value: Any, what: str | None = None, secret: bool = False) -> None:
    """``cfg[key] = value`` (JSON-able); ``ValueError`` naming ``what`` (and the value unless
    ``secret``) if zenoh refuses it."""
    try:
        cfg.insert_json5(key, value if isinstance(value, _Json5) else json.dumps(value))
    except Exception as exc:  # zenoh.ZError: unknown key, wrong type, bad value
        shown = "(hidden)" if secret else repr(value)
        why = re.sub(r" at /\S+\.rs:\d+(?::\d+)?", "", str(exc))  # zenoh's own source paths
        raise ValueError(f"{what or key} = {shown}: zenoh refused it ({why})") from exc


class _Json5(str):
    """A JSON5 text given as is to ``insert_json5``."""


def _modeparse_endpoints(value: Any, mode: str) -> list[str]:
    """``listen/endpoints`` or ``connect/endpoints``: a list, or a per-mode map of lists."""
    if isinstance(value, dict):
        value = value.get(mode) or []
    return [str(v) for v in value or []]


def access_control_for(
    channel: str,
    node: str,
    *,
    cert_common_names: str | Sequence[str] | None = None,
    usernames: str | Sequence[str] | None = None,
) -> dict[str, Any]:
    """The ``access_control`` section that lets one authenticated peer, and nobody else, put
    frames on this node's rig: ``put`` arrives from it only on ``rig/<channel>/can/<node>``.

    The peer is the subject whose TLS certificate common name is one of ``cert_common_names``
    and/or (both given: and) whose user/password login is one of ``usernames``. Everything else
    is denied (``default_permission: "deny"``), for every other peer on every key: its frames,
    liveliness tokens and subscriptions are dropped, and it is sent nothing. The trusted peer
    may also declare its liveliness token ``rig/<channel>/alive/<node>``, subscribe to
    ``rig/<channel>/can/*`` and ``rig/<channel>/alive/*``, and is sent this node's frames and
    liveliness.
    """
    channel = key_chunk("channel", channel)
    node = key_chunk("acl_node", node)
    cns = _strings("acl_cert_common_names", cert_common_names)
    users = _strings("acl_usernames", usernames)
    if not cns and not users:
        raise ValueError(
            f"acl_node = {node!r} needs the peer's identity: acl_cert_common_names (mTLS) "
            "and/or acl_usernames (user/password login); without one anybody would pass"
        )
    can_keys, alive_keys = f"rig/{channel}/can/*", f"rig/{channel}/alive/*"

    def rule(rule_id: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict:
        return {
            "id": rule_id,
            "permission": "allow",
            "flows": [flow],
            "messages": list(messages),
            "key_exprs": list(keys),
        }

    rules = [
        rule("frames_in", "ingress", ["put"], [f"rig/{channel}/can/{node}"]),
        rule("token_in", "ingress", ["liveliness_token"], [f"rig/{channel}/alive/{node}"]),
        rule("interest_in", "ingress", _ACL_INTEREST, [can_keys, alive_keys]),
        rule("frames_out", "egress", ["put"], [can_keys]),
        rule("token_out", "egress", ["liveliness_token"], [alive_keys]),
        rule("interest_out", "egress", _ACL_INTEREST, [can_keys, alive_keys]),
    ]
    subject: dict[str, Any] = {"id": node}
    if cns:
        subject["cert_common_names"] = cns
    if users:
        subject["usernames"] = users
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [subject],
        "policies": [{"rules": [r["id"] for r in rules], "subjects": [node]}],
    }


def _access_control_json5(value: Mapping[str, Any] | str) -> Any:
    """``access_control`` given as a mapping, a JSON5 text or the path of a JSON5 file."""
    if isinstance(value, Mapping):
        return dict(value)
    text = str(value).strip()
    if not text.startswith("{"):
        path = _path("access_control", text)
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as exc:
            raise ValueError(f"access_control = {value!r}: cannot read it ({exc})") from exc
    return _Json5(text)


def _check_security(cfg: Any) -> None:
    """Refuse a session config whose TLS, login or ACL settings cannot do what they promise."""
    mode = _get(cfg, "mode") or "peer"
    listen = _modeparse_endpoints(_get(cfg, "listen/endpoints"), mode)
    connect = _modeparse_endpoints(_get(cfg, "connect/endpoints"), mode)
    tls_listen = [e for e in listen if e.startswith(_SECURE_PROTOCOLS)]
    tls_connect = [e for e in connect if e.startswith(_SECURE_PROTOCOLS)]
    tls = {k: _get(cfg, f"{_TLS}/{k}") for k in (*_TLS_FILES, "enable_mtls")}
    for key, (kind, keyword) in _TLS_FILES.items():
        if tls[key]:
            _check_pem(f"{keyword} ({_TLS}/{key})", str(tls[key]), kind)
    if any(tls[k] for k in _TLS_FILES) and not (tls_listen or tls_connect):
        raise ValueError(
            "TLS certificates are configured but no endpoint is tls/... (or quic/...): every "
            f"link would be plain TCP (listen {listen}, connect {connect})"
        )
    if tls_listen and not (tls["listen_certificate"] and tls["listen_private_key"]):
        raise ValueError(f"listening on {tls_listen} needs tls_cert and tls_key (own cert, key)")
    if tls_connect and not tls["root_ca_certificate"]:
        raise ValueError(f"connecting to {tls_connect} needs tls_root_ca (the CA of the peers)")
    if tls["enable_mtls"]:
        if tls_listen and not tls["root_ca_certificate"]:
            raise ValueError("mTLS needs tls_root_ca to verify the certificates of the peers")
        if tls_connect and not (tls["connect_certificate"] and tls["connect_private_key"]):
            raise ValueError(f"mTLS to {tls_connect} needs tls_cert and tls_key (own cert, key)")
    usrpwd = _get(cfg, "transport/auth/usrpwd")
    if bool(usrpwd.get("user")) != bool(usrpwd.get("password")):
        raise ValueError("user/password login needs both user and password")
    if usrpwd.get("dictionary_file"):
        _path("auth_dictionary", usrpwd["dictionary_file"])
    acl = _get(cfg, "access_control")
    if not acl.get("enabled"):
        return
    subjects = acl.get("subjects") or []
    if any(s.get("cert_common_names") for s in subjects):
        if not (tls_listen or tls_connect):
            raise ValueError(
                "access_control names cert_common_names but no link is tls/...: no peer has one"
            )
        if tls_listen and not tls["enable_mtls"]:
            raise ValueError(
                "access_control names cert_common_names: a peer that connects to this node "
                "shows its certificate only with mTLS (tls_mtls=True, tls_root_ca)"
            )
    if any(s.get("usernames") for s in subjects) and not usrpwd.get("dictionary_file"):
        raise ValueError(
            "access_control names usernames: this node checks logins only with auth_dictionary"
        )


def make_config(
    *,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    mode: str = "peer",
    multicast_scouting: bool = False,
    lease_ms: int = 1000,
    keep_alive: int = 4,
    tx_queue: int = 16,
    config_file: str | None = None,
    config_json5: str | None = None,
    settings: Mapping[str, Any] | None = None,
    tls_root_ca: str | None = None,
    tls_cert: str | None = None,
    tls_key: str | None = None,
    tls_mtls: bool | None = None,
    tls_verify_name: bool | None = None,
    user: str | None = None,
    password: str | None = None,
    auth_dictionary: str | None = None,
    access_control: Mapping[str, Any] | str | None = None,
) -> Any:
    """A ``zenoh.Config`` with explicit endpoints, scouting and lease (see the module docstring).

    Applied in this order, a later one winning: ``config_file`` or ``config_json5`` (a whole
    zenoh JSON5 configuration), ``settings`` (zenoh key path -> JSON value, e.g.
    ``{"transport/link/tx/lease": 1000}``), the TLS/login/ACL keywords, then the session
    keywords. ``connect=None`` keeps the file's ``connect`` endpoints; ``listen=None`` keeps the
    file's ``listen`` endpoints, else is ``tcp/127.0.0.1:0`` (none in ``client`` mode or when TLS
    is configured: no plain-TCP way in). Security keywords (``ValueError`` when they cannot work,
    e.g. a ``tls/`` endpoint without a certificate, a missing or non-PEM file):

    - ``tls_root_ca``: PEM file of the CA that signed the peers' certificates;
    - ``tls_cert``, ``tls_key``: this node's PEM certificate and unencrypted private key, for
      both listening and connecting;
    - ``tls_mtls``: mutual TLS, each side checks the other's certificate (default: on when
      ``tls_cert`` is given);
    - ``tls_verify_name``: check that the certificate of a peer we connect to names the host of
      the endpoint (default zenoh's: on);
    - ``user``, ``password``: this node's user/password login; ``auth_dictionary``: file of
      ``user:password`` lines that this node accepts;
    - ``access_control``: zenoh's ``access_control`` section as a mapping, JSON5 text or JSON5
      file (e.g. from :func:`access_control_for`).
    """
    import zenoh

    if config_file and config_json5:
        raise ValueError("give config_file or config_json5, not both")
    if config_file:
        path = _path("config_file", config_file)
        try:
            cfg = zenoh.Config.from_file(path)
        except Exception as exc:  # zenoh.ZError: JSON5 syntax, unknown key, bad value
            raise ValueError(f"zenoh config file {config_file!r} refused: {exc}") from exc
    elif config_json5:
        cfg = zenoh.Config.from_json5(config_json5)
    else:
        cfg = zenoh.Config()
    if mode not in ("peer", "router", "client"):
        raise ValueError(f"mode = {mode!r} must be 'peer', 'router' or 'client'")
    if not (50 <= int(lease_ms) <= 3_600_000):
        raise ValueError(f"lease_ms = {lease_ms!r} must satisfy 50 <= lease_ms <= 3600000")
    if not (1 <= int(keep_alive) <= 100):
        raise ValueError(f"keep_alive = {keep_alive!r} must satisfy 1 <= keep_alive <= 100")
    if not (1 <= int(tx_queue) <= 16):
        raise ValueError(f"tx_queue = {tx_queue!r} must satisfy 1 <= tx_queue <= 16 (batches)")
    for key, value in (settings or {}).items():
        _insert(cfg, str(key), value)
    if tls_root_ca is not None:
        _insert(cfg, f"{_TLS}/root_ca_certificate", _path("tls_root_ca", tls_root_ca))
    if (tls_cert is None) != (tls_key is None):
        raise ValueError("tls_cert and tls_key go together (this node's certificate and key)")
    if tls_cert is not None and tls_key is not None:
        cert, key = _path("tls_cert", tls_cert), _path("tls_key", tls_key)
        _check_key_pair(cert, key)
        for side in ("listen", "connect"):
            _insert(cfg, f"{_TLS}/{side}_certificate", cert)
            _insert(cfg, f"{_TLS}/{side}_private_key", key)
    if tls_mtls is None and tls_cert is not None:
        tls_mtls = True
    if tls_mtls is not None:
        _insert(cfg, f"{_TLS}/enable_mtls", bool(tls_mtls))
    if tls_verify_name is not None:
        _insert(cfg, f"{_TLS}/verify_name_on_connect", bool(tls_verify_name))
    if user is not None:
        _insert(cfg, "transport/auth/usrpwd/user", str(user))
    if password is not None:
        _insert(cfg, "transport/auth/usrpwd/password", str(password), "password", secret=True)
    if auth_dictionary is not None:
        path = _path("auth_dictionary", auth_dictionary)
        _insert(cfg, "transport/auth/usrpwd/dictionary_file", path)
    if access_control is not None:
        _insert(cfg, "access_control", _access_control_json5(access_control), "access_control")
    _insert(cfg, "mode", mode)
    if connect is not None:
        _insert(cfg, "connect/endpoints", list(connect))
    default_listen = _get(zenoh.Config(), "listen/endpoints")
    if listen is None and _get(cfg, "listen/endpoints") == default_listen:
        tls_on = any(_get(cfg, f"{_TLS}/{k}") for k in _TLS_FILES)
        listen = [] if mode == "client" or tls_on else ["tcp/127.0.0.1:0"]
    if listen is not None:
        _insert(cfg, "listen/endpoints", list(listen))
    _insert(cfg, "scouting/multicast/enabled", bool(multicast_scouting))
    _insert(cfg, "transport/link/tx/lease", int(lease_ms))
    _insert(cfg, "transport/link/tx/keep_alive", int(keep_alive))
    _insert(cfg, "transport/link/tx/queue/size/real_time", int(tx_queue))
    _check_security(cfg)
    return cfg
