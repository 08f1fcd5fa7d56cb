"""Physical plausibility of decoded sensor frames: what the vehicle cannot do is not a measurement.

Why this exists
---------------
The codec accepts any well-formed 8-byte frame, and a frame of random bytes
is well formed. In the issue's fault runs such frames were fused: a yaw rate
of -1.76 rad/s, depths of 156 058 m and -446 200 m (the bad depth went on to
the autopilot). The filter's gates only see innovations against its own
estimate, and they cannot judge a depth that nothing else measures, so the
limits of the vehicle itself come first. An implausible frame is rejected
and counted like a malformed one, and it never reaches the filter or the
autopilot.

What is checked
---------------
* ``IMU_RATE``: ``|yaw rate| <= max_yaw_rate_rad_s``, and the pitch and roll
  rates within ``max_pitch_roll_rate_rad_s``.
* ``IMU_ATTITUDE``: ``|roll|`` and ``|pitch|`` within their limits, and the
  compass heading's change since the previous accepted reading, across the
  wrap at +-pi, no more than ``max_heading_rate_rad_s * dt +
  heading_noise_rad``. The noise allowance keeps two noisy readings close in
  time from being read as a turn.
* ``DVL_VELOCITY``: when :attr:`~protocols.can_frames.DvlVelocity.usable`,
  the horizontal speed over ground ``hypot(vx, vy) <= max_speed_mps`` and
  ``|vz| <= max_vertical_speed_mps``. An unusable frame (no bottom lock, or
  no valid solution) is plausible *as a frame*. Its zeros are not a
  velocity, so they are not checked as one (the fusion treats the frame as a
  missing measurement).
* ``DVL_STATUS``: ``figure_of_merit <= max_figure_of_merit_mps``; a DVL
  reporting a worse one admits its velocity is no use. Altitude, when
  reported, is no more than ``max_altitude_m``.
* ``DEPTH``: within ``[min_depth_m, max_depth_m]``, and its change since the
  previous accepted depth no more than ``max_depth_rate_mps * dt +
  depth_noise_m``.

The rate checks keep their reference
------------------------------------
A rate check compares with the last *accepted* reading, never with a
rejected one, so a spike cannot move the reference. It also cannot lock
itself out: ``dt`` grows while readings are rejected, so the allowance
grows, and a reference that was wrong (the very first reading can only be
checked against the absolute limits) is replaced once ``reanchor_after``
consecutive rejected readings agree with each other at the allowed rate.
That is a real change, not a spike: the checker re-anchors on them and
counts it (:attr:`Plausibility.reanchors`).

Limits from the vehicle
-----------------------
:meth:`PlausibilityLimits.for_vehicle` derives the limits from the cruise
speed, the maximum turn rate and the water depth (the gateway's
configuration). The defaults are that derivation for a small AUV: 2 m/s,
10 deg/s, 300 m of water. Every margin is in the helpers below, one rule
each, with its reason. None of them is tight. The limits exist to catch
what cannot be; the filter's gates catch what is merely unlikely.

Pure: the caller passes each frame's time of validity; no clock is read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, TypeAlias

from protocols.can_frames import (
    Depth,
    DvlStatus,
    DvlVelocity,
    ImuAttitude,
    ImuRate,
    SensorFrame,
)

__all__ = ["Plausibility", "PlausibilityLimits"]

# a small AUV (REMUS 100 class; the simulator's): the defaults are for_vehicle() of these
_SMALL_AUV_SPEED_MPS: Final = 2.0
_SMALL_AUV_TURN_RAD_S: Final = math.radians(10.0)
_SMALL_AUV_WATER_M: Final = 300.0


def _rate_limit(max_turn_rate_rad_s: float) -> float:
    """Yaw (and compass heading) rate: twice the autopilot's turn limit (overshoot, a wave's yaw)
    plus 0.05 rad/s (3 deg/s) for gyro noise, many sigma of a navigation gyro's per-sample noise."""
    return 2.0 * max_turn_rate_rad_s + 0.05


