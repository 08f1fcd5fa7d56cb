"""Sensor fusion: decoded sensor frames and USBL pings in, filter steps out.

Pure logic (no I/O, no clock): every call carries the time of validity of
what it brings. Between filter steps the gyro yaw rate and the DVL forward
velocity are integrated into the paper's input ``u = [d, omega]``; a step is
closed when sensor time crosses the next step boundary, then the step's
compass readings (each carried to the step's end by the gyro) are applied.
A frame older than the last closed step cannot be used any more: it is
counted (``late_frames``) and dropped, never integrated at the wrong time.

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

No lockout
----------
A gate protects the filter from bad measurements, and locks it out once the
estimate itself is wrong by more than the gate: every measurement that could
correct it is then rejected (the demo's 485 rejected compass readings while
the estimate drove 1.5 km the wrong way). robot_localization's per-sensor
``*_rejection_threshold`` is such a gate with no way back; ArduPilot's EKF3
times the failures out instead: magnetometer innovations failing for
``magFailTimeLimit_ms`` (10 s) declare the compass failed, and GPS position
innovations failing for ``gpsRetryTimeNoTAS_ms`` (7 s) reset the position to
the GPS. This module follows EKF3, with the bar set for what each sensor is.

* **Heading reset.** ``heading_reset_after`` compass updates in a row (one
  per filter step, 15 s at the defaults) whose innovation is large (rejected,
  or accepted beyond 99 % of its predicted spread: an innovation that stays
  large without crossing the gate counts too) mean the heading is wrong, not
  the compass: a compass spike or a magnetic anomaly lasts seconds, and the
  gyro cannot be trusted over the compass for longer. The heading is then
  re-initialised from the compass, ``theta = reading - estimated bias``, with
  a wide variance (``heading_reset_sigma_rad``) and no cross-covariances: the
  bias estimate may have absorbed part of the error, and the old correlations
  described a heading the filter no longer holds. The reading that resets is
  not fused as well (that would count it twice). The reset is applied at the
  *first* step of the run, if it is still in the history, and the run's steps
  are replayed: their compass readings are then fused, and their positions
  dead-reckoned on the right heading, so the error of the run does not stay
  in the position. The part of a run older than the history cannot be
  replayed: the position error a heading error of the reset's size could
  have caused over the distance run then is added to the position variance.
  A heading whose sigma has grown wider than a reset's (an IMU gap, a wide
  prior) is re-initialised from the next compass reading in the same way:
  the Gaussian update would move position by correlations that no longer
  mean anything. There is no cap on the number of resets (EKF3 caps its
  emergency yaw resets; a cap is a lockout): each is counted
  (``heading_resets``) and logged.
* **Position reset.** A USBL fix carries much less than a GPS fix (one range
  and one bearing through an estimated heading), acoustic outliers are
  common (multipath), and a fix is a thing an adversary can forge. So the
  bar is high: ``position_reset_after`` rejected fixes in a row (15) spanning
  at least ``position_reset_min_span_s`` (20 s), whose implied positions
  (each fix's position of the AUV given the beacon, its range and bearing and
  the estimated heading, taken relative to the estimate at its time) agree
  with each other within their own noise: a chi-square test of their spread
  about their weighted mean, with eq. 9's covariance of one fix, the
  heading's lever arm and the dead-reckoning drift between them. Fixes that
  agree with each other and not with the filter mean the filter is wrong. A
  wild fix breaks the run (the oldest fixes are dropped until the rest agree
  again); a short burst does not span the time. The position covariance is
  then inflated by the squared mean offset (so the next fix sits at about one
  sigma and is fused; EKF3 resets the position to the GPS outright, but a
  single fix cannot set a position): at the run's oldest fix still in the
  history, and the run is replayed so its fixes are fused. Counted
  (``position_resets``) and logged. Security: this lets a run of consistent
  fixes from a known beacon move the estimate; only fixes from beacons known
  to ``Fusion``'s caller are fused at all, and a later issue restricts them
  to the ids of deployed beacons. A forger needs a beacon id, its surveyed
  position and twenty seconds of self-consistent fixes, and shows as degraded
  all along.
* **Gaps in the inertial data.** The last gyro rate is held for
  ``imu_gap_s`` past its sample (a few sample periods, for jitter), not
  longer: extrapolating a rate over a gap turned the heading by -18 and
  -124 deg. Beyond it, the heading change is taken as zero (an AUV on a lane
  holds its heading: the likeliest turn is none), and the heading variance
  grows by what a turn at up to ``max_yaw_rate_rad_s`` could cause, as a
  uniform bound: ``(r T)^2 / 3`` after ``T`` unobserved seconds (``T``
  restarts at each accepted compass reading, which observes the heading).
  It grows up to ``GAP_HEADING_SIGMA`` (15 deg), not further: the unscented
  transform shortens the mean step by ``1 - E[cos e]``, 3.4 % at 15 deg but
  13 % at 30 deg (13 m of error after a minute on a straight lane), and with
  filterpy's scaled sigma points (alpha 0.3, a central weight near -10) a
  heading sigma past about 1 rad makes the mean step go *backwards* (the
  mean of ``cos`` over the points is -0.4 at 1.8 rad). What the bound holds
  beyond that is carried by the position instead: on a heading that is not
  known, a step of ``d`` can end anywhere within ``d``, so the position
  variance grows as ``D^2``, ``D`` the distance run since the bound passed
  that sigma, and the next compass reading re-initialises the heading (an
  alignment, counted as a heading reset). Counted (``imu_gaps``). A held
  DVL velocity (no bottom lock, or no frames) is not white noise either: its
  error is the speed change it misses, a constant over the gap, so the
  along-track variance grows as ``(sigma_v T)^2`` past ``dvl_gap_s``, not as
  ``T`` (the earlier 5x inflation of the white noise gave 1.9 m after 60 s
  where a 0.1 m/s change gives 6 m). Counted (``dvl_gaps``).

Honest confidence
-----------------
``degraded_reasons()`` says why the reported covariance may not bound the
error; ``health()`` is "degraded" while there is any:

* ``dvl_stale``: no usable DVL velocity for ``DVL_STALE_S``;
* ``imu_gap``: no gyro rate for ``imu_gap_s``, and after the gap, if the
  turn it could hide exceeds the converged heading sigma, until converged;
* ``compass_rejected``: the current run of large compass innovations holds a
  rejected reading (the compass or the estimate is wrong: the filter cannot
  tell yet);
* ``heading_reset``: a heading reset, until converged: heading sigma under
  ``heading_converged_sigma_rad`` (or twice the compass's own, if larger) and
  ``converged_after`` accepted compass updates in a row;
* ``fixes_rejected``: two or more mutually consistent fixes rejected in a row
  (within ``PASS_GAP_S`` of the filter's time);
* ``position_reset``: a position reset, until ``converged_after`` fixes in a
  row are accepted;
* ``nis_high``: the normalised innovations of the last ``nis_window``
  accepted updates sum above their chi-square band (99.9 %).

Decisions (a run's reset, an alignment) are taken on a measurement's first
evaluation and recorded in the step; replays after a late fix repeat them
rather than decide again, so a replay is deterministic and counters count
each event once.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field, replace

import numpy as np

from gateway.nav import models
from gateway.nav.filter import FilterParams, NavFilter, NavState, UpdateResult
from gateway.nav.models import FloatArray
from protocols.acoustic import UsblPing
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate, SensorFrame

log = logging.getLogger(__name__)

# Past this without a usable DVL velocity the estimate is reported degraded.
DVL_STALE_S = 3.0
# How far back a late fix can still be applied at its time of validity.
HISTORY_S = 30.0
# A beacon not heard for this long starts a new pass (its fixes count afresh); a run of
# rejected fixes with a silence this long in it starts afresh too.
PASS_GAP_S = 120.0
# A compass innovation beyond this quantile of its predicted spread is "large" even when
# accepted: a healthy filter sees one in a hundred, a run of them means a wrong heading.
LARGE_INNOVATION_PROBABILITY = 0.99
# Band of the summed NIS of recent accepted updates.
NIS_PROBABILITY = 0.999
# A gap grows the heading's variance up to this sigma, the rest of its bound goes to the position
# (module docstring: beyond it the unscented transform visibly shortens the mean step).
GAP_HEADING_SIGMA = math.radians(15.0)


class Degraded(enum.StrEnum):
    """Why the estimate's covariance may not bound its error (``Fusion.degraded_reasons``)."""

    DVL_STALE = "dvl_stale"
    IMU_GAP = "imu_gap"
    COMPASS_REJECTED = "compass_rejected"
    HEADING_RESET = "heading_reset"
    FIXES_REJECTED = "fixes_rejected"
    POSITION_RESET = "position_reset"
    NIS_HIGH = "nis_high"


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
    # added to the position variance before this fix is fused: a position reset (replayed)
    position_reset_var: float = 0.0


