"""The Water Linked DVL A50's JSON protocol over TCP, and its mapping onto ``auv_nav.dbc``.

Pure, in the style of h11 (``protocols/mission.py``): bytes in, events out, and
back; no socket, no clock (the arrival time is passed in).

The wire (Water Linked, "DVL protocol", Ethernet section)
---------------------------------------------------------
The DVL runs a TCP server on port 16171 and sends one JSON object per line
(newline-delimited). The objects this module reads:

* ``"type": "velocity"``: one per ping (2-26 Hz depending on altitude) with
  ``vx``, ``vy``, ``vz`` (m/s, the DVL's mounted frame), ``fom`` (m/s),
  ``covariance`` (3x3, (m/s)^2), ``altitude`` (m, -1 when none),
  ``velocity_valid`` (bottom lock and a valid solution), ``status`` (0: no
  error), ``time_of_validity`` (centre of the ping) and
  ``time_of_transmission``, both Unix time in microseconds, and ``time``
  (ms since the last report), ``transducers`` and ``format``.
* ``"type": "position_local"``: the DVL's own dead reckoning (``ts``, ``x``,
  ``y``, ``z``, ``std``, ``roll``, ``pitch``, ``yaw``). The gateway fuses
  velocities, not another filter's position: these are counted and passed
  over (:class:`DeadReckoning`).
* ``"type": "response"``: the reply to a command (``{"command": "get_config"}``),
  with ``response_to``, ``success``, ``error_message`` and ``result``.

What is dropped, and why (:class:`Dropped` ``reason``)
------------------------------------------------------
``malformed``: not JSON, not an object, a field missing or of the wrong type
(a truncated line is one of these); ``wrong_type``: a ``type`` this driver
does not read; ``overlong``: a line longer than :data:`MAX_LINE_BYTES`
without a newline (a stream that lost its framing), discarded up to the next
newline; ``clock_jump`` and ``same_slot``: see below; ``out_of_range``: a
velocity the DBC's signal cannot hold. A report with ``velocity_valid =
false`` is *not* dropped: it becomes a ``DVL_VELOCITY`` frame with
``BottomLock`` and ``VelocityValid`` clear and zero velocity (a missing
measurement the gateway must not fuse as zero, and a sample the gateway's
timeline still sees), and it is counted as ``invalid``.

The sample counter (``auv_nav.dbc``: ``SampleCount`` is the time of validity)
---------------------------------------------------------------------------
The A50 has no ping counter; it stamps each ping with its own clock. The
driver derives the DBC's counter from that stamp::

    count = round((time_of_validity_us - epoch_us) / period_us) mod 2**14

with ``period_us`` the nominal period configured for the installation (the
gateway's ``rate_hz.DVL_VELOCITY`` must be ``1 / period``) and ``epoch_us``
0 for a free-running DVL (the gateway's ``sync = "estimate"`` estimates the
offset) or the mission epoch for a DVL disciplined to it (``sync =
"mission"``). The count is then the ping's time of validity quantised to the
period: the gateway's ``sensor_time`` maps it back to within half a period.

The A50's ping rate is irregular (it follows the altitude). A ping later than
one period after the last advances the count by more than one, and the
gateway counts the skipped slots as "lost" samples, which they are not but
which costs nothing else: the time is right. Two pings within one slot would
carry the same count, and the second would be rejected by the gateway as a
duplicate; the driver drops it here (``same_slot``) instead. Choose the
period no longer than the shortest ping interval expected (at 26 Hz, 38 ms)
when every ping matters, or the DBC's 200 ms to thin a fast DVL to 5 Hz.

A **clock jump** is a time of validity that runs backwards, or that moves by
more than ``jump_tolerance_s`` more (or less) than the arrival time did since
the last accepted report (the DVL's clock was stepped by NTP or its
PTP/GPS sync). That report is dropped (``clock_jump``) and becomes the new
reference, so a real step costs one report, and a single stray stamp costs
two (itself and the next, which jumps back). The gateway's own timeline
resynchronises on the stepped counter as on a restarted sensor.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Final, Literal, TypeAlias

from protocols.can_frames import (
    DVL_VELOCITY_ID,
    SAMPLE_COUNT_MODULUS,
    VELOCITY_SCALE,
    DvlStatus,
    DvlVelocity,
)

__all__ = [
    "DEFAULT_PORT",
    "MAX_LINE_BYTES",
    "CommandResponse",
    "CounterMapping",
    "DeadReckoning",
    "DropReason",
    "Dropped",
    "LineFramer",
    "Ping",
    "VelocityReport",
    "command_line",
    "encode_response",
    "encode_velocity",
    "parse_command",
    "parse_line",
]

DEFAULT_PORT: Final = 16171
"""The A50's TCP server port."""

MAX_LINE_BYTES: Final = 65536
"""A velocity report is about 1.5 KB; a line beyond this has lost its framing."""

_VELOCITY_LIMIT: Final = 32767 * VELOCITY_SCALE  # m/s, the DBC signal's largest magnitude
_ALTITUDE_LIMIT: Final = 655.34  # m, the largest the DBC's altitude signal holds (all ones: none)
_FOM_LIMIT: Final = 65.535