def _speed_limit(cruise_speed_mps: float) -> float:
    """Speed over ground (the DVL's bottom track): 1.5 times cruise (full thrust) plus 1.5 m/s of
    current, which bottom tracking adds."""
    return 1.5 * cruise_speed_mps + 1.5


def _vertical_speed_limit(cruise_speed_mps: float) -> float:
    """Body-frame heave: a torpedo hull moves along its axis; half the cruise speed (angle of attack,
    waves near the surface) plus 0.5 m/s."""
    return 0.5 * cruise_speed_mps + 0.5


def _depth_rate_limit(cruise_speed_mps: float) -> float:
    """Change of depth: cruise speed at a 45 deg dive, plus 0.5 m/s (waves on the pressure sensor)."""
    return cruise_speed_mps * math.sin(math.pi / 4.0) + 0.5


def _depth_limit(water_depth_m: float) -> float:
    """The sensor cannot be below the seabed: the water depth plus 10 % and 10 m (tide, chart error)."""
    return 1.1 * water_depth_m + 10.0


def _figure_of_merit_limit(cruise_speed_mps: float) -> float:
    """A DVL claiming an error above a quarter of the cruise speed admits its velocity is no use."""
    return 0.25 * cruise_speed_mps


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} is {value!r}; a finite number > 0 is required")


@dataclass(frozen=True, slots=True)
class PlausibilityLimits:
    """Bounds a plausible frame stays within (SI: rad, rad/s, m, m/s).

    The defaults are :meth:`for_vehicle` of a small AUV (2 m/s cruise,
    10 deg/s turns, 300 m of water): yaw and heading rates 0.399 rad/s,
    speed over ground 4.5 m/s, heave 1.5 m/s, depth -2 .. 340 m changing
    by up to 1.91 m/s, a figure of merit up to 0.5 m/s, altitude up to
    340 m. The other fields do not depend on the vehicle's configuration:
    pitch and roll rates 1 rad/s, roll 0.8 rad (46 deg; a torpedo hull
    rolls little), pitch 1.0 rad (57 deg), compass noise 0.15 rad (6 sigma
    of the difference of two readings at 1 deg each), depth noise 0.5 m,
    and re-anchoring after 5 agreeing rejections.
    """

    max_yaw_rate_rad_s: float = _rate_limit(_SMALL_AUV_TURN_RAD_S)
    max_pitch_roll_rate_rad_s: float = 1.0
    max_speed_mps: float = _speed_limit(_SMALL_AUV_SPEED_MPS)
    max_vertical_speed_mps: float = _vertical_speed_limit(_SMALL_AUV_SPEED_MPS)
    min_depth_m: float = -2.0
    max_depth_m: float = _depth_limit(_SMALL_AUV_WATER_M)
    max_depth_rate_mps: float = _depth_rate_limit(_SMALL_AUV_SPEED_MPS)
    depth_noise_m: float = 0.5
    max_heading_rate_rad_s: float = _rate_limit(_SMALL_AUV_TURN_RAD_S)
    heading_noise_rad: float = 0.15
    max_roll_rad: float = 0.8
    max_pitch_rad: float = 1.0
    max_figure_of_merit_mps: float = _figure_of_merit_limit(_SMALL_AUV_SPEED_MPS)
    max_altitude_m: float = _depth_limit(_SMALL_AUV_WATER_M)
    reanchor_after: int = 5

    def __post_init__(self) -> None:
        for name in ("max_yaw_rate_rad_s", "max_pitch_roll_rate_rad_s", "max_speed_mps",
                     "max_vertical_speed_mps", "max_depth_m", "max_depth_rate_mps", "depth_noise_m",
                     "max_heading_rate_rad_s", "heading_noise_rad", "max_roll_rad", "max_pitch_rad",
                     "max_figure_of_merit_mps", "max_altitude_m"):
            _positive(name, getattr(self, name))
        if not math.isfinite(self.min_depth_m) or self.min_depth_m >= self.max_depth_m:
            raise ValueError(f"min_depth_m is {self.min_depth_m!r}; a finite number below max_depth_m "
                             f"({self.max_depth_m!r}) is required")
        if isinstance(self.reanchor_after, bool) or not isinstance(self.reanchor_after, int) \
                or self.reanchor_after < 2:
            raise ValueError(f"reanchor_after is {self.reanchor_after!r}; an integer >= 2 is required")

    @classmethod
    def for_vehicle(cls, cruise_speed_mps: float, max_turn_rate_rad_s: float,
                    water_depth_m: float) -> PlausibilityLimits:
        """The limits of a vehicle cruising at ``cruise_speed_mps``, turning at up to
        ``max_turn_rate_rad_s``, in ``water_depth_m`` of water (the margins: module helpers)."""
        _positive("cruise_speed_mps", cruise_speed_mps)
        _positive("max_turn_rate_rad_s", max_turn_rate_rad_s)
        _positive("water_depth_m", water_depth_m)
        return cls(
            max_yaw_rate_rad_s=_rate_limit(max_turn_rate_rad_s),
            max_speed_mps=_speed_limit(cruise_speed_mps),
            max_vertical_speed_mps=_vertical_speed_limit(cruise_speed_mps),
            max_depth_m=_depth_limit(water_depth_m),
            max_depth_rate_mps=_depth_rate_limit(cruise_speed_mps),
            max_heading_rate_rad_s=_rate_limit(max_turn_rate_rad_s),
            max_figure_of_merit_mps=_figure_of_merit_limit(cruise_speed_mps),
            max_altitude_m=_depth_limit(water_depth_m),
        )


