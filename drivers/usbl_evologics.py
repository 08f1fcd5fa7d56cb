"""``auvgw driver usbl-evologics``: an EvoLogics S2C USBL modem, listened to passively, to ``auvgw.usbl_ping/1``.

Why EvoLogics, the protocol and the pairing of a message with its angles are
in ``protocols/evologics_usbl.py``. This module owns the modem's TCP link
(the AT interface on port 9200; a serial modem through a TCP serial bridge
such as ``ser2net`` looks the same) and the Zenoh publisher. It sends the
modem nothing at all: no AT command, and certainly nothing acoustic.

Reconnects with exponential backoff when the link drops
(``drivers.line_device.LineDevice``, as the A50 driver); a line cut by the drop is lost and counted, and a message whose
angles were in flight stays unpaired (counted when the next one replaces it).
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from drivers.line_device import LineDevice, LinkCounts, LinkSettings
from links.zenoh_port import ZenohConfig
from protocols import evologics_usbl, payloads
from protocols.acoustic import usbl_ping_key
from protocols.dvl_a50 import Dropped as FramerDropped
from protocols.settings import Reader, SettingsError, read_toml

log = logging.getLogger(__name__)

CONFIG_VERSION = 1


class Publisher(Protocol):
    """Where the pings go: a ``links.zenoh_port.ZenohPort`` (or a list in a test)."""

    def put(self, key: str, payload: bytes) -> None: ...


@dataclass(frozen=True)
class UsblConfig:
    host: str = "192.168.0.209"
    port: int = evologics_usbl.DEFAULT_PORT
    vehicle_id: str = "auv1"
    clock_offset_s: float = 0.0  # modem time + offset = Unix time (0: the modem is disciplined to UTC)
    mounting_yaw_deg: float = 0.0
    max_accuracy: float = 0.2
    silence_s: float = 600.0  # a passive listener may hear nothing for minutes: only then reconnect
    backoff_initial_s: float = 0.25
    backoff_max_s: float = 8.0
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)

    @classmethod
    def read(cls, data: dict[str, Any], source: str, base: Path, given_as: dict[str, str] | None = None
             ) -> UsblConfig:
        """``version = 1``, ``[usbl]`` (host, port, vehicle_id, ...) and ``[zenoh]`` (``links.zenoh_port``)."""
        root = Reader(data, source, given_as=given_as)
        root.require_version(CONFIG_VERSION, "this driver")
        t = root.table("usbl")
        config = cls(
            host=t.text("host", cls.host), port=t.integer("port", cls.port, 1, 65535),
            vehicle_id=t.text("vehicle_id", cls.vehicle_id),
            clock_offset_s=t.number("clock_offset_s", cls.clock_offset_s),
            mounting_yaw_deg=t.number("mounting_yaw_deg", cls.mounting_yaw_deg, -360.0, 360.0),
            max_accuracy=t.number("max_accuracy", cls.max_accuracy, 0.0, 10.0, lo_open=True),
            silence_s=t.number("silence_s", cls.silence_s, 0.0, 86400.0, lo_open=True),
            backoff_initial_s=t.number("backoff_initial_s", cls.backoff_initial_s, 0.0, 60.0, lo_open=True),
            backoff_max_s=t.number("backoff_max_s", cls.backoff_max_s, 0.0, 3600.0, lo_open=True),
            zenoh=ZenohConfig.read(root.table("zenoh", required=False), base),
        )
        t.check_unknown()
        root.check_unknown()
        return config


@dataclass
class UsblCounts(LinkCounts):
    pings: int = 0


class EvologicsUsblDriver(LineDevice[UsblCounts]):
    """Async context manager: entering starts the listening task, leaving cancels and awaits it."""

    def __init__(self, config: UsblConfig, publisher: Publisher) -> None:
        super().__init__("USBL", LinkSettings(config.host, config.port, config.backoff_initial_s,
                                              config.backoff_max_s, config.silence_s), UsblCounts())
        self.config = config
        self._publisher = publisher
        self._key = usbl_ping_key(config.vehicle_id)
        self._assembler = evologics_usbl.PingAssembler(config.clock_offset_s, config.mounting_yaw_deg,
                                                       config.max_accuracy)

    def _handle(self, item: bytes | FramerDropped) -> None:
        if isinstance(item, FramerDropped):
            self.counts.dropped[item.reason] += 1
            return
        self.counts.lines += 1
        event = evologics_usbl.parse_line(item)
        if isinstance(event, evologics_usbl.Dropped):
            self.counts.dropped[event.reason] += 1
            log.debug("USBL: dropped (%s): %s", event.reason, event.detail)
            return
        out = self._assembler.receive(event)
        if isinstance(out, evologics_usbl.Dropped):
            self.counts.dropped[out.reason] += 1
            log.debug("USBL: dropped (%s): %s", out.reason, out.detail)
        elif out is not None:
            self._publisher.put(self._key, payloads.encode(out))
            self.counts.pings += 1


def add_arguments(p: Any) -> None:
    p.add_argument("--config", type=Path, default=None, help="driver TOML (version, [usbl], [zenoh]); flags override")
    p.add_argument("--host", default=None, help=f"the modem's address (default {UsblConfig.host})")
    p.add_argument("--port", default=None, help=f"its AT interface's TCP port (default {evologics_usbl.DEFAULT_PORT})")
    p.add_argument("--vehicle-id", default=None, help="publishes auv/{vehicle_id}/usbl/ping (default auv1)")
    p.add_argument("--log-level", default="INFO", type=str.upper,
                   choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"))


def config_from_args(args: Any) -> UsblConfig:
    from protocols.settings import with_values

    data: dict[str, Any] = read_toml(args.config, "driver config") if args.config else {"version": 1}
    data.setdefault("usbl", {})
    values: dict[str, Any] = {}
    given: dict[str, str] = {}
    for dest, dotted, flag in (("host", "usbl.host", "--host"), ("port", "usbl.port", "--port"),
                               ("vehicle_id", "usbl.vehicle_id", "--vehicle-id")):
        text = getattr(args, dest)
        if text is None:
            continue
        if dest == "port":
            try:
                values[dotted] = int(text)
            except ValueError:
                raise SettingsError(f"argument {flag}: {text!r} is not an integer") from None
        else:
            values[dotted] = text
        given[dotted] = flag
    base = Path(args.config).parent if args.config else Path.cwd()
    return UsblConfig.read(with_values(data, values), str(args.config) if args.config else "command line", base,
                           given)


async def run(config: UsblConfig, stop: asyncio.Event) -> dict[str, Any]:
    from links.process import ready_line
    from links.zenoh_port import ZenohPort

    async with ZenohPort(config.zenoh) as port, EvologicsUsblDriver(config, port) as driver:
        ready_line(driver="usbl-evologics", host=config.host, port=config.port)
        await stop.wait()
        return {"driver": "usbl-evologics", **driver.counts.as_dict()}


def main(args: Any) -> int:
    import sys

    from links.process import run_until_signalled

    try:
        config = config_from_args(args)
    except SettingsError as exc:
        print(f"auvgw driver usbl-evologics: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level, format="%(asctime)s usbl-evologics %(levelname)s %(message)s")
    return run_until_signalled(lambda stop: run(config, stop))