DropReason: TypeAlias = Literal["malformed", "wrong_type", "overlong", "clock_jump", "same_slot", "out_of_range"]


@dataclass(frozen=True, slots=True)
class VelocityReport:
    """One ``"type": "velocity"`` report, as the DVL sent it (mounted frame, SI units)."""

    vx: float
    vy: float
    vz: float
    fom: float
    covariance: tuple[tuple[float, float, float], ...]
    altitude: float
    velocity_valid: bool
    status: int
    time_of_validity_us: int
    time_of_transmission_us: int
    time_ms: float = 0.0
    format: str = "json_v3"


@dataclass(frozen=True, slots=True)
class DeadReckoning:
    """A ``"type": "position_local"`` report: the DVL's own dead reckoning (not fused here)."""

    ts: float
    x: float
    y: float
    z: float
    std: float


@dataclass(frozen=True, slots=True)
class CommandResponse:
    """A ``"type": "response"`` object: the reply to a command."""

    response_to: str
    success: bool
    error_message: str
    result: Any


@dataclass(frozen=True, slots=True)
class Dropped:
    """A line (or report) not turned into frames, with the reason and a short description."""

    reason: DropReason
    detail: str


Event: TypeAlias = VelocityReport | DeadReckoning | CommandResponse | Dropped


@dataclass(frozen=True, slots=True)
class Ping:
    """A velocity report mapped onto the DBC: the two frames of one ping."""

    velocity: DvlVelocity
    status: DvlStatus


class LineFramer:
    """Newline framing of a byte stream: ``receive(bytes) -> [line | Dropped]``.

    A line without its newline stays buffered; :meth:`reset` (on a dropped
    connection) discards it and says how many bytes were lost in flight.
    """

    def __init__(self, max_line: int = MAX_LINE_BYTES) -> None:
        self._buffer = bytearray()
        self._max = max_line
        self._discarding = False

    def receive(self, data: bytes) -> list[bytes | Dropped]:
        out: list[bytes | Dropped] = []
        self._buffer += data
        while True:
            end = self._buffer.find(b"\n")
            if end < 0:
                break
            line = bytes(self._buffer[:end]).rstrip(b"\r")
            del self._buffer[:end + 1]
            if self._discarding:  # the tail of an overlong line
                self._discarding = False
                continue
            if line.strip():
                out.append(line)
        if len(self._buffer) > self._max:
            if not self._discarding:
                out.append(Dropped("overlong", f"line longer than {self._max} bytes without a newline"))
            self._discarding = True
            self._buffer.clear()
        return out

    def reset(self) -> int:
        """Forget the partial line (the connection it came on is gone); return its length in bytes."""
        lost = len(self._buffer)
        self._buffer.clear()
        self._discarding = False
        return lost


def _number(obj: dict[str, Any], key: str) -> float:
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"field {key!r} is {value!r}, not a finite number")
    return float(value)


def _integer(obj: dict[str, Any], key: str) -> int:
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"field {key!r} is {value!r}, not an integer")
    return value


def _flag(obj: dict[str, Any], key: str) -> bool:
    value = obj.get(key)
    if not isinstance(value, bool):
        raise ValueError(f"field {key!r} is {value!r}, not true or false")
    return value


def _covariance(obj: dict[str, Any]) -> tuple[tuple[float, float, float], ...]:
    value = obj.get("covariance")
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError(f"field 'covariance' is {value!r}, not a 3x3 matrix")
    rows = []
    for row in value:
        if not isinstance(row, list) or len(row) != 3:
            raise ValueError(f"field 'covariance' has a row {row!r}, not 3 numbers")
        rows.append(tuple(_number({"c": c}, "c") for c in row))
    return tuple((r[0], r[1], r[2]) for r in rows)


def _velocity(obj: dict[str, Any]) -> VelocityReport:
    fmt = obj.get("format", "")
    return VelocityReport(
        vx=_number(obj, "vx"), vy=_number(obj, "vy"), vz=_number(obj, "vz"), fom=_number(obj, "fom"),
        covariance=_covariance(obj), altitude=_number(obj, "altitude"),
        velocity_valid=_flag(obj, "velocity_valid"), status=_integer(obj, "status"),
        time_of_validity_us=_integer(obj, "time_of_validity"),
        time_of_transmission_us=_integer(obj, "time_of_transmission"),
        time_ms=_number(obj, "time") if "time" in obj else 0.0,
        format=fmt if isinstance(fmt, str) else "")


