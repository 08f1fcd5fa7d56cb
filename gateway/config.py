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

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gateway.nav.sensor_time import SyncMode
from links.can_port import CanConfig
from links.mavlink_link import UdpUrl
from links.security import read_signing_key
from links.zenoh_port import ZenohConfig
from protocols.can_frames import FRAME_NAMES
from protocols.mavlink_codec import MavlinkCodec, MavlinkSigning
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
    # MAVLink 2 signing: a file of 64 hex digits per vehicle (its key, shared with its autopilot);
    # empty: that link is unsigned. Read and checked by parse_config, kept as GatewayConfig.*_signing.
    auv_key_file: str = ""
    usv_key_file: str = ""


SYNC_MODES = ("estimate", "mission")
DEFAULT_RATES_HZ = {"IMU_RATE": 10.0, "IMU_ATTITUDE": 10.0, "DVL_VELOCITY": 5.0, "DVL_STATUS": 5.0, "DEPTH": 1.0}


@dataclass(frozen=True)
class SensorTimeConfig:
    """How sample counters become times of validity (``gateway.nav.sensor_time``)."""

    # "estimate": each sensor has its own clock, whose offset to mission time is estimated from
    # the frames' arrival (hardware); "mission": the sensors count from the mission epoch
    # (the simulators, or sensors disciplined to the mission clock by PPS or PTP)
    sync: SyncMode = "estimate"
    rate_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    max_delay_s: float = 300.0  # a frame older than this on arrival is refused (mission seconds)
    max_skew_s: float = 1.0  # a frame may seem to come this far from the future (clock skew)
    stale_s: float = 2.0  # without a sensor frame for this long (mission s) the CAN link is stale
    # Frames are fused in time-of-validity order once sensor time is this far past them, so that a
    # sensor behind a slower path (a driver process, a gateway on TCP) is not late against one on
    # the bus: each estimate comes this much later. 0: fused as they come.
    reorder_s: float = 0.0


@dataclass(frozen=True)
class VehicleConfig:
    """What the vehicle can physically do: the bounds a plausible sensor frame stays within."""

    cruise_speed_mps: float = 2.0
    max_turn_rate_dps: float = 10.0
    water_depth_m: float = 300.0


VEHICLE_LIMITS = {"cruise_speed_mps": (0.0, 20.0, True), "max_turn_rate_dps": (0.0, 180.0, True),
                  "water_depth_m": (0.0, 11000.0, True)}

MAVLINK_LIMITS = {name: (1.0, 255.0, False) for name in ("system_id", "component_id", "auv_system", "usv_system")}


@dataclass(frozen=True)
class NavigationSettings:
    """What the input path (``gateway.navigation``) takes from the configuration.

    A flight recording carries these (``to_dict``, the gateway TOML's own keys), so that a
    replay times, checks and trusts its inputs exactly as the gateway did.
    """

    sensor_latency_s: dict[str, float] = field(default_factory=dict)
    sensor_time: SensorTimeConfig = field(default_factory=SensorTimeConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    # a ping whose claimed beacon position is farther than this from the deployment is a spoof
    beacon_tolerance_m: float = 25.0

    def to_dict(self) -> dict[str, Any]:
        return {"sensor_latency_s": dict(self.sensor_latency_s), "sensor_time": asdict(self.sensor_time),
                "vehicle": asdict(self.vehicle), "beacon_tolerance_m": self.beacon_tolerance_m}

    @classmethod
    def read(cls, r: Reader) -> NavigationSettings:
        """From the gateway TOML's keys in ``r`` (or a recording's copy of them)."""
        return cls(
            sensor_latency_s=r.numbers_by_name("sensor_latency_s", tuple(FRAME_NAMES.values()), 0.0, 10.0),
            sensor_time=_sensor_time(r.table("sensor_time", required=False)),
            vehicle=r.table("vehicle", required=False).dataclass(VehicleConfig, VEHICLE_LIMITS),
            beacon_tolerance_m=r.number("beacon_tolerance_m", 25.0, lo=0.0, hi=10000.0, lo_open=True))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str) -> NavigationSettings:
        r = Reader(data, source, error=ConfigError)
        settings = cls.read(r)
        r.check_unknown()
        return settings


@dataclass(frozen=True)
class RecordingConfig:
    """The flight recorder (``gateway.recording.recorder``): every input and output to MCAP."""

    enabled: bool = True
    folder: Path = Path("recording")
    max_file_mb: float = 256.0  # a file this large is closed and the next one started
    flush_s: float = 1.0  # at most this much of the recording is lost if the gateway is killed
    candump: bool = False  # also every CAN frame as a candump log (can-utils, SavvyCAN)


@dataclass(frozen=True)
class LiveViewConfig:
    """The Foxglove WebSocket live view (``gateway.recording.live_view``), off by default.

    The AUV never transmits, so this serves the bench, a tethered test or a replay, not a dive.
    """

    enabled: bool = False
    port: int = 8765  # Foxglove's default; 0: any free port (the ready line says which)
    host: str = "127.0.0.1"


