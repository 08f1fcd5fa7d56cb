"""The live view: the flight log on a Foxglove WebSocket server, for an operator's Foxglove app.

Every message the flight recorder writes is also published here, on the same
topics with the same schemas (``flight_log``), plus what an observer adds:
the planned route, the target and the beacons as GeoJSON, and the vehicles'
true positions when a simulator gives them. A Foxglove client connects to
``ws://HOST:PORT`` (Open connection -> Foxglove WebSocket); the layout to use
is in the README ("Live view").

The server is ``foxglove-sdk``'s, on its own ``Context`` so nothing else in
the process logs into it. It runs on threads of its own; ``write`` only
hands bytes over, and does nothing while no client subscribes. A latched
channel (the plan, the beacons: written once, or on a change) is written
again whenever a client subscribes to it, or a Foxglove opened after the
start would never see the plan.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Any

import foxglove
from foxglove.websocket import ServerListener, WebSocketServer

from gateway.recording.flight_log import Channel

log = logging.getLogger("gateway.live_view")


class LiveView:
    def __init__(self, host: str, port: int, name: str = "auvgw") -> None:
        self.host, self.requested_port, self.name = host, port, name
        self._context = foxglove.Context()
        self._server: WebSocketServer | None = None
        self._channels: dict[str, foxglove.Channel] = {}
        self._latched: dict[str, tuple[bytes, int]] = {}  # topic -> its last message and log time
        self._lock = threading.Lock()  # subscriptions arrive on the server's threads

    def __enter__(self) -> LiveView:
        self._server = foxglove.start_server(name=self.name, host=self.host, port=self.requested_port,
                                             context=self._context, server_listener=_Subscriptions(self))
        log.info("live view on ws://%s:%d (Foxglove: open connection, Foxglove WebSocket)", self.host, self.port)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port(self) -> int:
        assert self._server is not None
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def write(self, channel: Channel, data: bytes, log_time_ns: int) -> None:
        if self._server is None:
            return
        with self._lock:
            out = self._channels.get(channel.topic)
            if out is None:
                out = foxglove.Channel(channel.topic, schema=foxglove.Schema(
                    name=channel.schema_name, encoding=channel.schema_encoding, data=channel.schema_data),
                    message_encoding=channel.message_encoding, context=self._context)
                self._channels[channel.topic] = out
            if channel.latched:
                self._latched[channel.topic] = (data, log_time_ns)
        out.log(data, log_time=log_time_ns)

    def subscribed(self, topic: str) -> None:
        """A client subscribed to ``topic``: a latched one's last message goes out again."""
        with self._lock:
            last = self._latched.get(topic)
            out = self._channels.get(topic)
        if last is not None and out is not None:
            out.log(last[0], log_time=last[1])

    def close(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()
        if self._server is not None:
            self._server.stop()
            self._server = None


class _Subscriptions(ServerListener):
    def __init__(self, view: LiveView) -> None:
        self.view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.view.subscribed(str(channel.topic))


def open_live_view(stack: contextlib.ExitStack | contextlib.AsyncExitStack, host: str, port: int,
                   name: str) -> LiveView | None:
    """The live view, closed with ``stack``; ``None`` (logged) if it cannot be served: a view is for
    people watching, and a port in use must not stop the navigation or the run."""
    try:
        return stack.enter_context(LiveView(host, port, name))
    except (RuntimeError, OSError) as exc:
        log.error("no live view: cannot serve it on %s:%d (%s)", host, port, exc)
        return None
