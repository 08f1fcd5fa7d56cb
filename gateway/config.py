"""The gateway's configuration: one TOML file, parsed once into typed models.

Everything that differs between the demo and a real vehicle is here: which
CAN interface and channel (``socketcan``/``vcan0`` or ``can0`` on a Linux
host, ``udp_multicast`` in an isolated namespace), which Zenoh endpoints
(peers on loopback, or a zenohd router), and where the autopilots are
(``udpout:127.0.0.1:PORT`` for the simulators; ArduSub behind BlueOS is
typically ``udpout:192.168.2.1:14550``). A real DVL or USBL driver plugs in
by publishing the same CAN frames (``protocols/auv_nav.dbc``) and the same
``auv/{vehicle_id}/usbl/ping`` payloads.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from links.can_port import CanConfig
from links.zenoh_port import ZenohConfig
from protocols.can_frames import FRAME_NAMES
from protocols.settings import Reader, SettingsError, read_toml

CONFIG_VERSION = 1


class ConfigError(SettingsError):
    pass


@dataclass(frozen=True)
class MavlinkConfig:
    system_id: int = 1
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    auv_url: str = "udpout:127.0.0.1:14550"
    auv_system: int = 1
    usv_url: str = "udpout:127.0.0.1:14560"
    usv_system: int = 2
    nav_feed: bool = True


MAVLINK_LIMITS = {name: (1.0, 255.0, False) for name in ("system_id", "component_id", "auv_system", "usv_system")}


@dataclass(frozen=True)
class GatewayConfig:
    vehicle_id: str
    usv_id: str
    plan: Path
    summary: Path | None
    can: CanConfig
    zenoh: ZenohConfig
    mavlink: MavlinkConfig
    sensor_latency_s: dict[str, float] = field(default_factory=dict)
    heartbeat_timeout_s: float = 60.0
    upload_attempts: int = 5
    start_vehicles: bool = True
    start_at_s: float | None = None  # mission time to start the USV at; None: as soon as ready
    status_period_s: float = 0.5


def load_config(path: Path) -> GatewayConfig:
    return parse_config(read_toml(path, "gateway config", ConfigError), base=Path(path).parent,
                        source=f"gateway config {path}")


def parse_config(data: dict[str, Any], base: Path = Path("."), source: str = "gateway config") -> GatewayConfig:
    r = Reader(data, source, error=ConfigError)
    version = r.integer("version")
    if version != CONFIG_VERSION:
        raise r.fail("version", f"is {version}, this gateway reads version {CONFIG_VERSION}")
    mavlink = r.table("mavlink", required=False).dataclass(MavlinkConfig, MAVLINK_LIMITS)
    if mavlink.auv_system == mavlink.usv_system:
        raise r.fail("mavlink.usv_system", f"is {mavlink.usv_system}, the same as mavlink.auv_system: each "
                     "autopilot needs its own system id (ArduPilot ships with 1: set SYSID_THISMAV on one)")
    summary = r.text("summary", "")
    config = GatewayConfig(
        vehicle_id=r.text("vehicle_id"), usv_id=r.text("usv_id", "usv1"), plan=base / r.text("plan"),
        summary=base / summary if summary else None,
        can=CanConfig.read(r.table("can", required=False)),
        zenoh=ZenohConfig.read(r.table("zenoh", required=False)), mavlink=mavlink,
        sensor_latency_s=r.numbers_by_name("sensor_latency_s", tuple(FRAME_NAMES.values()), 0.0, 10.0),
        heartbeat_timeout_s=r.number("heartbeat_timeout_s", 60.0, lo=0.0, hi=3600.0, lo_open=True),
        upload_attempts=r.integer("upload_attempts", 5, lo=1, hi=100),
        start_vehicles=r.flag("start_vehicles", True),
        start_at_s=r.optional_number("start_at_s", lo=0.0),
        status_period_s=r.number("status_period_s", 0.5, lo=0.01, hi=60.0),
    )
    r.check_unknown()
    return config