_Change: TypeAlias = Callable[[float, float], float]


def _heading_change(a: float, b: float) -> float:
    """``a - b`` wrapped to [-pi, pi]: 3.1 to -3.1 rad is a change of 0.083 rad, not of 6.2."""
    return math.remainder(a - b, 2.0 * math.pi)


def _linear_change(a: float, b: float) -> float:
    return a - b


class _RateGate:
    """The change of one signal between accepted readings, against a rate and a noise allowance."""

    __slots__ = ("_change", "_last", "_max_rate", "_noise", "_reanchor_after", "_run", "reanchors")

    def __init__(self, max_rate: float, noise: float, reanchor_after: int, change: _Change) -> None:
        self._max_rate, self._noise, self._reanchor_after = max_rate, noise, reanchor_after
        self._change = change
        self._last: tuple[float, float] | None = None  # (value, time) of the last accepted reading
        self._run: list[tuple[float, float]] = []  # consecutive rejected readings agreeing with each other
        self.reanchors = 0

    def _fits(self, value: float, time: float, ref: tuple[float, float]) -> tuple[bool, float, float]:
        change = self._change(value, ref[0])
        allowed = self._max_rate * max(0.0, time - ref[1]) + self._noise
        return abs(change) <= allowed, change, allowed

    def check(self, value: float, time: float) -> tuple[float, float] | None:
        """None if plausible (and then the new reference), else (change, allowed)."""
        if self._last is None:
            self._last, self._run = (value, time), []
            return None
        ok, change, allowed = self._fits(value, time, self._last)
        if ok:
            self._last, self._run = (value, time), []
            return None
        if self._run and self._fits(value, time, self._run[-1])[0]:
            self._run.append((value, time))
        else:
            self._run = [(value, time)]
        if len(self._run) >= self._reanchor_after:
            self._last, self._run = (value, time), []
            self.reanchors += 1
            return None
        return change, allowed

    def reset(self) -> None:
        self._last, self._run = None, []


