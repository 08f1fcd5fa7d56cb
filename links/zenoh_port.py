"""The pub/sub port: one Zenoh session, peer mode, explicit loopback endpoints.

Multicast scouting is disabled in every configuration this module builds;
peers find each other through the endpoints they are given (the gateway
listens, the others connect and also listen on their own endpoint so that
Zenoh's gossip can mesh them). Samples cross from Zenoh's threads into the
loop through ``ThreadBridge``.

Security (README, "Security"; each part optional, all three in the demo):

* ``[zenoh.tls]``: every endpoint is ``tls/...``; a listener presents its
  certificate, a connecting peer checks it against ``root_ca_certificate``
  and, with ``mutual`` (the default), presents its own, which the listener
  checks too. Nothing is in the clear: a ``tcp/`` endpoint beside TLS is
  refused.
* ``[zenoh.auth]``: Zenoh's user/password authentication. A peer presents
  ``user`` and the password of ``password_file`` on every link it opens; a
  listener admits only the users of its ``dictionary_file``.
* ``[zenoh.access]``: Zenoh's access control, enforced by each process on
  what it receives. ``users`` are the peers it talks to at all (anyone else
  gets nothing, in or out); ``publishers`` names, per key expression, the
  only users whose publications on it are let in. A peer is named both by
  its user (known on links it opened to us) and by its certificate's common
  name (known on links either way, under mutual TLS); a publication is
  refused if either names someone without the right.

Zenoh peers do not forward for each other, so the access control of the
process that consumes a key is the one that guards it: the gateway's guards
the USBL pings it fuses, the observer's the gateway's outputs.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

from links.bridge import ThreadBridge
from links.security import read_dictionary, read_secret_line, settings_path
from protocols.settings import Reader

# Every message kind Zenoh 1.x's access control knows: the default-deny model must allow each
# explicitly for known peers, or subscriptions, queries and liveliness would silently stop.
ACL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
PUBLICATIONS = ("put", "delete")


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A port the OS reports free right now (for a launcher assigning endpoints)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class ZenohTls:
    """``[zenoh.tls]``: the CA that signs every peer's certificate, and this peer's own."""

    root_ca_certificate: Path
    certificate: Path | None = None
    private_key: Path | None = None
    mutual: bool = True  # connecting peers present their certificate too (and get named by it)


@dataclass(frozen=True)
class ZenohAuth:
    """``[zenoh.auth]``: this peer's user and password; who may connect to its listeners."""

    user: str
    password: str = field(repr=False)
    dictionary_file: Path | None = None


@dataclass(frozen=True)
class ZenohAccess:
    """``[zenoh.access]``: the peers this process talks to, and who alone may publish on what."""

    users: tuple[str, ...]
    publishers: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def to_zenoh(self, by_user: bool, by_certificate: bool) -> dict[str, Any]:
        """Zenoh's ``access_control`` object (default deny, so an unnamed peer gets nothing)."""
        kinds = [("user", "usernames")] * by_user + [("certificate", "cert_common_names")] * by_certificate

        def subjects(users: tuple[str, ...]) -> list[str]:
            return [f"{u} by {kind}" for u in users for kind, _ in kinds]

        rules: list[dict[str, Any]] = [{"id": "known peers", "permission": "allow", "flows": ["ingress", "egress"],
                                        "messages": list(ACL_MESSAGES), "key_exprs": ["**"]}]
        policies: list[dict[str, Any]] = [{"rules": ["known peers"], "subjects": subjects(self.users)}]
        for i, (key_expr, allowed) in enumerate(self.publishers):
            others = tuple(u for u in self.users if u not in allowed)
            if not others:
                continue
            rule = f"only {', '.join(allowed) or 'nobody'} publish {key_expr} ({i})"
            # an explicit deny wins over the allow above, whatever the order
            rules.append({"id": rule, "permission": "deny", "flows": ["ingress"], "messages": list(PUBLICATIONS),
                          "key_exprs": [key_expr]})
            policies.append({"rules": [rule], "subjects": subjects(others)})
        return {"enabled": True, "default_permission": "deny", "rules": rules,
                "subjects": [{"id": f"{u} by {kind}", field: [u]} for u in self.users for kind, field in kinds],
                "policies": policies}