@dataclass(slots=True)
class StepRecord:
    """A closed step: enough to replay it after a late fix, and the decisions taken in it."""

    before: tuple[float, FloatArray, FloatArray]
    t_end: float
    u: FloatArray
    # variance of unmeasured inputs (held DVL, gyro gap) over the step: d, omega, and each
    # position axis (distance run on an unknown heading)
    extra_var: tuple[float, float, float]
    compass: float | None
    fixes: list[Fix] = field(default_factory=list)
    heading_reset: bool = False  # the compass re-initialises the heading instead of updating it
    position_var: float = 0.0  # added to the position variance with the heading reset
    compass_result: UpdateResult | None = None  # of the first run


@dataclass(frozen=True, slots=True)
class _ImpliedFix:
    """A rejected fix as the position it implies, relative to the estimate at its time."""

    fix: Fix
    offset: FloatArray  # implied position minus estimated position (2,)
    cov: FloatArray  # of the implied position (2, 2): the fix's noise and the heading's lever arm
    p_xy: FloatArray  # the estimate's position covariance at the fix (2, 2)


@functools.lru_cache(maxsize=256)
def _chi2_bound(probability: float, dof: int) -> float:
    from scipy.stats import chi2  # 0.5 s to import: the planner reads this module's constants only

    return float(chi2.ppf(probability, dof))


