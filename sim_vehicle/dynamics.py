"""Truth kinematics of a vehicle in the horizontal plane, and its guidance.

A unicycle at constant speed with a turn-rate limit, steered by
line-of-sight guidance along the leg between the previous and the next
waypoint. Guidance sees only the autopilot's position estimate, so a wrong
estimate becomes a real track error.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

from sim_vehicle.sensors import wrap


@dataclass
class Body:
    x: float
    y: float
    theta: float
    speed: float = 0.0
    yaw_rate: float = 0.0

    def step(self, dt: float, commanded_heading: float | None, cruise_speed: float,
             max_turn_rate: float, heading_gain: float = 0.5) -> None:
        """Turn toward ``commanded_heading`` (rate-limited) at cruise speed, or stop."""
        if commanded_heading is None:
            self.speed = 0.0
            self.yaw_rate = 0.0
            return
        self.speed = cruise_speed
        err = wrap(commanded_heading - self.theta)
        self.yaw_rate = max(-max_turn_rate, min(max_turn_rate, heading_gain * err))
        # turn, then step (the convention of every model here)
        self.theta = wrap(self.theta + self.yaw_rate * dt)
        self.x += self.speed * dt * math.cos(self.theta)
        self.y += self.speed * dt * math.sin(self.theta)


def line_of_sight_heading(position: tuple[float, float], previous: tuple[float, float] | None,
                          target: tuple[float, float], lookahead: float) -> float:
    """Heading toward a point ``lookahead`` metres ahead on the leg previous -> target."""
    px, py = position
    tx, ty = target
    if previous is None:
        return math.atan2(ty - py, tx - px)
    ax, ay = previous
    lx, ly = tx - ax, ty - ay
    length = math.hypot(lx, ly)
    if length < 1e-6:
        return math.atan2(ty - py, tx - px)
    ux, uy = lx / length, ly / length
    along = (px - ax) * ux + (py - ay) * uy
    cross = -(px - ax) * uy + (py - ay) * ux
    aim = min(along + lookahead, length)
    aim_x, aim_y = ax + aim * ux, ay + aim * uy
    if abs(cross) > lookahead:  # far off the leg: head straight back to it
        aim_x, aim_y = ax + max(along, 0.0) * ux, ay + max(along, 0.0) * uy
    return math.atan2(aim_y - py, aim_x - px)


class TruthHistory:
    """The recent true poses, to ask where the vehicle was at a given mission time.

    Messages are stamped with their time of validity but processed when they
    arrive; looking their time up here keeps a late message from being paired
    with a later pose. Between samples the pose is interpolated; past the
    newest it is the newest (never more than a physics step ahead).
    """

    def __init__(self, keep_s: float) -> None:
        self.keep_s = keep_s
        self._t: deque[float] = deque()
        self._pose: deque[tuple[float, float, float]] = deque()

    def append(self, t: float, x: float, y: float, theta: float) -> None:
        self._t.append(t)
        self._pose.append((x, y, theta))
        while self._t[0] < t - self.keep_s:
            self._t.popleft()
            self._pose.popleft()

    @property
    def newest(self) -> float:
        """The time of the newest pose (-inf before the first)."""
        return self._t[-1] if self._t else -math.inf

    def at(self, t: float, default: tuple[float, float, float]) -> tuple[float, float, float]:
        if not self._t:
            return default
        i = bisect.bisect_left(self._t, t)
        if i == 0:
            return self._pose[0]
        if i >= len(self._t):
            return self._pose[-1]
        t0, t1 = self._t[i - 1], self._t[i]
        (x0, y0, h0), (x1, y1, h1) = self._pose[i - 1], self._pose[i]
        w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return x0 + w * (x1 - x0), y0 + w * (y1 - y0), wrap(h0 + w * wrap(h1 - h0))