def _file(table: Reader, key: str, base: Path, required: bool = True) -> Path | None:
    path = settings_path(table, key, base)
    if path is None:
        if required:
            raise table.fail(key, "is missing")
        return None
    try:
        path.read_bytes()
    except OSError as exc:
        raise table.fail(key, f"names {str(path)!r}, which cannot be read: {exc.strerror or exc}") from None
    # Zenoh resolves relative paths against its working directory, not the settings file
    return path.resolve()


def _read_tls(table: Reader, base: Path) -> ZenohTls:
    tls = ZenohTls(root_ca_certificate=_file(table, "root_ca_certificate", base) or Path(),
                   certificate=_file(table, "certificate", base, required=False),
                   private_key=_file(table, "private_key", base, required=False),
                   mutual=table.flag("mutual", True))
    if (tls.certificate is None) != (tls.private_key is None):
        raise table.fail("certificate" if tls.certificate is None else "private_key",
                         "is missing: a certificate goes with its private key")
    if tls.mutual and tls.certificate is None:
        raise table.fail("certificate", "is missing: with mutual TLS every peer presents its certificate")
    table.check_unknown()
    return tls


def _read_auth(table: Reader, base: Path) -> ZenohAuth:
    user = table.text("user")
    if not user or ":" in user:
        raise table.fail("user", f"is {user!r}, must be a non-empty name without ':'")
    password_file = _file(table, "password_file", base)
    assert password_file is not None
    dictionary = _file(table, "dictionary_file", base, required=False)
    if dictionary is not None:
        read_dictionary(table, "dictionary_file", dictionary)
    auth = ZenohAuth(user, read_secret_line(table, "password_file", password_file), dictionary)
    table.check_unknown()
    return auth


def _read_access(table: Reader) -> ZenohAccess:
    users = table.texts("users")
    if not users:
        raise table.fail("users", "is empty: name every peer this process may talk to")
    publishers_table = table.table("publishers", required=False)
    publishers = []
    for key_expr in publishers_table.data:
        allowed = publishers_table.texts(key_expr)
        try:
            zenoh.KeyExpr(key_expr)
        except zenoh.ZError:
            raise publishers_table.fail(key_expr, "is not a valid Zenoh key expression") from None
        unknown = [u for u in allowed if u not in users]
        if unknown:
            raise publishers_table.fail(key_expr, f"names {unknown[0]!r}, who is not in 'users'")
        publishers.append((key_expr, allowed))
    table.check_unknown()
    return ZenohAccess(users, tuple(publishers))


