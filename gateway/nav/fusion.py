"""Sensor fusion: decoded sensor frames and USBL pings in, filter steps out.

Pure logic (no I/O, no clock): every call carries the time of validity of
what it brings. Between filter steps the gyro yaw rate and the DVL forward
velocity are integrated into the paper's input ``u = [d, omega]``; a step is
closed when sensor time crosses the next step boundary, then the step's
compass readings (each carried to the step's end by the gyro) are applied.

Successive fixes from one beacon share its constant error (sound speed,
clock offset, array calibration: eq. 9's constant part). Treated as
independent they would make the filter overconfident after a pass, so the
k-th fix of a pass is fused with ``R_k = models.pass_inflation(k) R``: the
information a pass gives saturates at what its constant error allows.

USBL fixes are applied at their time of validity (the receive time), not at
arrival: a fix for a time inside an already closed step rewinds the filter
to that step's start, splits the step at the fix, and replays the later
steps from their recorded inputs. History is bounded (``HISTORY_S``); a fix
older than that is counted as stale and dropped.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from gateway.nav import models
from gateway.nav.filter import FilterParams, NavFilter, NavState
from gateway.nav.models import FloatArray
from protocols.acoustic import UsblPing
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate, SensorFrame

# Past this without a usable DVL velocity the estimate is reported degraded.
DVL_STALE_S = 3.0
# DVL noise is inflated this much while dead-reckoning on a held velocity.
HELD_VELOCITY_INFLATION = 5.0
# How far back a late fix can still be applied at its time of validity.
HISTORY_S = 30.0
# A beacon not heard for this long starts a new pass (its fixes count afresh).
PASS_GAP_S = 120.0


@dataclass(frozen=True, slots=True)
class Beacon:
    """A deployed beacon in the local frame (from its surveyed position)."""

    beacon_id: int
    x: float
    y: float
    depth: float


@dataclass(frozen=True, slots=True)
class Fix:
    time: float
    slant: float
    azimuth: float
    beacon_xy: tuple[float, float]
    dz: float
    noise_scale: float = 1.0


@dataclass(slots=True)
class StepRecord:
    """A closed step: enough to replay it after a late fix."""

    before: tuple[float, FloatArray, FloatArray]
    t_end: float
    u: FloatArray
    input_scale: float
    compass: float | None
    fixes: list[Fix] = field(default_factory=list)


class Fusion:
    def __init__(self, x0: float, y0: float, theta0: float, params: FilterParams, t0: float,
                 sigma_xy0: float = 1.0, sigma_theta0: float = math.radians(1.0)) -> None:
        self.filter = NavFilter(np.array([x0, y0, theta0, 0.0, 0.0]),
                                params.initial_covariance(sigma_xy0, sigma_theta0), params, time=t0)
        self.params = params
        self.counters: Counter[str] = Counter()
        self.depth = 0.0
        # steps on a grid of mission time (the first one is shorter), not on the first frame's time
        self._step_end = (math.floor(t0 / params.step_s) + 1) * params.step_s
        self._d = 0.0
        self._omega = 0.0
        self._held = False
        self._imu_t: float | None = None
        self._imu_rate = 0.0
        self._dvl_t: float | None = None
        self._vx = 0.0
        self._last_good_dvl_t = t0
        self._compass: list[tuple[float, float]] = []  # (reading, omega integrated at its time)
        self._pending: list[Fix] = []
        self._history: deque[StepRecord] = deque()
        self._passes: dict[int, tuple[int, float]] = {}  # beacon id -> (fixes this pass, last heard)

    @property
    def degraded(self) -> bool:
        """Dead-reckoning on a held DVL velocity for longer than ``DVL_STALE_S``."""
        return self.filter.time - self._last_good_dvl_t > DVL_STALE_S

    def health(self) -> str:
        return "degraded" if self.degraded else "ok"

    def on_frame(self, frame: SensorFrame, t: float) -> list[NavState]:
        """Take one decoded CAN frame valid at ``t``; return the filter steps it closed."""
        states = self._advance(t)
        if isinstance(frame, ImuRate):
            self._imu_rate = frame.yaw_rate
            self._imu_t = t
        elif isinstance(frame, DvlVelocity):
            self.counters["dvl_frames"] += 1
            if frame.bottom_lock and frame.velocity_valid:
                self._vx = frame.vx
                self._last_good_dvl_t = t
            else:
                # Never fused as zero velocity: keep integrating the last good one.
                self.counters["dvl_no_lock"] += 1
            self._dvl_t = t
        elif isinstance(frame, ImuAttitude):
            self._compass.append((frame.heading, self._omega))
        elif isinstance(frame, Depth):
            self.depth = frame.depth
        return states

    def on_usbl(self, ping: UsblPing, beacon: Beacon) -> list[NavState]:
        """Apply a USBL fix at its time of validity; return the new current state if it changed."""
        count, last = self._passes.get(beacon.beacon_id, (0, -math.inf))
        count = 1 if ping.rx_time - last > PASS_GAP_S else count + 1
        self._passes[beacon.beacon_id] = (count, max(last, ping.rx_time))
        fix = Fix(ping.rx_time, (ping.rx_time - ping.tx_time) * self.params.usbl.sound_speed,
                  ping.azimuth, (beacon.x, beacon.y), beacon.depth - self.depth,
                  float(models.pass_inflation(count, self.params.usbl.random_to_constant)))
        if fix.time > self.filter.time:
            self._pending.append(fix)
            return []
        k = next((i for i, r in enumerate(self._history) if r.before[0] < fix.time <= r.t_end), None)
        if k is None:
            self.counters["fixes_stale"] += 1
            return []
        record = self._history[k]
        record.fixes.append(fix)
        record.fixes.sort(key=lambda f: f.time)
        self.counters["fixes_replayed"] += 1
        self.filter.restore(record.before)
        for later in list(self._history)[k:]:
            later.before = self.filter.snapshot()
            self._run_step(later, new_fix=fix)
        return [self.filter.state()]

    def _advance(self, t: float) -> list[NavState]:
        """Integrate the held rates up to ``t``, closing every step boundary crossed."""
        states = []
        while t >= self._step_end:
            self._integrate_to(self._step_end)
            states.append(self._close_step())
        self._integrate_to(t)
        return states

    def _integrate_to(self, t: float) -> None:
        if self._imu_t is not None and t > self._imu_t:
            self._omega += self._imu_rate * (t - self._imu_t)
            self._imu_t = t
        if self._dvl_t is not None and t > self._dvl_t:
            self._d += self._vx * (t - self._dvl_t)
            self._held |= t - self._last_good_dvl_t > DVL_STALE_S
            self._dvl_t = t

    def _close_step(self) -> NavState:
        t = self._step_end
        compass = None
        if self._compass:
            # Carry each reading to the step's end with the gyro's rotation since it.
            s = sum(math.sin(z + self._omega - w) for z, w in self._compass)
            c = sum(math.cos(z + self._omega - w) for z, w in self._compass)
            compass = math.atan2(s, c)
        record = StepRecord(self.filter.snapshot(), t, np.array([self._d, self._omega]),
                            HELD_VELOCITY_INFLATION if self._held else 1.0, compass,
                            [f for f in self._pending if f.time <= t])
        self._pending = [f for f in self._pending if f.time > t]
        self._run_step(record, new_fix=None, first=True)
        self._history.append(record)
        while self._history and self._history[0].t_end < t - HISTORY_S:
            self._history.popleft()
        self.counters["filter_steps"] += 1
        self.counters["cholesky_recoveries"] = self.filter.cholesky_recoveries
        self._d = self._omega = 0.0
        self._held = False
        self._compass.clear()
        self._step_end = t + self.params.step_s
        return self.filter.state()

    def _run_step(self, record: StepRecord, new_fix: Fix | None, first: bool = False) -> None:
        """Predict through the step, splitting it at each fix; then the compass.

        Counters count each measurement once: compass and fixes on the step's
        first run, a late fix when it is inserted.
        """
        t0 = record.before[0]
        span = record.t_end - t0
        done = 0.0
        for fix in record.fixes:
            frac = (fix.time - t0) / span
            self.filter.predict(record.u * (frac - done), fix.time, record.input_scale)
            done = frac
            result = self.filter.update_usbl(fix.slant, fix.azimuth, np.asarray(fix.beacon_xy), fix.dz,
                                             fix.noise_scale)
            if first or fix is new_fix:
                self.counters["fixes_accepted" if result.accepted else "fixes_rejected"] += 1
        self.filter.predict(record.u * (1.0 - done), record.t_end, record.input_scale)
        if record.compass is not None:
            result = self.filter.update_compass(record.compass)
            if first:
                self.counters["compass_accepted" if result.accepted else "compass_rejected"] += 1