def parse_line(line: bytes) -> Event:
    """One line of the A50's TCP stream as an event; never raises."""
    try:
        obj = json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return Dropped("malformed", f"not JSON: {exc}")
    if not isinstance(obj, dict):
        return Dropped("malformed", f"a JSON {type(obj).__name__}, not an object")
    kind = obj.get("type")
    try:
        if kind == "velocity":
            return _velocity(obj)
        if kind == "position_local":
            return DeadReckoning(_number(obj, "ts"), _number(obj, "x"), _number(obj, "y"), _number(obj, "z"),
                                 _number(obj, "std"))
        if kind == "response":
            to, message = obj.get("response_to"), obj.get("error_message", "")
            if not isinstance(to, str) or not isinstance(message, str):
                raise ValueError("field 'response_to' or 'error_message' is not a string")
            return CommandResponse(to, _flag(obj, "success"), message, obj.get("result"))
    except ValueError as exc:
        return Dropped("malformed", f"{kind} report: {exc}")
    return Dropped("wrong_type", f"type {kind!r}")


@dataclass
class CounterMapping:
    """Velocity reports -> the DBC's DVL frames, with the counter derived from the time of validity.

    ``receive(report, arrival_s)`` returns a :class:`Ping` or a
    :class:`Dropped` (``clock_jump``, ``same_slot``, ``out_of_range``);
    ``arrival_s`` is any monotonic clock of the caller (seconds).
    """

    period_s: float = 0.2
    epoch_us: int = 0
    jump_tolerance_s: float = 5.0
    _last_tov_us: int | None = None
    _last_arrival_s: float = 0.0
    _last_slot: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"period_s = {self.period_s!r}: a positive number of seconds is required")

    def slot(self, time_of_validity_us: int) -> int:
        """The unwrapped sample slot of a time of validity (the count before the modulus)."""
        return round((time_of_validity_us - self.epoch_us) / (self.period_s * 1e6))

    def receive(self, report: VelocityReport, arrival_s: float) -> Ping | Dropped:
        tov = report.time_of_validity_us
        if self._last_tov_us is not None:
            moved_s = (tov - self._last_tov_us) * 1e-6
            waited_s = arrival_s - self._last_arrival_s
            if moved_s < 0.0 or abs(moved_s - waited_s) > self.jump_tolerance_s:
                self._last_tov_us, self._last_arrival_s, self._last_slot = tov, arrival_s, self.slot(tov)
                return Dropped("clock_jump", f"time_of_validity moved {moved_s:+.6f} s in {waited_s:.3f} s")
        slot = self.slot(tov)
        if self._last_slot is not None and slot == self._last_slot:
            return Dropped("same_slot", f"a second ping within one {self.period_s:g} s period")
        valid = report.velocity_valid
        if valid and max(abs(report.vx), abs(report.vy), abs(report.vz)) > _VELOCITY_LIMIT:
            return Dropped("out_of_range", f"velocity ({report.vx}, {report.vy}, {report.vz}) m/s")
        self._last_tov_us, self._last_arrival_s, self._last_slot = tov, arrival_s, slot
        count = slot % SAMPLE_COUNT_MODULUS[DVL_VELOCITY_ID]
        velocity = (DvlVelocity(report.vx, report.vy, report.vz, True, True, count) if valid
                    else DvlVelocity(0.0, 0.0, 0.0, False, False, count))
        altitude = report.altitude if 0.0 <= report.altitude <= _ALTITUDE_LIMIT else None
        fom = min(max(report.fom, 0.0), _FOM_LIMIT)
        return Ping(velocity, DvlStatus(fom, altitude, count))


# --------------------------------------------------------------------------
# the other direction: what the DVL sends (for the emulator) and what a driver sends it


def encode_velocity(report: VelocityReport) -> bytes:
    """The report as the A50 sends it: one JSON object and a newline."""
    obj = {
        "time": report.time_ms, "vx": report.vx, "vy": report.vy, "vz": report.vz, "fom": report.fom,
        "covariance": [list(row) for row in report.covariance], "altitude": report.altitude,
        "transducers": [{"id": i, "velocity": 0.0, "distance": report.altitude, "rssi": -30.0, "nsd": -90.0,
                         "beam_valid": report.velocity_valid} for i in range(4)],
        "velocity_valid": report.velocity_valid, "status": report.status, "format": report.format,
        "type": "velocity", "time_of_validity": report.time_of_validity_us,
        "time_of_transmission": report.time_of_transmission_us,
    }
    return json.dumps(obj, separators=(",", ":")).encode() + b"\n"


def encode_response(response_to: str, result: Any, success: bool = True, error_message: str = "") -> bytes:
    obj = {"response_to": response_to, "success": success, "error_message": error_message, "result": result,
           "format": "json_v3", "type": "response"}
    return json.dumps(obj, separators=(",", ":")).encode() + b"\n"


def command_line(command: str, **parameters: Any) -> bytes:
    """A command to the DVL (``get_config``, ``set_config`` with parameters): one line."""
    obj: dict[str, Any] = {"command": command}
    if parameters:
        obj["parameters"] = parameters
    return json.dumps(obj, separators=(",", ":")).encode() + b"\n"


def parse_command(line: bytes) -> tuple[str, dict[str, Any]] | None:
    """A command line as the DVL reads it (for the emulator); ``None`` if it is not one."""
    try:
        obj = json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(obj, dict) or not isinstance(obj.get("command"), str):
        return None
    parameters = obj.get("parameters", {})
    return obj["command"], parameters if isinstance(parameters, dict) else {}