class Plausibility:
    """Checks decoded frames against :class:`PlausibilityLimits`, keeping the few readings it needs.

    ``check(frame, time)`` with the frame's time of validity (mission s)
    returns the reason an implausible frame is rejected, or None. Only a
    plausible frame updates the state (the previous accepted heading and
    depth, with their times).
    """

    __slots__ = ("_depth", "_heading", "_limits")

    def __init__(self, limits: PlausibilityLimits | None = None) -> None:
        self._limits = limits if limits is not None else PlausibilityLimits()
        lim = self._limits
        self._heading = _RateGate(lim.max_heading_rate_rad_s, lim.heading_noise_rad, lim.reanchor_after,
                                  _heading_change)
        self._depth = _RateGate(lim.max_depth_rate_mps, lim.depth_noise_m, lim.reanchor_after, _linear_change)

    @property
    def limits(self) -> PlausibilityLimits:
        return self._limits

    @property
    def reanchors(self) -> int:
        """How often a rate check took a new reference after agreeing rejections (heading and depth)."""
        return self._heading.reanchors + self._depth.reanchors

    def reset(self) -> None:
        """Forget the previous readings (e.g. after a sensor restart)."""
        self._heading.reset()
        self._depth.reset()

    def check(self, frame: SensorFrame, time: float) -> str | None:
        """The reason ``frame`` (valid at ``time``) is implausible, or None if it is plausible."""
        if not math.isfinite(time):
            raise ValueError(f"time is {time!r}; a finite time of validity is required")
        lim = self._limits
        if isinstance(frame, ImuRate):
            return (_beyond("IMU_RATE", "yaw rate", frame.yaw_rate, lim.max_yaw_rate_rad_s, "rad/s")
                    or _beyond("IMU_RATE", "pitch rate", frame.pitch_rate, lim.max_pitch_roll_rate_rad_s, "rad/s")
                    or _beyond("IMU_RATE", "roll rate", frame.roll_rate, lim.max_pitch_roll_rate_rad_s, "rad/s"))
        if isinstance(frame, ImuAttitude):
            reason = (_beyond("IMU_ATTITUDE", "roll", frame.roll, lim.max_roll_rad, "rad")
                      or _beyond("IMU_ATTITUDE", "pitch", frame.pitch, lim.max_pitch_rad, "rad")
                      or _beyond("IMU_ATTITUDE", "heading", frame.heading, math.pi, "rad"))
            if reason is not None:
                return reason
            return _rate_reason("IMU_ATTITUDE", "heading", self._heading.check(frame.heading, time), "rad")
        if isinstance(frame, DvlVelocity):
            if not frame.usable:
                return None  # a missing measurement, not a velocity: nothing to judge
            if not math.hypot(frame.vx, frame.vy) <= lim.max_speed_mps:
                return (f"DVL_VELOCITY: horizontal speed {math.hypot(frame.vx, frame.vy):.3f} m/s is beyond "
                        f"{lim.max_speed_mps:.3f} m/s")
            return _beyond("DVL_VELOCITY", "vz", frame.vz, lim.max_vertical_speed_mps, "m/s")
        if isinstance(frame, DvlStatus):
            if not 0.0 <= frame.figure_of_merit <= lim.max_figure_of_merit_mps:
                return (f"DVL_STATUS: figure of merit {frame.figure_of_merit:.3f} m/s is beyond "
                        f"{lim.max_figure_of_merit_mps:.3f} m/s: the DVL's velocity is no use")
            if frame.altitude is not None and not 0.0 <= frame.altitude <= lim.max_altitude_m:
                return f"DVL_STATUS: altitude {frame.altitude:.2f} m is beyond {lim.max_altitude_m:.2f} m"
            return None
        if isinstance(frame, Depth):
            if not lim.min_depth_m <= frame.depth <= lim.max_depth_m:
                return (f"DEPTH: depth {frame.depth:.3f} m is outside "
                        f"[{lim.min_depth_m:g}, {lim.max_depth_m:g}] m")
            return _rate_reason("DEPTH", "depth", self._depth.check(frame.depth, time), "m")
        raise TypeError(f"cannot check {type(frame).__name__}: not a sensor frame of protocols.can_frames")


def _beyond(frame: str, name: str, value: float, limit: float, unit: str) -> str | None:
    if abs(value) <= limit:  # False for NaN as well
        return None
    return f"{frame}: {name} {value:+.4f} {unit} is beyond +-{limit:.4f} {unit}"


def _rate_reason(frame: str, name: str, verdict: tuple[float, float] | None, unit: str) -> str | None:
    if verdict is None:
        return None
    change, allowed = verdict
    return (f"{frame}: {name} changed by {change:+.4f} {unit} since the last accepted reading, "
            f"more than the {allowed:.4f} {unit} its rate limit allows")
