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

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gateway.links.can_port import CanConfig
from gateway.links.zenoh_port import ZenohConfig

CONFIG_VERSION = 1


class ConfigError(ValueError):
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
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read gateway config {path}: {exc}") from None
    return parse_config(data, base=Path(path).parent)


def parse_config(data: dict[str, Any], base: Path = Path(".")) -> GatewayConfig:
    def need(table: dict[str, Any], key: str, kind: type, where: str) -> Any:
        if key not in table:
            raise ConfigError(f"gateway config: field '{where}{key}' is missing")
        if not isinstance(table[key], kind) or (isinstance(table[key], bool) and kind is not bool):
            raise ConfigError(f"gateway config: field '{where}{key}' must be {kind.__name__}")
        return table[key]

    if data.get("version") != CONFIG_VERSION:
        raise ConfigError(f"gateway config: field 'version' must be {CONFIG_VERSION}")
    try:
        can = CanConfig.from_dict(data.get("can", {}))
        zenoh = ZenohConfig.from_dict(data.get("zenoh", {}))
        mav = MavlinkConfig(**data.get("mavlink", {}))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"gateway config: {exc}") from None
    plan = base / need(data, "plan", str, "")
    summary = data.get("summary")
    latency = data.get("sensor_latency_s", {})
    if not isinstance(latency, dict) or not all(isinstance(v, int | float) for v in latency.values()):
        raise ConfigError("gateway config: field 'sensor_latency_s' must map frame names to seconds")
    return GatewayConfig(
        vehicle_id=need(data, "vehicle_id", str, ""), usv_id=data.get("usv_id", "usv1"), plan=plan,
        summary=base / summary if isinstance(summary, str) else None, can=can, zenoh=zenoh, mavlink=mav,
        sensor_latency_s={k: float(v) for k, v in latency.items()},
        heartbeat_timeout_s=float(data.get("heartbeat_timeout_s", 60.0)),
        upload_attempts=int(data.get("upload_attempts", 5)),
        start_vehicles=bool(data.get("start_vehicles", True)),
        start_at_s=float(data["start_at_s"]) if "start_at_s" in data else None,
        status_period_s=float(data.get("status_period_s", 0.5)),
    )