@dataclass(frozen=True)
class ZenohConfig:
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    tls: ZenohTls | None = None
    auth: ZenohAuth | None = None
    access: ZenohAccess | None = None

    @property
    def secure(self) -> bool:
        """TLS, authentication and access control all on."""
        return self.tls is not None and self.auth is not None and self.access is not None

    @classmethod
    def read(cls, table: Reader, base: Path = Path(".")) -> ZenohConfig:
        """``[zenoh]``: ``listen`` and ``connect`` endpoint lists, e.g. ``["tcp/127.0.0.1:7447"]``.

        Optional sub-tables ``tls``, ``auth`` and ``access`` (module docstring); file
        fields are relative to ``base``, the settings file's folder, and read now.
        """
        endpoints = {}
        for name in ("listen", "connect"):
            endpoints[name] = table.texts(name, ())
            bad = [e for e in endpoints[name] if "/" not in e]
            if bad:
                raise table.fail(name, f"holds {bad[0]!r}; endpoints look like 'tcp/127.0.0.1:7447'")
        tls = _read_tls(table.table("tls"), base) if table.has("tls") else None
        auth = _read_auth(table.table("auth"), base) if table.has("auth") else None
        access = _read_access(table.table("access")) if table.has("access") else None
        for name, found in endpoints.items():
            for e in found:
                if tls is None and e.startswith("tls/"):
                    raise table.fail(name, f"holds {e!r}, a TLS endpoint, but there is no [zenoh.tls] table")
                if tls is not None and not e.startswith("tls/"):
                    raise table.fail(name, f"holds {e!r}, which is not TLS: with [zenoh.tls] every endpoint is "
                                           "'tls/HOST:PORT' (nothing in the clear)")
        if tls is not None and endpoints["listen"] and tls.certificate is None:
            raise table.fail("tls.certificate", "is missing: a TLS listener presents a certificate")
        if auth is not None and endpoints["listen"] and auth.dictionary_file is None:
            raise table.fail("auth.dictionary_file", "is missing: a listener with a user admits only the users of "
                                                     "its dictionary (Zenoh refuses every peer without one)")
        if access is not None and auth is None and (tls is None or not tls.mutual):
            raise table.fail("access", "needs [zenoh.auth] or mutual TLS: without either no peer has a name "
                                       "its rules could match")
        table.check_unknown()
        return cls(endpoints["listen"], endpoints["connect"], tls, auth, access)

    def settings(self) -> dict[str, Any]:
        """Every Zenoh configuration path this module sets, with its JSON value (also a zenohd's)."""
        out: dict[str, Any] = {"mode": "peer", "scouting/multicast/enabled": False,
                               "listen/endpoints": list(self.listen), "connect/endpoints": list(self.connect)}
        if self.tls is not None:
            t = self.tls
            out["transport/link/tls/root_ca_certificate"] = str(t.root_ca_certificate)
            if t.certificate is not None and t.private_key is not None:
                out["transport/link/tls/listen_certificate"] = str(t.certificate)
                out["transport/link/tls/listen_private_key"] = str(t.private_key)
                if t.mutual:
                    out["transport/link/tls/connect_certificate"] = str(t.certificate)
                    out["transport/link/tls/connect_private_key"] = str(t.private_key)
            out["transport/link/tls/enable_mtls"] = t.mutual
        if self.auth is not None:
            out["transport/auth/usrpwd/user"] = self.auth.user
            out["transport/auth/usrpwd/password"] = self.auth.password
            if self.auth.dictionary_file is not None:
                out["transport/auth/usrpwd/dictionary_file"] = str(self.auth.dictionary_file)
        if self.access is not None:
            out["access_control"] = self.access.to_zenoh(
                by_user=self.auth is not None, by_certificate=self.tls is not None and self.tls.mutual)
        return out

    def to_zenoh(self) -> zenoh.Config:
        conf = zenoh.Config()
        for path, value in self.settings().items():
            conf.insert_json5(path, json.dumps(value))
        return conf


Sample = tuple[str, bytes]  # key expression, payload


class Subscription:
    def __init__(self, bridge: ThreadBridge[Sample], handle: Any) -> None:
        self._bridge = bridge
        self._handle = handle

    @property
    def overflow(self) -> int:
        return self._bridge.overflow

    async def get(self) -> Sample:
        return await self._bridge.get()

    async def __aiter__(self) -> AsyncIterator[Sample]:
        while True:
            yield await self._bridge.get()

    def close(self) -> None:
        self._bridge.closed = True
        self._handle.undeclare()


class ZenohPort:
    def __init__(self, config: ZenohConfig) -> None:
        self.config = config
        self._session: zenoh.Session | None = None
        self._subs: list[Subscription] = []
        self._pubs: dict[str, Any] = {}

    async def __aenter__(self) -> ZenohPort:
        self._session = await asyncio.to_thread(zenoh.open, self.config.to_zenoh())
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        for sub in self._subs:
            sub.close()
        for pub in self._pubs.values():
            pub.undeclare()
        if self._session is not None:
            await asyncio.to_thread(self._session.close)

    @property
    def session(self) -> zenoh.Session:
        assert self._session is not None, "ZenohPort used outside its context"
        return self._session

    def subscribe(self, key_expr: str, maxsize: int = 4096) -> Subscription:
        bridge: ThreadBridge[Sample] = ThreadBridge(asyncio.get_running_loop(), maxsize)

        def on_sample(sample: zenoh.Sample) -> None:
            bridge.push_threadsafe((str(sample.key_expr), bytes(sample.payload.to_bytes())))

        sub = Subscription(bridge, self.session.declare_subscriber(key_expr, on_sample))
        self._subs.append(sub)
        return sub

    def put(self, key_expr: str, payload: bytes) -> None:
        pub = self._pubs.get(key_expr)
        if pub is None:
            pub = self._pubs[key_expr] = self.session.declare_publisher(key_expr)
        pub.put(payload)

    def peers(self) -> int:
        return len(self.session.info.peers_zid())