@dataclass(frozen=True)
class GatewayConfig:
    vehicle_id: str
    usv_id: str
    plan: Path
    summary: Path | None
    can: CanConfig
    zenoh: ZenohConfig
    mavlink: MavlinkConfig
    navigation: NavigationSettings = field(default_factory=NavigationSettings)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    live_view: LiveViewConfig = field(default_factory=LiveViewConfig)
    heartbeat_timeout_s: float = 60.0
    upload_attempts: int = 5
    start_vehicles: bool = True
    start_at_s: float | None = None  # mission time to start the USV at; None: as soon as ready
    status_period_s: float = 0.5
    auv_signing: MavlinkSigning | None = None  # from mavlink.auv_key_file; None: unsigned
    usv_signing: MavlinkSigning | None = None

    @property
    def signing(self) -> bool:
        """Both MAVLink links signed."""
        return self.auv_signing is not None and self.usv_signing is not None


#: The signature's link id of each of the gateway's MAVLink links (one per channel, as the spec asks).
SIGNING_LINK_IDS = {"auv": 0, "usv": 1}


def mavlink_codec(config: GatewayConfig, vehicle: str) -> MavlinkCodec:
    """The codec of the gateway's link to ``vehicle`` ("auv" or "usv"): its ids, and its key if signed.

    With a key, the link signs everything it sends and drops whatever arrives
    unsigned or wrongly signed (``MavlinkLink.signing_stats`` counts them).
    """
    signing = {"auv": config.auv_signing, "usv": config.usv_signing}[vehicle]
    return MavlinkCodec(config.mavlink.system_id, config.mavlink.component_id, signing=signing)


def load_config(path: Path) -> GatewayConfig:
    return parse_config(read_toml(path, "gateway config", ConfigError), base=Path(path).parent,
                        source=f"gateway config {path}")


def parse_config(data: dict[str, Any], base: Path = Path("."), source: str = "gateway config") -> GatewayConfig:
    r = Reader(data, source, error=ConfigError)
    r.require_version(CONFIG_VERSION, "this gateway")
    mav_table = r.table("mavlink", required=False)
    mavlink = mav_table.dataclass(MavlinkConfig, MAVLINK_LIMITS)
    for key in ("auv_url", "usv_url"):
        UdpUrl.read(mav_table, key, getattr(mavlink, key))
    if mavlink.auv_system == mavlink.usv_system:
        raise r.fail("mavlink.usv_system", f"is {mavlink.usv_system}, the same as mavlink.auv_system: each "
                     "autopilot needs its own system id (ArduPilot ships with 1: set SYSID_THISMAV on one)")
    summary = r.text("summary", "")
    config = GatewayConfig(
        vehicle_id=r.text("vehicle_id"), usv_id=r.text("usv_id", "usv1"), plan=base / r.text("plan"),
        summary=base / summary if summary else None,
        can=CanConfig.read(r.table("can", required=False)),
        zenoh=ZenohConfig.read(r.table("zenoh", required=False), base), mavlink=mavlink,
        navigation=NavigationSettings.read(r),
        recording=_recording(r.table("recording", required=False), base),
        live_view=_live_view(r.table("live_view", required=False)),
        heartbeat_timeout_s=r.number("heartbeat_timeout_s", 60.0, lo=0.0, hi=3600.0, lo_open=True),
        upload_attempts=r.integer("upload_attempts", 5, lo=1, hi=100),
        start_vehicles=r.flag("start_vehicles", True),
        start_at_s=r.optional_number("start_at_s", lo=0.0),
        auv_signing=read_signing_key(mav_table, "auv_key_file", base, SIGNING_LINK_IDS["auv"]),
        usv_signing=read_signing_key(mav_table, "usv_key_file", base, SIGNING_LINK_IDS["usv"]),
        status_period_s=r.number("status_period_s", 0.5, lo=0.01, hi=60.0),
    )
    r.check_unknown()
    return config


def _sensor_time(r: Reader) -> SensorTimeConfig:
    rates = {**DEFAULT_RATES_HZ, **r.numbers_by_name("rate_hz", tuple(FRAME_NAMES.values()), 0.001, 10000.0)}
    config = SensorTimeConfig(
        sync="mission" if r.text("sync", "estimate", choices=SYNC_MODES) == "mission" else "estimate",
        rate_hz=rates,
        max_delay_s=r.number("max_delay_s", 300.0, lo=0.0, hi=86400.0, lo_open=True),
        max_skew_s=r.number("max_skew_s", 1.0, lo=0.0, hi=3600.0),
        stale_s=r.number("stale_s", 2.0, lo=0.0, hi=3600.0, lo_open=True),
        reorder_s=r.number("reorder_s", 0.0, lo=0.0, hi=10.0))
    r.check_unknown()
    return config


def _recording(r: Reader, base: Path) -> RecordingConfig:
    config = RecordingConfig(
        enabled=r.flag("enabled", True), folder=base / r.text("folder", "recording"),
        max_file_mb=r.number("max_file_mb", 256.0, lo=0.01, hi=1e6),
        flush_s=r.number("flush_s", 1.0, lo=0.01, hi=60.0), candump=r.flag("candump", False))
    r.check_unknown()
    return config


def _live_view(r: Reader) -> LiveViewConfig:
    config = LiveViewConfig(enabled=r.flag("enabled", False), port=r.integer("port", 8765, lo=0, hi=65535),
                            host=r.text("host", "127.0.0.1"))
    r.check_unknown()
    return config
