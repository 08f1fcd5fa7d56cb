"""``auvgw driver dvl-a50``: a Water Linked DVL A50 on TCP, bridged to the DBC's DVL frames on CAN.

The codec, the counter derived from the DVL's time of validity and the
reasons a report is dropped are in ``protocols/dvl_a50.py``; this module
owns the socket, through ``drivers.line_device.LineDevice`` (reconnection
with backoff, the line cut by a dropped link counted): it sends
``get_config`` once per connection and writes a ``DVL_VELOCITY`` and a
``DVL_STATUS`` frame per ping.

Nothing here knows whether the far end is a DVL or ``sim_vehicle``'s
emulator: both are a TCP server on the configured host and port.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from drivers.line_device import LineDevice, LinkCounts, LinkSettings
from links.can_port import CanConfig
from protocols import dvl_a50
from protocols.can_frames import encode
from protocols.settings import Reader, SettingsError, read_toml

log = logging.getLogger(__name__)

CONFIG_VERSION = 1


class FrameSink(Protocol):
    """Where the frames go: a ``links.can_port.CanPort`` (or a list in a test)."""

    def send(self, arbitration_id: int, data: bytes) -> None: ...


@dataclass(frozen=True)
class A50Config:
    host: str = "192.168.194.95"  # the A50's factory address
    port: int = dvl_a50.DEFAULT_PORT
    period_s: float = 0.2  # the DBC's GenMsgCycleTime for DVL_VELOCITY; the gateway's rate_hz.DVL_VELOCITY = 1/period
    epoch_unix_s: float = 0.0  # 0: the DVL's clock runs free (gateway sync "estimate"); else the mission epoch
    jump_tolerance_s: float = 5.0
    silence_s: float = 5.0  # no line for this long on a connected link: reconnect
    backoff_initial_s: float = 0.25
    backoff_max_s: float = 8.0
    can: CanConfig = field(default_factory=CanConfig)

    @classmethod
    def read(cls, data: dict[str, Any], source: str, given_as: dict[str, str] | None = None) -> A50Config:
        """``version = 1``, ``[dvl]`` (host, port, period_s, ...) and ``[can]`` (``links.can_port``).

        ``given_as``: dotted field -> the flag it came from, named in its errors.
        """
        root = Reader(data, source, given_as=given_as)
        root.require_version(CONFIG_VERSION, "this driver")
        t = root.table("dvl")
        config = cls(
            host=t.text("host", cls.host),
            port=t.integer("port", cls.port, 1, 65535),
            period_s=t.number("period_s", cls.period_s, 0.001, 10.0),
            epoch_unix_s=t.number("epoch_unix_s", cls.epoch_unix_s, 0.0),
            jump_tolerance_s=t.number("jump_tolerance_s", cls.jump_tolerance_s, 0.0, 3600.0, lo_open=True),
            silence_s=t.number("silence_s", cls.silence_s, 0.0, 3600.0, lo_open=True),
            backoff_initial_s=t.number("backoff_initial_s", cls.backoff_initial_s, 0.0, 60.0, lo_open=True),
            backoff_max_s=t.number("backoff_max_s", cls.backoff_max_s, 0.0, 3600.0, lo_open=True),
            can=CanConfig.read(root.table("can", required=False)),
        )
        t.check_unknown()
        root.check_unknown()
        if config.backoff_max_s < config.backoff_initial_s:
            raise SettingsError(f"{source}: field 'dvl.backoff_max_s' is {config.backoff_max_s:g}, "
                                f"below 'dvl.backoff_initial_s' ({config.backoff_initial_s:g})")
        return config


@dataclass
class A50Counts(LinkCounts):
    pings: int = 0  # reports sent as frames (usable or not)
    invalid: int = 0  # of them, velocity_valid false: sent with the flags clear, never as a velocity
    frames_sent: int = 0
    dead_reckoning: int = 0
    responses: int = 0


class A50Driver(LineDevice[A50Counts]):
    """Async context manager: entering starts the connection task, leaving cancels and awaits it."""

    def __init__(self, config: A50Config, sink: FrameSink,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__("DVL A50", LinkSettings(config.host, config.port, config.backoff_initial_s,
                                                 config.backoff_max_s, config.silence_s), A50Counts())
        self.config = config
        self._sink = sink
        self._clock = clock
        self.dvl_config: Any = None  # get_config's result, when the DVL answered
        self._mapping = self._new_mapping()

    def _new_mapping(self) -> dvl_a50.CounterMapping:
        c = self.config
        return dvl_a50.CounterMapping(c.period_s, round(c.epoch_unix_s * 1e6), c.jump_tolerance_s)

    async def _greet(self, writer: asyncio.StreamWriter) -> None:
        writer.write(dvl_a50.command_line("get_config"))
        await writer.drain()

    def _drop(self, dropped: dvl_a50.Dropped) -> None:
        self.counts.dropped[dropped.reason] += 1
        log.debug("DVL A50: dropped (%s): %s", dropped.reason, dropped.detail)

    def _handle(self, item: bytes | dvl_a50.Dropped) -> None:
        if isinstance(item, dvl_a50.Dropped):
            self._drop(item)
            return
        self.counts.lines += 1
        event = dvl_a50.parse_line(item)
        if isinstance(event, dvl_a50.Dropped):
            self._drop(event)
        elif isinstance(event, dvl_a50.DeadReckoning):
            self.counts.dead_reckoning += 1
        elif isinstance(event, dvl_a50.CommandResponse):
            self.counts.responses += 1
            if event.response_to == "get_config" and event.success:
                self.dvl_config = event.result
                log.info("DVL A50 configuration: %s", event.result)
        else:
            ping = self._mapping.receive(event, self._clock())
            if isinstance(ping, dvl_a50.Dropped):
                self._drop(ping)
                return
            for frame in (ping.velocity, ping.status):
                self._sink.send(*encode(frame))
                self.counts.frames_sent += 1
            self.counts.pings += 1
            self.counts.invalid += not ping.velocity.usable


# --------------------------------------------------------------------------
# the command line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, help="driver TOML (version, [dvl], [can]); flags override")
    p.add_argument("--host", default=None, help=f"the DVL's address (default {A50Config.host})")
    p.add_argument("--port", default=None, help=f"the DVL's TCP port (default {dvl_a50.DEFAULT_PORT})")
    p.add_argument("--period-ms", default=None,
                   help="nominal sample period of the counter (ms; default 200, the DBC's cycle time)")
    p.add_argument("--epoch", default=None,
                   help="Unix time (s) the counter counts from (default 0: the DVL's clock runs free)")
    p.add_argument("--can-interface", default=None, help="python-can interface (default udp_multicast)")
    p.add_argument("--can-channel", default=None, help="python-can channel")
    p.add_argument("--log-level", default="INFO", type=str.upper,
                   choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"))


_FLAGS = {"host": ("dvl.host", "--host", str), "port": ("dvl.port", "--port", int),
          "period_ms": ("dvl.period_s", "--period-ms", float), "epoch": ("dvl.epoch_unix_s", "--epoch", float),
          "can_interface": ("can.interface", "--can-interface", str),
          "can_channel": ("can.channel", "--can-channel", str)}


def config_from_args(args: argparse.Namespace) -> A50Config:
    """The file (if any) with the flags put into it, read by one reader: errors name the field and the flag."""
    from protocols.settings import with_values

    data: dict[str, Any] = read_toml(args.config, "driver config") if args.config else {"version": 1}
    data.setdefault("dvl", {})
    values: dict[str, Any] = {}
    for dest, (dotted, flag, kind) in _FLAGS.items():
        text = getattr(args, dest)
        if text is None:
            continue
        try:
            value: Any = kind(text)
        except ValueError:
            what = {int: "an integer", float: "a number"}.get(kind, "a text")
            raise SettingsError(f"argument {flag}: {text!r} is not {what}") from None
        if dest == "period_ms":
            value = value / 1000.0 if math.isfinite(value) else value
        values[dotted] = value
    source = str(args.config) if args.config else "command line"
    given = {dotted: flag for dest, (dotted, flag, _) in _FLAGS.items() if getattr(args, dest) is not None}
    return A50Config.read(with_values(data, values), source, given)


async def run(config: A50Config, stop: asyncio.Event) -> dict[str, Any]:
    from links.can_port import CanPort
    from links.process import ready_line

    async with CanPort(config.can) as port, A50Driver(config, port) as driver:
        ready_line(driver="dvl-a50", host=config.host, port=config.port)
        await stop.wait()
        return {"driver": "dvl-a50", **driver.counts.as_dict(), "can_send_errors": port.send_errors}


def main(args: argparse.Namespace) -> int:
    import sys

    from links.process import run_until_signalled

    try:
        config = config_from_args(args)
    except SettingsError as exc:
        print(f"auvgw driver dvl-a50: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level, format="%(asctime)s dvl-a50 %(levelname)s %(message)s")
    return run_until_signalled(lambda stop: run(config, stop))
