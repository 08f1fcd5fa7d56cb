"""What the gateway records and shows: the channels, their schemas, each message encoded once.

``FlightLog`` takes the gateway's inputs and outputs as they happen, encodes
each once and hands the bytes to every sink: the MCAP flight recorder
(``recorder.McapRecorder``) and the Foxglove live view
(``live_view.LiveView``), so the file and the view can never disagree.

Two kinds of channel:

* **Foxglove's well-known schemas** where one fits (``foxglove.LocationFix``,
  ``foxglove.PoseInFrame``, ``foxglove.Log``, ``foxglove.GeoJSON``), in their
  protobuf encoding from ``foxglove-sdk``: the Map, 3D and Log panels read
  them as they are.
* **Our own JSON**, with a JSON schema, for everything a replay or an
  analysis needs exactly: CAN frames raw (the replay's input) with their
  decoding, time of validity and outcome; the USBL and deployment payloads
  byte for byte (base64); the estimate with its covariance; MAVLink both
  ways; status and alarms.

Times: ``log_time`` is mission time in nanoseconds (the clock every process
shares), the order the gateway handled things is the order in the file.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, fields
from typing import Any, Protocol

import foxglove.messages as fm

from gateway.navigation import FrameOutcome, RawFrame
from protocols.mavlink_codec import MavMessage
from protocols.telemetry import GatewayStatus, NavEstimate

RECORDING_FORMAT = "auvgw.recording/1"
METADATA_NAME = "auvgw.recording"  # the MCAP metadata record a replay starts from
FRAME_ENU = "mission_enu"  # Foxglove's 3D panel is right-handed, z up: east, north, up of the plan's origin


@dataclass(frozen=True)
class Channel:
    topic: str
    schema_name: str
    schema_encoding: str  # "jsonschema" | "protobuf"
    schema_data: bytes
    message_encoding: str  # "json" | "protobuf"
    latched: bool = False  # a state, not a stream (the plan, the beacons): a new subscriber gets the last one


def _json_channel(topic: str, name: str, properties: dict[str, Any], required: Iterable[str] = ()) -> Channel:
    schema = {"title": name, "type": "object", "properties": properties, "required": list(required)}
    return Channel(topic, name, "jsonschema", json.dumps(schema).encode(), "json")


def _foxglove_channel(topic: str, message: type[Any], latched: bool = False) -> Channel:
    schema = message.get_schema()
    return Channel(topic, schema.name, schema.encoding, bytes(schema.data), "protobuf", latched)


_NUMBER, _INT, _TEXT, _BOOL = {"type": "number"}, {"type": "integer"}, {"type": "string"}, {"type": "boolean"}
_OBJECT, _NUMBERS = {"type": "object"}, {"type": "array", "items": {"type": "number"}}
_OPT_NUMBER = {"type": ["number", "null"]}

CAN_FRAMES = _json_channel("/can/frames", "auvgw.CanFrame", {
    "arbitration_id": _INT, "data": {"type": "string", "description": "hex, as on the bus"},
    "is_extended_id": _BOOL, "is_remote_frame": _BOOL, "is_error_frame": _BOOL,
    "bus_timestamp_s": {"type": "number", "description": "the bus's receive time (wall clock)"},
    "arrival_s": {"type": "number", "description": "mission time of arrival: the replay's input"},
    "outcome": {"type": "string", "description": "accepted, or the counter it was rejected under"},
    "name": _TEXT, "time_of_validity_s": _OPT_NUMBER, "decoded": {"type": ["object", "null"]},
}, ("arbitration_id", "data", "arrival_s", "outcome"))
_PAYLOAD = {"payload": {"type": "string", "description": "the Zenoh payload, base64: the replay's input"},
            "outcome": _TEXT, "decoded": {"type": ["object", "null"]}}
USBL_PINGS = _json_channel("/usbl/pings", "auvgw.UsblPingRecord", _PAYLOAD, ("payload", "outcome"))
DEPLOYMENTS = _json_channel("/beacons/deployed", "auvgw.BeaconDeployedRecord", _PAYLOAD, ("payload", "outcome"))
ESTIMATES = _json_channel("/nav/estimate", "auvgw.NavEstimate", {
    "time": _NUMBER, "x": _NUMBER, "y": _NUMBER, "theta": _NUMBER,
    "covariance": {**_NUMBERS, "description": "row-major 3x3 over (x north m, y east m, theta rad)"},
    "lat": _NUMBER, "lon": _NUMBER, "depth": _NUMBER, "compass_bias": _NUMBER, "health": _TEXT,
    "horizontal_sigma_m": _NUMBER}, ("time", "x", "y", "theta", "covariance"))
STATUS = _json_channel("/gateway/status", "auvgw.GatewayStatus",
                       {"time": _NUMBER, "counters": _OBJECT, "links": _OBJECT, "mission": _OBJECT})
ALARMS = _json_channel("/gateway/alarms", "auvgw.Alarm", {"kind": _TEXT, "message": _TEXT, "time": _NUMBER})
_MAVLINK = {"type": _TEXT, "msgid": _INT, "sysid": _INT, "compid": _INT, "fields": _OBJECT,
            "raw": {"type": "string", "description": "the message's bytes, hex"}}
MAVLINK = {(vehicle, way): _json_channel(f"/mavlink/{vehicle}/{way}", "auvgw.MavlinkMessage", _MAVLINK)
           for vehicle in ("auv", "usv") for way in ("rx", "tx")}
NAV_FIX = _foxglove_channel("/nav/fix", fm.LocationFix)
NAV_POSE = _foxglove_channel("/nav/pose", fm.PoseInFrame)
LOG = _foxglove_channel("/log", fm.Log)
# What an observer adds: truth where a simulator gives it, the plan and the beacons on the map
TRUTH_FIX = {v: _foxglove_channel(f"/truth/{v}/fix", fm.LocationFix) for v in ("auv", "usv")}
USV_FIX = _foxglove_channel("/usv/fix", fm.LocationFix)
PLAN_MAP = _foxglove_channel("/plan/map", fm.GeoJson, latched=True)
BEACONS_MAP = _foxglove_channel("/beacons/map", fm.GeoJson, latched=True)


def beacons_geojson(beacons: Iterable[tuple[int, float, float, float]], range_m: float) -> dict[str, Any]:
    """Deployed beacons, (id, lat, lon, depth) each, as the map's GeoJSON points."""
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"kind": "deployed beacon", "beacon_id": beacon_id, "depth_m": depth,
                                           "range_m": range_m},
         "geometry": {"type": "Point", "coordinates": [lon, lat]}} for beacon_id, lat, lon, depth in beacons]}


