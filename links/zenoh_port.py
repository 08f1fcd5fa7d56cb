"""The pub/sub port: one Zenoh session, peer mode, explicit loopback endpoints.

Multicast scouting is disabled in every configuration this module builds;
peers find each other through the endpoints they are given (the gateway
listens, the others connect and also listen on their own endpoint so that
Zenoh's gossip can mesh them). Samples cross from Zenoh's threads into the
loop through ``ThreadBridge``.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import zenoh

from links.bridge import ThreadBridge
from protocols.settings import Reader


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A port the OS reports free right now (for a launcher assigning endpoints)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class ZenohConfig:
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()

    @classmethod
    def read(cls, table: Reader) -> ZenohConfig:
        """``[zenoh]``: ``listen`` and ``connect`` endpoint lists, e.g. ``["tcp/127.0.0.1:7447"]``."""
        endpoints = {}
        for name in ("listen", "connect"):
            endpoints[name] = table.texts(name, ())
            bad = [e for e in endpoints[name] if "/" not in e]
            if bad:
                raise table.fail(name, f"holds {bad[0]!r}; endpoints look like 'tcp/127.0.0.1:7447'")
        table.check_unknown()
        return cls(endpoints["listen"], endpoints["connect"])

    def to_zenoh(self) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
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