def _weighted_mean(run: list[_ImpliedFix]) -> tuple[FloatArray, FloatArray, float]:
    """Information-weighted mean of the implied offsets, its covariance, and the chi-square
    of the offsets' spread about it (``2 (n - 1)`` degrees of freedom if they agree).

    Each offset's covariance adds the growth of the estimate's own position
    covariance since the run's first fix: the dead-reckoning drift between
    them, which spreads offsets of a filter that is wrong by a constant.
    """
    first = min(run, key=lambda e: e.fix.time)
    weights = []
    for e in run:
        drift = max(0.0, 0.5 * float(np.trace(e.p_xy - first.p_xy)))
        weights.append(np.linalg.inv(e.cov + drift * np.eye(2)))
    info = np.sum(weights, axis=0)
    cov = np.linalg.inv(info)
    mean = cov @ np.sum([w @ e.offset for w, e in zip(weights, run, strict=True)], axis=0)
    spread = sum(float((e.offset - mean) @ w @ (e.offset - mean)) for w, e in zip(weights, run, strict=True))
    return np.asarray(mean), np.asarray(cov), spread


class Fusion:
    def __init__(self, x0: float, y0: float, theta0: float, params: FilterParams, t0: float,
                 sigma_xy0: float = 1.0, sigma_theta0: float = math.radians(1.0)) -> None:
        self.filter = NavFilter(np.array([x0, y0, theta0, 0.0, 0.0]),
                                params.initial_covariance(sigma_xy0, sigma_theta0), params, time=t0)
        self.params = params
        self.counters: Counter[str] = Counter(
            {k: 0 for k in ("heading_resets", "position_resets", "imu_gaps", "dvl_gaps", "late_frames")})
        self.depth = 0.0
        # steps on a grid of mission time (the first one is shorter), not on the first frame's time
        self._step_end = (math.floor(t0 / params.step_s) + 1) * params.step_s
        self._d = 0.0
        self._omega = 0.0
        # gyro: integrated up to _imu_t; the last sample at _imu_last (no gyro yet is a zero rate
        # since t0, so a gyro that never starts is a gap like any other)
        self._imu_t = t0
        self._imu_last = t0
        self._imu_rate = 0.0
        self._in_imu_gap = False
        self._gap_dt = 0.0  # unobserved rotation time in the open step
        self._unobserved_s = 0.0  # unobserved rotation time since the heading was last observed
        self._unknown_run_m = 0.0  # distance run since then on a heading the Gaussian cannot hold
        # the next compass reading re-initialises the heading: after a gap that filled the heading's
        # bound, or from a prior wider than a reset's (an event, not a comparison of variances:
        # right after a reset the heading's variance is a reset's, and must be updated, not reset)
        self._align_pending = sigma_theta0 > params.heading_reset_sigma_rad
        self._imu_unconverged = False
        # DVL: integrated up to _dvl_t on the last good velocity
        self._dvl_t = t0
        self._vx = 0.0
        self._last_good_dvl_t = t0
        self._in_dvl_gap = False
        self._held_dt = 0.0  # time on a held velocity past dvl_gap_s in the open step
        self._held_s = 0.0  # the same since the last good velocity
        self._compass: list[tuple[float, float]] = []  # (reading, omega integrated at its time)
        self._pending: list[Fix] = []
        self._history: deque[StepRecord] = deque()
        self._passes: dict[int, tuple[int, float]] = {}  # beacon id -> (fixes this pass, last heard)
        # recovery
        self._large_innovation = _chi2_bound(LARGE_INNOVATION_PROBABILITY, 1)
        self._compass_run: list[StepRecord] = []
        self._heading_unconverged = False
        self._heading_confirmations = 0
        self._fix_run: list[_ImpliedFix] = []
        self._position_request: list[_ImpliedFix] | None = None
        self._position_unconverged = False
        self._fix_confirmations = 0
        self._nis: deque[tuple[float, int]] = deque(maxlen=params.nis_window)

    # -- health -------------------------------------------------------------------------

    def degraded_reasons(self, now: float | None = None) -> list[str]:
        """Why the reported covariance may not bound the error (empty: it should).

        ``now`` (mission time) lets a caller ask between frames: a sensor that has
        gone silent shows before the next frame closes a step.
        """
        p = self.params
        t = self.filter.time if now is None else max(now, self.filter.time)
        reasons: list[str] = []
        if t - self._last_good_dvl_t > DVL_STALE_S:
            reasons.append(Degraded.DVL_STALE)
        if self._in_imu_gap or self._imu_unconverged or t - self._imu_last > p.imu_gap_s:
            reasons.append(Degraded.IMU_GAP)
        if any(r.compass_result is not None and not r.compass_result.accepted for r in self._compass_run):
            reasons.append(Degraded.COMPASS_REJECTED)
        if self._heading_unconverged:
            reasons.append(Degraded.HEADING_RESET)
        if len(self._fix_run) >= 2 and t - max(e.fix.time for e in self._fix_run) <= PASS_GAP_S:
            reasons.append(Degraded.FIXES_REJECTED)
        if self._position_unconverged:
            reasons.append(Degraded.POSITION_RESET)
        if self._nis_high():
            reasons.append(Degraded.NIS_HIGH)
        return reasons

    @property
    def degraded(self) -> bool:
        """Whether there is any reason not to trust the reported covariance (``degraded_reasons``)."""
        return bool(self.degraded_reasons())

    def health(self, now: float | None = None) -> str:
        """``"degraded"`` while ``degraded_reasons(now)`` has any, else ``"ok"``."""
        return "degraded" if self.degraded_reasons(now) else "ok"

    def _nis_high(self) -> bool:
        if len(self._nis) < max(2, self.params.nis_window // 2):
            return False
        total = sum(d2 for d2, _ in self._nis)
        return total > _chi2_bound(NIS_PROBABILITY, sum(dim for _, dim in self._nis))

    def _heading_converged_sigma(self) -> float:
        # never tighter than what the compass alone gives (its bias and noise), or a
        # filter tuned for a poor compass would stay degraded for ever
        p = self.params
        return max(p.heading_converged_sigma_rad, 2.0 * math.hypot(p.sigma_compass_bias, p.sigma_compass))

    # -- inputs -------------------------------------------------------------------------

    def on_frame(self, frame: SensorFrame, t: float) -> list[NavState]:
        """Take one decoded CAN frame valid at ``t``; return the filter steps it closed."""
        if t < self.filter.time:
            # its step is closed: integrating it now would put it at the wrong time
            self.counters["late_frames"] += 1
            return []
        states = self._advance(t)
        if isinstance(frame, ImuRate):
            self._imu_rate = frame.yaw_rate
            if self._in_imu_gap:
                self._end_imu_gap(t)
            self._imu_last = max(self._imu_last, t)
        elif isinstance(frame, DvlVelocity):
            self.counters["dvl_frames"] += 1
            if frame.bottom_lock and frame.velocity_valid:
                self._vx = frame.vx
                self._last_good_dvl_t = max(self._last_good_dvl_t, t)
                if self._in_dvl_gap:
                    log.info("DVL velocity back at t=%.1f", t)
                self._in_dvl_gap = False
                self._held_s = 0.0
            else:
                # Never fused as zero velocity: keep integrating the last good one.
                self.counters["dvl_no_lock"] += 1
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
        self._apply_position_request()
        return [self.filter.state()]

    # -- integration --------------------------------------------------------------------

    def _advance(self, t: float) -> list[NavState]:
        """Integrate the held rates up to ``t``, closing every step boundary crossed."""
        states = []
        while t >= self._step_end:
            self._integrate_to(self._step_end)
            states.append(self._close_step())
        self._integrate_to(t)
        return states

    def _integrate_to(self, t: float) -> None:
        p = self.params
        if t > self._imu_t:
            hold_until = self._imu_last + p.imu_gap_s
            held_end = min(t, hold_until)
            if held_end > self._imu_t:
                self._omega += self._imu_rate * (held_end - self._imu_t)
            if t > hold_until:
                # a gap: no rate is extrapolated past the hold; the turn it may hide is variance
                if not self._in_imu_gap:
                    self._start_imu_gap()
                self._gap_dt += t - max(self._imu_t, hold_until)
            self._imu_t = t
        if t > self._dvl_t:
            self._d += self._vx * (t - self._dvl_t)
            held_from = self._last_good_dvl_t + p.dvl_gap_s
            if t > held_from:
                if not self._in_dvl_gap:
                    self._in_dvl_gap = True
                    self.counters["dvl_gaps"] += 1
                    log.warning("no usable DVL velocity since t=%.1f: dead reckoning on the last one",
                                self._last_good_dvl_t)
                self._held_dt += t - max(self._dvl_t, held_from)
            self._dvl_t = t

    def _start_imu_gap(self) -> None:
        self._in_imu_gap = True
        self.counters["imu_gaps"] += 1
        log.warning("no gyro rate since t=%.2f: heading change no longer extrapolated, its variance "
                    "grows at up to %.2f rad/s", self._imu_last, self.params.max_yaw_rate_rad_s)

    def _end_imu_gap(self, t: float) -> None:
        p = self.params
        gap = t - self._imu_last
        self._in_imu_gap = False
        # a gap too short to hide a turn beyond the converged sigma needs no reconvergence
        hidden = p.max_yaw_rate_rad_s * max(gap - p.imu_gap_s, 0.0)
        if hidden > self._heading_converged_sigma():
            self._imu_unconverged = True
            self._heading_confirmations = 0
        log.warning("gyro rate back at t=%.2f after %.1f s (a turn of up to %.0f deg unobserved)",
                    t, gap, math.degrees(hidden))

    def _unmeasured_input_var(self) -> tuple[float, float, float]:
        """Variance of this step's unmeasured distance, heading change and position.

        Each is a bound on one error over the whole gap (a speed change held
        constant, a turn at up to the maximum rate), so the step adds the growth
        of ``(sigma T)^2`` from the gap's start, not a white increment. The
        heading's stops at ``GAP_HEADING_SIGMA``; past it, the distance run is
        position variance (module docstring).
        """
        p = self.params
        held0, held1 = self._held_s, self._held_s + self._held_dt
        var_d = p.held_speed_sigma_mps**2 * (held1**2 - held0**2)
        self._held_s = held1
        cap = min(GAP_HEADING_SIGMA, p.heading_reset_sigma_rad) ** 2

        def bound(t: float) -> float:
            return min(p.max_yaw_rate_rad_s**2 * t * t / 3.0, cap)

        gap0, gap1 = self._unobserved_s, self._unobserved_s + self._gap_dt
        var_w = bound(gap1) - bound(gap0)
        self._unobserved_s = gap1
        var_xy = 0.0
        full = math.sqrt(3.0 * cap) / p.max_yaw_rate_rad_s  # unobserved time that fills the bound
        if gap1 > full:
            # the part of the step's distance run after the bound was full
            unknown = abs(self._d) * (gap1 - max(gap0, full)) / max(self._gap_dt, 1e-12)
            run0, self._unknown_run_m = self._unknown_run_m, self._unknown_run_m + unknown
            var_xy = self._unknown_run_m**2 - run0**2
            self._align_pending = True
        return var_d, var_w, var_xy

    def _close_step(self) -> NavState:
        t = self._step_end
        compass = None
        if self._compass:
            # Carry each reading to the step's end with the gyro's rotation since it.
            s = sum(math.sin(z + self._omega - w) for z, w in self._compass)
            c = sum(math.cos(z + self._omega - w) for z, w in self._compass)
            compass = math.atan2(s, c)
        record = StepRecord(self.filter.snapshot(), t, np.array([self._d, self._omega]),
                            self._unmeasured_input_var(), compass,
                            [f for f in self._pending if f.time <= t])
        self._pending = [f for f in self._pending if f.time > t]
        self._run_step(record, new_fix=None, first=True)
        self._history.append(record)
        while self._history and self._history[0].t_end < t - HISTORY_S:
            self._history.popleft()
        self._after_compass(record)
        self._apply_position_request()
        self.counters["filter_steps"] += 1
        self.counters["cholesky_recoveries"] = self.filter.cholesky_recoveries
        self._d = self._omega = 0.0
        self._held_dt = self._gap_dt = 0.0
        self._compass.clear()
        self._step_end = t + self.params.step_s
        return self.filter.state()

    def _predict(self, record: StepRecord, frac: float, time: float) -> None:
        var_d, var_w, var_xy = record.extra_var
        if time <= self.filter.time:
            return
        self.filter.predict(record.u * frac, time, extra_input_var=(var_d * frac, var_w * frac))
        if var_w > 0.0:
            self.filter.limit_heading_variance(self.params.heading_reset_sigma_rad**2)
        if var_xy > 0.0:
            self.filter.inflate_position(var_xy * frac)

    def _run_step(self, record: StepRecord, new_fix: Fix | None, first: bool = False) -> None:
        """Predict through the step, splitting it at each fix; then the compass.

        Counters count each measurement once: compass and fixes on the step's
        first run, a late fix when it is inserted. Decisions are taken then too,
        and recorded for replays.
        """
        t0 = record.before[0]
        span = record.t_end - t0
        done = 0.0
        for fix in record.fixes:
            frac = (fix.time - t0) / span
            self._predict(record, frac - done, fix.time)
            done = frac
            if fix.position_reset_var > 0.0:
                self.filter.inflate_position(fix.position_reset_var)
            evaluate = first or fix is new_fix
            implied = self._implied(fix) if evaluate else None
            result = self.filter.update_usbl(fix.slant, fix.azimuth, np.asarray(fix.beacon_xy), fix.dz,
                                             fix.noise_scale)
            if evaluate:
                self.counters["fixes_accepted" if result.accepted else "fixes_rejected"] += 1
                self._after_fix(fix, result, implied)
        self._predict(record, 1.0 - done, record.t_end)
        if record.compass is None:
            return
        reset_var = self.params.heading_reset_sigma_rad**2
        if first and self._align_pending:
            # the heading is no better known than a reset would make it: align on the compass
            record.heading_reset = True
            self._count_heading_reset(
                f"the heading at t={record.t_end:.1f} is no better known than a reset's (an IMU gap, a wide "
                "prior): aligned on the compass")
        if record.heading_reset:
            self.filter.reset_heading(record.compass - self.filter.state().compass_bias, reset_var)
            if record.position_var > 0.0:
                self.filter.inflate_position(record.position_var)
            return
        result = self.filter.update_compass(record.compass)
        if first:
            record.compass_result = result
            self.counters["compass_accepted" if result.accepted else "compass_rejected"] += 1

    # -- recovery -----------------------------------------------------------------------

    def _count_heading_reset(self, why: str) -> None:
        self.counters["heading_resets"] += 1
        log.warning("heading reset: %s (sigma %.0f deg)", why, math.degrees(self.params.heading_reset_sigma_rad))
        self._heading_unconverged = True
        self._heading_confirmations = 0
        self._compass_run.clear()
        self._unobserved_s = self._unknown_run_m = 0.0
        self._align_pending = False
        # the implied positions of rejected fixes were taken through the old heading
        self._fix_run.clear()
        self._position_request = None

    def _after_compass(self, record: StepRecord) -> None:
        """After a new step's first run: the compass run, convergence, a heading reset."""
        result = record.compass_result
        if result is None:
            return  # no reading, or an alignment (already counted)
        if result.accepted:
            self._nis.append((result.mahalanobis2, 1))
            # the compass has observed the heading: an unobserved turn starts again from here
            self._unobserved_s = self._unknown_run_m = 0.0
        large = not result.accepted or result.mahalanobis2 > self._large_innovation
        if large:
            self._compass_run.append(record)
            self._heading_confirmations = 0
        else:
            self._compass_run.clear()
            if not self._in_imu_gap:
                self._heading_confirmations += 1
        if (self._heading_unconverged or self._imu_unconverged) and not self._in_imu_gap \
                and self._heading_confirmations >= self.params.converged_after \
                and math.sqrt(self.filter.heading_variance) <= self._heading_converged_sigma():
            log.info("heading converged at t=%.1f (sigma %.1f deg)", record.t_end,
                     math.degrees(math.sqrt(self.filter.heading_variance)))
            self._heading_unconverged = self._imu_unconverged = False
        if len(self._compass_run) >= self.params.heading_reset_after:
            self._reset_heading_from_run()

    def _reset_heading_from_run(self) -> None:
        """Re-initialise the heading at the run's first step still in the history, and replay."""
        run = list(self._compass_run)
        history = list(self._history)
        k = next((i for i, r in enumerate(history) if any(r is s for s in run)), None)
        if k is None:  # cannot happen while heading_reset_after steps fit the history; be safe
            k = len(history) - 1
        start = history[k]
        # the run's steps older than the history cannot be replayed: the position error the
        # reset's heading change could have caused over their distance becomes variance
        lost = [r for r in run if not any(r is h for h in history)]
        first = start.compass_result
        jump = abs(float(first.innovation[0])) if first is not None else math.pi
        distance = sum(abs(float(r.u[0])) for r in lost)
        start.position_var = (2.0 * math.sin(min(jump, math.pi) / 2.0) * distance) ** 2
        start.heading_reset = True
        self._count_heading_reset(
            f"{len(run)} compass updates in a row disagreed with the estimate (by {math.degrees(jump):.0f} deg "
            f"at first); re-initialised from the compass at t={start.t_end:.1f} and replayed")
        self._replay_from(k)

    def _replay_from(self, k: int) -> None:
        history = list(self._history)
        self.filter.restore(history[k].before)
        for later in history[k:]:
            later.before = self.filter.snapshot()
            self._run_step(later, new_fix=None)

    def _implied(self, fix: Fix) -> _ImpliedFix | None:
        """The AUV position a fix implies (beacon minus the fix's offset turned by the estimated
        heading), relative to the estimate at the fix's time; None for a range-only fix."""
        p = self.params
        if not models.bearing_usable(fix.slant, fix.dz, p.max_bearing_elevation_rad):
            return None
        _, x, cov = self.filter.snapshot()
        # one fix's own error (eq. 9), not the pass's inflation: that is about information
        r_polar = models.usbl_noise(np.asarray(fix.slant), np.asarray(fix.azimuth), fix.dz, p.usbl)
        z, r_body = models.usbl_offset(fix.slant, fix.azimuth, fix.dz, r_polar)
        c, s = math.cos(x[models.THETA]), math.sin(x[models.THETA])
        rot = np.array([[c, -s], [s, c]])  # body [forward, starboard] -> local [north, east]
        implied = np.asarray(fix.beacon_xy) - rot @ z
        lever = np.array([s * z[0] + c * z[1], -c * z[0] + s * z[1]])  # d implied / d heading
        implied_cov = rot @ r_body @ rot.T + np.outer(lever, lever) * cov[models.THETA, models.THETA]
        return _ImpliedFix(fix, implied - x[:2], implied_cov, cov[:2, :2].copy())

    def _after_fix(self, fix: Fix, result: UpdateResult, implied: _ImpliedFix | None) -> None:
        """A fix's first evaluation: NIS, position convergence, the run of rejected fixes."""
        if result.accepted:
            self._nis.append((result.mahalanobis2, len(result.innovation)))
            self._fix_run.clear()
            if self._position_unconverged:
                self._fix_confirmations += 1
                if self._fix_confirmations >= self.params.converged_after:
                    log.info("position converged at t=%.1f", fix.time)
                    self._position_unconverged = False
            return
        self._fix_confirmations = 0
        if implied is None:
            return  # a range alone implies no position: it neither extends nor breaks the run
        run = self._fix_run
        if run and fix.time - max(e.fix.time for e in run) > PASS_GAP_S:
            run.clear()
        run.append(implied)
        # keep the longest recent tail whose offsets agree: a wild fix breaks the run
        gate = self.params.gate_probability
        while len(run) > 1 and _weighted_mean(run)[2] > _chi2_bound(gate, 2 * (len(run) - 1)):
            run.pop(0)
        times = [e.fix.time for e in run]
        if len(run) >= self.params.position_reset_after \
                and max(times) - min(times) >= self.params.position_reset_min_span_s:
            self._position_request = list(run)
            run.clear()

    def _apply_position_request(self) -> None:
        """Inflate the position covariance at the run's oldest fix still in the history, and replay."""
        run, self._position_request = self._position_request, None
        if run is None:
            return
        mean, mean_cov, _ = _weighted_mean(run)
        var = float(mean @ mean) + 0.5 * float(np.trace(mean_cov))
        self.counters["position_resets"] += 1
        log.warning("position reset: %d fixes over %.0f s agree with each other and not with the estimate "
                    "(%.0f m off): position sigma inflated by %.0f m", len(run),
                    max(e.fix.time for e in run) - min(e.fix.time for e in run), math.sqrt(float(mean @ mean)),
                    math.sqrt(var))
        self._position_unconverged = True
        self._fix_confirmations = 0
        history = list(self._history)
        for entry in sorted(run, key=lambda e: e.fix.time):
            for k, record in enumerate(history):
                for i, f in enumerate(record.fixes):
                    if f is entry.fix:
                        record.fixes[i] = replace(f, position_reset_var=var)
                        self._replay_from(k)
                        return
        # none of the run is in the history any more: inflate the current estimate
        self.filter.inflate_position(var)