class Sink(Protocol):
    def write(self, channel: Channel, data: bytes, log_time_ns: int) -> None: ...


def log_time_ns(t: float) -> int:
    """Mission seconds -> MCAP/Foxglove nanoseconds (which cannot be negative)."""
    return max(0, round(t * 1e9))


def _stamp(t: float) -> fm.Timestamp:
    ns = log_time_ns(t)
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def location_fix(t: float, lat: float, lon: float, depth: float, cov_ne: tuple[float, float, float] | None,
                 frame_id: str) -> fm.LocationFix:
    """``cov_ne`` = (var north, cov north-east, var east) in m^2; ``None``: unknown (truth needs none)."""
    if cov_ne is None:
        cov, kind = [0.0] * 9, fm.LocationFixPositionCovarianceType.Unknown
    else:
        nn, ne, ee = cov_ne
        # Foxglove's covariance is east, north, up; depth's is not estimated: approximated at 1 m^2
        cov, kind = [ee, ne, 0.0, ne, nn, 0.0, 0.0, 0.0, 1.0], fm.LocationFixPositionCovarianceType.Approximated
    return fm.LocationFix(timestamp=_stamp(t), frame_id=frame_id, latitude=lat, longitude=lon, altitude=-depth,
                          position_covariance=cov, position_covariance_type=kind)


def pose_enu(t: float, north: float, east: float, depth: float, heading: float) -> fm.PoseInFrame:
    yaw = math.pi / 2 - heading  # a compass heading (clockwise from north) as a yaw about up from east
    return fm.PoseInFrame(timestamp=_stamp(t), frame_id=FRAME_ENU, pose=fm.Pose(
        position=fm.Vector3(x=east, y=north, z=-depth),
        orientation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))


_LEVELS = {logging.DEBUG: fm.LogLevel.Debug, logging.INFO: fm.LogLevel.Info, logging.WARNING: fm.LogLevel.Warning,
           logging.ERROR: fm.LogLevel.Error, logging.CRITICAL: fm.LogLevel.Fatal}


def _json(value: Any) -> Any:
    """What JSON can hold: bytes as hex, non-finite floats as null (MAVLink uses NaN for "unset")."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bytes | bytearray):
        return bytes(value).hex()
    if isinstance(value, dict):
        return {str(k): _json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json(v) for v in value]
    return value


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _frame_fields(frame: Any) -> dict[str, Any]:
    """A decoded frame's fields (numbers and flags, finite by the codec), without asdict's deep copy:
    this runs for every frame on the bus."""
    names = _FIELD_NAMES.get(type(frame))
    if names is None:
        names = _FIELD_NAMES[type(frame)] = tuple(f.name for f in fields(frame))
    return {name: getattr(frame, name) for name in names}


def _dumps(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


def _payload_record(payload: bytes, outcome: str) -> dict[str, Any]:
    try:
        decoded = json.loads(payload)
    except (UnicodeDecodeError, ValueError, RecursionError):
        decoded = None
    return {"payload": base64.b64encode(payload).decode(), "outcome": outcome,
            "decoded": _json(decoded) if isinstance(decoded, dict) else None}


class FlightLog:
    """The gateway's inputs and outputs, each encoded once, to every sink."""

    def __init__(self, sinks: list[Sink]) -> None:
        self.sinks = sinks
        self.messages = 0

    def _write(self, channel: Channel, data: bytes, t: float) -> None:
        ns = log_time_ns(t)
        for sink in self.sinks:
            sink.write(channel, data, ns)
        self.messages += 1

    def _write_json(self, channel: Channel, message: dict[str, Any], t: float) -> None:
        self._write(channel, _dumps(message), t)

    def _write_foxglove(self, channel: Channel, message: Any, t: float) -> None:
        self._write(channel, bytes(message.encode()), t)

    # -- inputs -----------------------------------------------------------------------
    def can_frame(self, raw: RawFrame, bus_timestamp: float, arrival: float, result: FrameOutcome) -> None:
        self._write_json(CAN_FRAMES, {
            "arbitration_id": raw.arbitration_id, "data": raw.data.hex(), "is_extended_id": raw.is_extended_id,
            "is_remote_frame": raw.is_remote_frame, "is_error_frame": raw.is_error_frame,
            "bus_timestamp_s": bus_timestamp, "arrival_s": arrival, "outcome": result.outcome,
            "name": result.name, "time_of_validity_s": result.time,
            "decoded": None if result.frame is None else _frame_fields(result.frame)}, arrival)

    def usbl_ping(self, payload: bytes, outcome: str, t: float) -> None:
        self._write_json(USBL_PINGS, _payload_record(payload, outcome), t)

    def deployment(self, payload: bytes, outcome: str, t: float) -> None:
        self._write_json(DEPLOYMENTS, _payload_record(payload, outcome), t)

    def mavlink(self, vehicle: str, way: str, msg: MavMessage, t: float) -> None:
        fields = msg.to_dict()
        fields.pop("mavpackettype", None)
        self._write_json(MAVLINK[(vehicle, way)], {
            "type": msg.get_type(), "msgid": msg.get_msgId(), "sysid": msg.get_srcSystem(),
            "compid": msg.get_srcComponent(), "fields": _json(fields), "raw": bytes(msg.get_msgbuf()).hex()}, t)

    # -- outputs ----------------------------------------------------------------------
    def estimate(self, est: NavEstimate) -> None:
        cov = est.covariance
        horizontal = math.sqrt(max(cov[0] + cov[4], 0.0))
        self._write_json(ESTIMATES, {**asdict(est), "horizontal_sigma_m": horizontal}, est.time)
        self._write_foxglove(NAV_FIX, location_fix(est.time, est.lat, est.lon, est.depth,
                                                   (cov[0], cov[1], cov[4]), "auv_estimate"), est.time)
        self._write_foxglove(NAV_POSE, pose_enu(est.time, est.x, est.y, est.depth, est.theta), est.time)

    def status(self, status: GatewayStatus) -> None:
        self._write_json(STATUS, _json(asdict(status)), status.time)

    def alarm(self, alarm: dict[str, str | float]) -> None:
        self._write_json(ALARMS, dict(alarm), float(alarm["time"]))

    def log(self, record: logging.LogRecord, t: float) -> None:
        level = _LEVELS.get(record.levelno, fm.LogLevel.Unknown)
        self._write_foxglove(LOG, fm.Log(timestamp=_stamp(t), level=level, message=record.getMessage(),
                                         name=record.name, file=record.pathname, line=record.lineno), t)

    # -- what an observer adds ----------------------------------------------------------
    def vehicle_fix(self, channel: Channel, t: float, lat: float, lon: float, depth: float) -> None:
        self._write_foxglove(channel, location_fix(t, lat, lon, depth, None, channel.topic), t)

    def geojson(self, channel: Channel, collection: dict[str, Any], t: float) -> None:
        self._write_foxglove(channel, fm.GeoJson(geojson=json.dumps(collection)), t)


class LogRecords(logging.Handler):
    """The process's log lines (INFO and up) into the flight log, at mission time.

    The sinks are not thread-safe and libraries log from their own threads (python-can's
    notifier, Zenoh's callbacks): a record from another thread is handed to the event loop's.
    """

    def __init__(self, flight: FlightLog, now: Callable[[], float], loop: asyncio.AbstractEventLoop) -> None:
        super().__init__(logging.INFO)
        self.flight, self.now, self.loop = flight, now, loop
        self.thread = threading.get_ident()

    def emit(self, record: logging.LogRecord) -> None:
        try:
            if record.thread == self.thread:
                self.flight.log(record, self.now())
            elif not self.loop.is_closed():
                self.loop.call_soon_threadsafe(self.flight.log, record, self.now())
        except Exception:  # a log line must never take the gateway down
            self.handleError(record)
