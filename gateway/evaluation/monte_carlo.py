"""The Monte Carlo of a whole mission with the filter in the loop (``auvgw evaluate``).

Every run is one AUV flying the plan's route on its own estimate, vectorised
across runs (numpy over a run axis; the only Python loop is over time steps).

Vehicle and guidance (mirroring ``sim_vehicle``, at the filter's step)
----------------------------------------------------------------------
* Waypoints advance on the **estimate**, as ``sim_vehicle.autopilot``: within
  the mission's acceptance radius of the target waypoint, or past it along
  the leg.
* The commanded heading is ``sim_vehicle.dynamics.line_of_sight_heading``: a
  point ``lookahead`` metres ahead on the leg, or straight back to the leg
  when farther off it than that (every leg is flown from its previous
  waypoint, the first one from the start point).
* The heading loop closes on the **estimated** heading (a real autopilot holds
  its navigation heading): the true heading changes by the rate-limited
  ``gain * (command - estimated heading)`` of ``Body.step``, so a heading
  error of the estimate becomes a true track error, and the vehicle runs at
  the plan's speed, turning then stepping (the convention of every model).
* The sonar is on while the leg being flown is a swept leg
  (``lane_start`` / ``lane`` to ``lane`` / ``lane_end``).
* A run stops when its estimate reaches the last waypoint, or at the time cap;
  a stopped run is frozen (its last truth and estimate held to the end).

Sensors and fixes
-----------------
The sensors are ``sim_vehicle.batch.StepSensors``: the error terms of
``simulate_steps`` (gyro angle random walk and bias, compass white noise and
Gauss-Markov bias, DVL white noise and scale factor) drawn one step at a time.
Every beacon pings at 1 Hz, all on the same second (``sim_usv``), while it is
on the seabed; it is *in range* of a run within slant range ``d_max`` of the
**true** position. What the USBL hears of a ping cycle is one fix: the first
arrival, i.e. the nearest beacon in range. One acoustic channel decodes one
packet at a time (the S2C modem of ``drivers`` is half duplex and single
channel); the later arrivals of the same cycle overlap the packet being
decoded and are lost. So a run hears at most one fix a step, whatever the
number of beacons in range, and the fixes of a step are chosen for all runs
at once (a masked ``argmin`` over runs x beacons). The fix is what
``sim_vehicle``'s receiver reports (eq. 9 in the array frame of the true
heading: a constant error per beacon and run, plus a random one per ping;
the depth from a noisy depth gauge) and the filter takes it as
``gateway.nav.fusion`` does (gated, progressive, inflated by
``models.pass_inflation`` for the k-th fix of a pass), before the step's
compass update. Simplifications against the live system: a fix applies at
the end of its step (the gateway splits the step at its time of validity, a
fraction of a step earlier), the DVL never loses bottom lock (neither does
``simulate_steps``), and ``sim_vehicle`` reports every ping in range (it
models no collision: the same only while beacons are heard one at a time,
as Algorithm 1's plans at short range are).

Speed: the batched filter is compiled (``gateway.nav.batched_kernels``), so
the fixes of a step are one update of the runs that hear a beacon, each run
as long as its own (a pass's first fix takes up to eight progressive
unscented steps), and the first arrivals are one compiled loop over runs x
beacons. In numpy (``compiled=False``, or a covariance to repair) a batched
update costs per run it carries, so the fixes of a step are fused in a filter
of the runs that hear a beacon only, and a pass's first fixes apart from the
rest: at most two updates a step, whatever the beacons in range (40 beacons
in range of 500 runs once cost 40 sequential updates a step and stalled).

Common random numbers
---------------------
Sensor noise, initial errors and USBL constant errors come from generators
seeded by ``(seed, stream)`` (and the step chunk) only, never by what a run
did, so every method flown with the same seed and number of runs sees the
same sensor errors for run ``r`` at step ``k``:
differences between methods are the methods', not the draws'. The USBL's
random parts come from one more stream, drawn as fixes occur (beacons differ
between methods, so they cannot be shared anyway). The same seed gives the
same result.

Methods
-------
``ukf_only``: no beacons. ``random_beacons``: as many beacons as the plan,
at the nominal track's position at uniformly random times, on the seabed
from the start. ``proposed``: the plan's beacons, on the seabed from the
USV's planned drop (``usv_arrival_s - auv_start_delay_s`` of AUV time).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from gateway.evaluation import metrics
from gateway.evaluation.bounds import MAX_RECORD_BYTES, POSE_RECORD_BYTES, check_runs
from gateway.evaluation.coverage import BoolArray, CountArray, Grid, coverage_counts, target_grid
from gateway.nav import models
from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams, NavFilter
from gateway.nav.fusion import PASS_GAP_S
from gateway.nav.models import FloatArray
from gateway.planning.missions import AUV_ACCEPTANCE_M
from gateway.planning.plan import Plan, is_swept
from protocols.sensor_grades import SensorGrades
from sim_vehicle.batch import StepSensors, usbl_axis_sigma

METHODS = ("ukf_only", "random_beacons", "proposed")

IntArray = npt.NDArray[np.int64]
Float32Array = npt.NDArray[np.float32]
Progress = Callable[[int, int], None]  # (steps done, most steps the mission can take)

# Seed streams (beside StepSensors' own 0 and 1): independent of the method.
_INITIAL, _USBL_CONSTANT, _USBL_RANDOM, _RANDOM_BEACONS = 10, 11, 12, 13
_PROGRESS_EVERY = 256


@dataclass(frozen=True)
class Autopilot:
    """The AUV's guidance, as the launcher configures ``sim_vehicle`` (and the mission's acceptance)."""

    lookahead_m: float = 25.0
    acceptance_m: float = AUV_ACCEPTANCE_M
    heading_gain_per_s: float = 0.5  # Body.step's
    max_turn_rate_dps: float = 6.0


class RunsFilter(Protocol):
    """What the engine needs of a filter over runs: ``BatchedNavFilter``'s API."""

    @property
    def cholesky_recoveries(self) -> int: ...

    @property
    def x(self) -> FloatArray: ...

    def predict(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> None: ...

    def update_compass(self, heading: FloatArray,
                       mask: BoolArray | None = None) -> tuple[BoolArray, FloatArray]: ...

    def update_usbl(self, slant: FloatArray, azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                    mask: BoolArray, noise_scale: FloatArray | float = 1.0) -> tuple[BoolArray, FloatArray]: ...


FilterFactory = Callable[[FloatArray, FloatArray, FilterParams], RunsFilter]


class FilterpyRuns:
    """The online filter (filterpy's UKF in ``NavFilter``), one per run in a plain Python loop.

    The reference the batched engine is checked and timed against: the same
    API as ``BatchedNavFilter``, the gateway's own code inside.
    """

    def __init__(self, x0: FloatArray, p0: FloatArray, params: FilterParams) -> None:
        self.filters = [NavFilter(x0[r], p0[r], params) for r in range(len(x0))]

    @property
    def cholesky_recoveries(self) -> int:
        return sum(f.cholesky_recoveries for f in self.filters)

    @property
    def x(self) -> FloatArray:
        return np.array([f.snapshot()[1] for f in self.filters])

    def predict(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> None:
        scale = np.broadcast_to(np.asarray(input_scale, dtype=np.float64), (len(self.filters),))
        for f, ur, s in zip(self.filters, u, scale, strict=True):
            f.predict(ur, f.time + dt, float(s))

    def update_compass(self, heading: FloatArray, mask: BoolArray | None = None) -> tuple[BoolArray, FloatArray]:
        runs = len(self.filters)
        accepted, d2 = np.zeros(runs, dtype=bool), np.zeros(runs)
        for r in range(runs) if mask is None else np.flatnonzero(mask):
            result = self.filters[r].update_compass(float(heading[r]))
            accepted[r], d2[r] = result.accepted, result.mahalanobis2
        return accepted, d2

    def update_usbl(self, slant: FloatArray, azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                    mask: BoolArray, noise_scale: FloatArray | float = 1.0) -> tuple[BoolArray, FloatArray]:
        runs = len(self.filters)
        scale = np.broadcast_to(np.asarray(noise_scale, dtype=np.float64), (runs,))
        accepted, d2 = np.zeros(runs, dtype=bool), np.zeros(runs)
        for r in np.flatnonzero(mask):
            result = self.filters[r].update_usbl(float(slant[r]), float(azimuth[r]), beacon_xy[r], float(dz[r]),
                                                 float(scale[r]))
            accepted[r], d2[r] = result.accepted, result.mahalanobis2
        return accepted, d2


@dataclass(frozen=True)
class NominalTrack:
    """The plan's route flown exactly at the plan's speed, sampled at the filter step."""

    xy: FloatArray  # (n + 1, 2)
    theta: FloatArray  # (n + 1,) heading of travel
    time_s: FloatArray  # (n + 1,) from the AUV's start
    sonar_on: BoolArray  # (n + 1,) on a swept leg (its ends included)


def swept_legs(plan: Plan) -> BoolArray:
    """Per leg ``route[j] -> route[j + 1]``: whether the sonar sweeps it (``Plan.swept_legs``' rule)."""
    return np.array([is_swept(a.kind, b.kind) for a, b in itertools.pairwise(plan.auv_route)], dtype=bool)


def nominal_track(plan: Plan, step_s: float) -> NominalTrack:
    pts = np.array([(w.x, w.y) for w in plan.auv_route])
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    n = max(math.ceil(cum[-1] / (plan.auv_speed_mps * step_s)), 1)
    s = np.minimum(np.arange(n + 1) * plan.auv_speed_mps * step_s, cum[-1])
    xy = np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
    swept = np.concatenate([swept_legs(plan), [False]])
    # a pose on the joint of two legs is on both: a lane's end pose still sweeps
    after = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(swept) - 1)
    before = np.clip(np.searchsorted(cum, s, side="left") - 1, 0, len(swept) - 1)
    step = np.diff(xy, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    return NominalTrack(xy, np.concatenate([heading[:1], heading]), np.arange(n + 1) * step_s,
                        swept[after] | swept[before])


@dataclass(frozen=True)
class Beacons:
    xy: FloatArray  # (B, 2)
    depth: FloatArray  # (B,)
    deployed_s: FloatArray  # (B,) AUV time from which the beacon is on the seabed
    planned_s: FloatArray  # (B,) AUV time of the calibration it serves

    @property
    def count(self) -> int:
        return len(self.depth)


def mission_beacons(plan: Plan, method: str, seed: int, step_s: float) -> Beacons:
    """The beacons a method uses (see the module's docstring)."""
    if method == "ukf_only" or not plan.beacons:
        return Beacons(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0))
    depth = np.array([b.depth for b in plan.beacons])
    if method == "proposed":
        return Beacons(np.array([(b.x, b.y) for b in plan.beacons]), depth,
                       np.array([b.usv_arrival_s - plan.auv_start_delay_s for b in plan.beacons]),
                       np.array([b.planned_time_s for b in plan.beacons]))
    if method == "random_beacons":
        track = nominal_track(plan, step_s)
        rng = np.random.default_rng(np.random.SeedSequence([seed, _RANDOM_BEACONS]))
        times = np.sort(rng.uniform(0.0, track.time_s[-1], len(plan.beacons)))
        xy = np.column_stack([np.interp(times, track.time_s, track.xy[:, 0]),
                              np.interp(times, track.time_s, track.xy[:, 1])])
        return Beacons(xy, depth, np.zeros(len(times)), times)
    raise ValueError(f"unknown method {method!r}: use one of {', '.join(METHODS)}")


@dataclass(frozen=True)
class Fixes:
    """Every USBL fix heard, one entry each."""

    step: IntArray  # the pose it applies at
    run: IntArray
    beacon: IntArray  # index into the result's beacons
    accepted: BoolArray  # passed the filter's gate
    progress_s: FloatArray  # the run's progress along the route (by its estimate), in nominal seconds


# what one update adds to the record: pose, runs, their beacons, accepted, progress
_FixPart = tuple[int, npt.NDArray[np.int32], npt.NDArray[np.int16], BoolArray, Float32Array]


@dataclass(frozen=True)
class MonteCarloResult:
    method: str
    d_max_m: float
    seed: int
    step_s: float
    truth: Float32Array  # (R, n + 1, 3) true north, east, heading (wrapped) per pose (a view)
    estimate: Float32Array  # (R, n + 1, 3) the filter's, per pose (a view)
    sonar_on: BoolArray  # (R, n + 1)
    finish_step: IntArray  # (R,) pose at which the run reached its last waypoint, -1 if stopped by the cap
    beacons: Beacons
    fixes: Fixes
    grid: Grid
    counts: CountArray  # (R, n_x, n_y) sonar passes over each cell, from the true track
    cholesky_recoveries: int
    wall_s: float
    in_range_max: int = 0  # most beacons in range of one run at one pose (one of them heard)
    in_range_total: int = 0  # beacons in range summed over runs and poses

    @property
    def runs(self) -> int:
        return int(self.truth.shape[0])

    @property
    def poses(self) -> int:
        return int(self.truth.shape[1])

    def fix_mask(self, accepted_only: bool = True) -> BoolArray:
        """(R, n + 1): a (accepted) fix applied at that pose."""
        mask = np.zeros((self.runs, self.poses), dtype=bool)
        keep = self.fixes.accepted if accepted_only else np.ones(len(self.fixes.run), dtype=bool)
        mask[self.fixes.run[keep], self.fixes.step[keep]] = True
        return mask


def simulate(plan: Plan, method: str, runs: int, seed: int = 0, *, time_cap: float = 1.3,
             max_steps: int | None = None, autopilot: Autopilot | None = None, cell_size_m: float = 10.0,
             progress: Progress | None = None, filter_factory: FilterFactory | None = None) -> MonteCarloResult:
    """Fly ``runs`` Monte Carlo missions of ``plan`` with ``method``'s beacons.

    ``time_cap`` bounds a mission at that multiple of the nominal route time
    (``max_steps`` cuts it shorter, for tests and samples). ``progress`` is
    called every few hundred steps with (steps done, most steps). The filter
    is ``BatchedNavFilter`` unless ``filter_factory`` gives another with its
    API (``FilterpyRuns``, the reference).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: use one of {', '.join(METHODS)}")
    check_runs(runs)
    if len(plan.auv_route) < 2:
        raise ValueError("the plan's AUV route has fewer than two waypoints: nothing to fly")
    started = time.perf_counter()
    ap = autopilot or Autopilot()
    params = FilterParams.from_dict(plan.filter_params)
    dt = params.step_s
    config = SensorGrades(**plan.sensor_grades)
    beacons = mission_beacons(plan, method, seed, dt)
    n_max = math.ceil(time_cap * plan.path_length_m / (plan.auv_speed_mps * dt))
    n_max = n_max if max_steps is None else min(n_max, max_steps)
    if (n_max + 1) * runs * POSE_RECORD_BYTES > MAX_RECORD_BYTES:
        raise ValueError(f"{runs} runs of {n_max + 1} poses need {(n_max + 1) * runs * POSE_RECORD_BYTES / 2**30:.1f} "
                         f"GiB of pose records, more than {MAX_RECORD_BYTES / 2**30:.0f}: lower the runs (--runs)")
    route = _Route(plan)

    # Initial truth drawn from the filter's prior about the nominal start.
    theta0 = math.radians(plan.auv_start_heading_deg)
    sigma_xy, sigma_h = plan.initial_position_sigma_m, math.radians(plan.initial_heading_sigma_deg)
    e0 = np.random.default_rng(np.random.SeedSequence([seed, _INITIAL])).standard_normal((3, runs))
    tx, ty = route.wx[0] + sigma_xy * e0[0], route.wy[0] + sigma_xy * e0[1]
    tth = np.mod(theta0 + sigma_h * e0[2] + math.pi, 2.0 * math.pi) - math.pi
    x0 = np.zeros((runs, 5))
    x0[:, 0], x0[:, 1], x0[:, 2] = route.wx[0], route.wy[0], theta0
    p0 = params.initial_covariance(sigma_xy, sigma_h)
    filt = (filter_factory or BatchedNavFilter)(x0, np.broadcast_to(p0, (runs, 5, 5)).copy(), params)
    sensors = StepSensors(config, runs, dt, seed)
    receiver = _Receiver(plan, beacons, params, config.depth_sigma_m, runs, seed)

    # Pose records, pose-major so that a step writes one contiguous block.
    truth_rec = np.empty((n_max + 1, 3, runs), dtype=np.float32)
    est_rec = np.empty((n_max + 1, 3, runs), dtype=np.float32)
    sonar_rec = np.zeros((n_max + 1, runs), dtype=bool)
    truth_rec[0] = (tx, ty, tth)
    est_rec[0] = filt.x[:, :3].T
    wp = np.ones(runs, dtype=np.int64)  # the waypoint each run steers to; len(route) once done
    finish = np.full(runs, -1, dtype=np.int64)
    max_turn = math.radians(ap.max_turn_rate_dps) * dt
    step_len = plan.auv_speed_mps * dt
    last = 0
    for k in range(n_max + 1):
        est = filt.x
        ex, ey, eth = est[:, 0], est[:, 1], est[:, 2]
        wp = route.advance(wp, ex, ey, ap.acceptance_m)
        active = wp < route.count
        finish[(finish < 0) & ~active] = k
        sonar_rec[k] = route.swept[wp]
        last = k
        if k == n_max or not active.any():
            break
        if progress is not None and k % _PROGRESS_EVERY == 0:
            progress(k, n_max)

        command, progress_s = route.guidance(wp, ex, ey, ap.lookahead_m)
        # The heading loop closes on the estimated heading: its error becomes the track's.
        error = np.mod(command - eth + math.pi, 2.0 * math.pi) - math.pi
        omega_true = np.where(active, np.clip(ap.heading_gain_per_s * dt * error, -max_turn, max_turn), 0.0)
        d_true = np.where(active, step_len, 0.0)
        tth = np.mod(tth + omega_true + math.pi, 2.0 * math.pi) - math.pi
        tx = tx + d_true * np.cos(tth)
        ty = ty + d_true * np.sin(tth)

        d, omega, compass = sensors.measure(k, d_true, omega_true, tth)
        everyone = bool(active.all())
        if not everyone:  # a stopped run is frozen: no motion, no measurements
            d, omega = np.where(active, d, 0.0), np.where(active, omega, 0.0)
        filt.predict(np.column_stack([d, omega]), dt)
        receiver.hear(filt, k + 1, tx, ty, tth, active, progress_s)
        filt.update_compass(compass, active)
        truth_rec[k + 1] = (tx, ty, tth)
        est_rec[k + 1] = filt.x[:, :3].T if everyone else np.where(active, filt.x[:, :3].T, est_rec[k])

    if progress is not None:
        progress(n_max, n_max)
    truth = truth_rec[: last + 1].transpose(2, 0, 1)
    estimate = est_rec[: last + 1].transpose(2, 0, 1)
    sonar = sonar_rec[: last + 1].T
    grid = target_grid(plan.target, cell_size_m)
    counts = coverage_counts(grid, truth.astype(np.float64), plan.swath_each_side_m, sonar)
    return MonteCarloResult(
        method=method, d_max_m=plan.d_max_m, seed=seed, step_s=dt, truth=truth, estimate=estimate,
        sonar_on=sonar, finish_step=finish, beacons=beacons, fixes=receiver.fixes(), grid=grid, counts=counts,
        cholesky_recoveries=int(filt.cholesky_recoveries),
        wall_s=time.perf_counter() - started, in_range_max=receiver.in_range_max,
        in_range_total=receiver.in_range_total)


class _Route:
    """The route as tables indexed by the target waypoint: leg ``i`` runs from waypoint ``i - 1`` to ``i``.

    Index ``count`` (past the last waypoint) means done; its entries repeat the
    last leg so that gathers stay in bounds.
    """

    def __init__(self, plan: Plan) -> None:
        self.wx = np.array([w.x for w in plan.auv_route])
        self.wy = np.array([w.y for w in plan.auv_route])
        self.count = len(self.wx)
        target = np.minimum(np.arange(self.count + 1), self.count - 1)
        self.ax, self.ay = self.wx[target - 1], self.wy[target - 1]
        self.bx, self.by = self.wx[target], self.wy[target]
        self.length = np.maximum(np.hypot(self.bx - self.ax, self.by - self.ay), 1e-9)
        self.ux, self.uy = (self.bx - self.ax) / self.length, (self.by - self.ay) / self.length
        self.swept = np.concatenate([[False], swept_legs(plan), [False]])
        self.leg_start = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(self.wx), np.diff(self.wy)))])[target - 1]
        self.speed = plan.auv_speed_mps

    def advance(self, wp: IntArray, x: FloatArray, y: FloatArray, acceptance: float) -> IntArray:
        """Step past every waypoint reached (within ``acceptance`` or past it along its leg)."""
        while True:
            along = (x - self.ax[wp]) * self.ux[wp] + (y - self.ay[wp]) * self.uy[wp]
            reached = (np.hypot(x - self.bx[wp], y - self.by[wp]) <= acceptance) | (along >= self.length[wp])
            reached &= wp < self.count
            if not reached.any():
                return wp
            wp = wp + reached  # short legs may pass in one step

    def guidance(self, wp: IntArray, x: FloatArray, y: FloatArray, lookahead: float) -> tuple[FloatArray, FloatArray]:
        """Line-of-sight heading command (``dynamics.line_of_sight_heading``), and route progress (s)."""
        ax, ay, ux, uy, length = self.ax[wp], self.ay[wp], self.ux[wp], self.uy[wp], self.length[wp]
        along = (x - ax) * ux + (y - ay) * uy
        cross = -(x - ax) * uy + (y - ay) * ux
        # far off the leg: head straight back to it
        aim = np.where(np.abs(cross) > lookahead, np.maximum(along, 0.0), np.minimum(along + lookahead, length))
        command = np.arctan2(ay + aim * uy - y, ax + aim * ux - x)
        return command, (self.leg_start[wp] + np.clip(along, 0.0, length)) / self.speed


class _Receiver:
    """The AUV's passive USBL and the gateway's handling of its fixes, over runs."""

    def __init__(self, plan: Plan, beacons: Beacons, params: FilterParams, depth_sigma: float, runs: int,
                 seed: int) -> None:
        self.beacons, self.usbl, self.max_bearing = beacons, params.usbl, params.max_bearing_elevation_rad
        self.d_max2 = plan.d_max_m**2
        self.dt = params.step_s
        self.depth_sigma = depth_sigma
        self.dz = beacons.depth - plan.auv_depth_m
        self.bx, self.by = np.ascontiguousarray(beacons.xy[:, 0]), np.ascontiguousarray(beacons.xy[:, 1])
        # eq. 9's constant part: one draw per run and beacon, as sim_vehicle's receiver keys it by beacon
        self.constant = np.random.default_rng(np.random.SeedSequence([seed, _USBL_CONSTANT])).standard_normal(
            (runs, beacons.count, 3))
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, _USBL_RANDOM]))
        self.pass_count = np.zeros((runs, beacons.count))
        self.last_heard = np.full((runs, beacons.count), -math.inf)
        self._parts: list[_FixPart] = []
        self.in_range_max = 0  # most beacons in range of one run at one pose
        self.in_range_total = 0  # beacons in range summed over runs and poses (heard or not)

    def hear(self, filt: RunsFilter, pose: int, x: FloatArray, y: FloatArray, heading: FloatArray,
             active: BoolArray, progress_s: FloatArray) -> None:
        """The fix each run hears at this pose: the nearest deployed beacon in range of its true pose.

        The choice is one masked ``argmin`` over runs x beacons in range; the runs
        that hear something share the step's update (the filter takes a beacon per run).
        """
        # compiled (numba, imported here: the command line's parser imports this module, and the
        # gateway, which never evaluates, does not load numba)
        from gateway.nav.batched_kernels import first_arrivals

        b = self.beacons
        on_seabed = b.deployed_s <= pose * self.dt
        if not on_seabed.any():
            return
        runs = len(x)
        per_run, choice = np.empty(runs, dtype=np.int64), np.empty(runs, dtype=np.int64)
        dx, dy, slant2 = np.empty(runs), np.empty(runs), np.empty(runs)
        first_arrivals(np.ascontiguousarray(x), np.ascontiguousarray(y), np.ascontiguousarray(active), self.bx,
                        self.by, self.dz, on_seabed, self.d_max2, per_run, choice, dx, dy, slant2)
        self.in_range_max = max(self.in_range_max, int(per_run.max()))
        self.in_range_total += int(per_run.sum())
        who = np.flatnonzero(per_run)
        if not who.size:
            return
        self._fuse(filt, pose, who, choice[who], dx[who], dy[who], np.sqrt(slant2[who]), heading[who],
                   progress_s[who])

    def _fuse(self, filt: RunsFilter, pose: int, who: IntArray, j: IntArray, dx: FloatArray, dy: FloatArray,
              slant: FloatArray, heading: FloatArray, progress_s: FloatArray) -> None:
        """The fixes of runs ``who`` from their beacons ``j`` (the other arguments are theirs)."""
        u, t = self.usbl, pose * self.dt
        # sim_vehicle.usbl_receiver: the line of sight in the array frame of the true heading, eq. 9 errors
        cos, sin = np.cos(heading), np.sin(heading)
        rel = np.column_stack([cos * dx + sin * dy, -sin * dx + cos * dy, self.dz[j]])
        sigma = usbl_axis_sigma(slant, rel / slant[:, None], u.sound_speed, u.rel_sound_speed_error,
                                u.timing_error_s, u.rel_phase_error, u.angle_floor_rad)
        noise = self.rng.standard_normal((len(who), 4))
        meas = rel + sigma * (self.constant[who, j] + u.random_to_constant * noise[:, :3])
        # fusion.Fusion.on_usbl: a pass restarts after a silence; its k-th fix is inflated
        fresh = t - self.last_heard[who, j] > PASS_GAP_S
        count = np.where(fresh, 1.0, self.pass_count[who, j] + 1.0)
        self.pass_count[who, j] = count
        self.last_heard[who, j] = t
        mx, my, mz = meas.T
        slant_read, azimuth = np.sqrt(mx * mx + my * my + mz * mz), np.arctan2(my, mx)
        dz_read = self.dz[j] - self.depth_sigma * noise[:, 3]  # the depth gauge's error
        scale = models.pass_inflation(count, u.random_to_constant)
        beacon_xy = self.beacons.xy[j]
        accepted = None
        if isinstance(filt, BatchedNavFilter):  # compiled, each run's update is as long as its own: one call
            accepted = filt.try_update_usbl_runs(who, slant_read, azimuth, beacon_xy, dz_read, scale)
        if accepted is None:
            accepted = self._grouped_update(filt, who, fresh, slant_read, azimuth, beacon_xy, dz_read, scale)
        # kept compact: a 40-beacon mission records a fix per run and step
        self._parts.append((pose, who.astype(np.int32), j.astype(np.int16), accepted, progress_s.astype(np.float32)))

    def _grouped_update(self, filt: RunsFilter, who: IntArray, fresh: BoolArray, slant: FloatArray,
                        azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                        noise_scale: FloatArray) -> BoolArray:
        """``_update`` of runs ``who``, a pass's first fixes (``fresh``) apart from the others.

        A pass's first fix may take up to eight progressive steps, and an update in
        numpy repeats them for every run it carries: first fixes go in an update of their own.
        """
        if np.count_nonzero(fresh) in (0, len(who)):  # one group: no copies
            return self._update(filt, who, slant, azimuth, beacon_xy, dz, noise_scale)
        accepted = np.zeros(len(who), dtype=bool)
        for group in (fresh, ~fresh):
            accepted[group] = self._update(filt, who[group], slant[group], azimuth[group], beacon_xy[group],
                                           dz[group], noise_scale[group])
        return accepted

    def _update(self, filt: RunsFilter, who: IntArray, slant: FloatArray, azimuth: FloatArray,
                beacon_xy: FloatArray, dz: FloatArray, noise_scale: FloatArray) -> BoolArray:
        """``update_usbl`` on runs ``who`` only; returns their acceptance.

        A batched filter costs per run it carries, fix or not (and a pass's
        first fix repeats the update up to eight times), while a beacon is
        usually heard by a share of the runs: ``BatchedNavFilter`` updates
        those alone (``update_usbl_runs``).
        """
        if isinstance(filt, BatchedNavFilter):
            return filt.update_usbl_runs(who, slant, azimuth, beacon_xy, dz, noise_scale)
        runs = len(filt.x)
        if len(who) == runs:  # every run: ``who`` is 0..runs-1 (np.flatnonzero's order)
            accepted, _ = filt.update_usbl(slant, azimuth, beacon_xy, dz, np.ones(runs, dtype=bool), noise_scale)
            return np.asarray(accepted)
        mask = np.zeros(runs, dtype=bool)
        mask[who] = True
        full = [np.ones(runs), np.zeros(runs), np.zeros((runs, 2)), np.ones(runs), np.ones(runs)]
        for array, mine in zip(full, (slant, azimuth, beacon_xy, dz, noise_scale), strict=True):
            array[who] = mine
        accepted, _ = filt.update_usbl(full[0], full[1], full[2], full[3], mask, full[4])
        return np.asarray(accepted[who])

    def fixes(self) -> Fixes:
        parts = self._parts
        sizes = [len(part[1]) for part in parts]

        def joined(i: int, dtype: npt.DTypeLike) -> npt.NDArray[Any]:
            return np.concatenate([np.zeros(0, dtype=dtype), *(part[i] for part in parts)])

        return Fixes(np.repeat(np.array([part[0] for part in parts], dtype=np.int64), sizes),
                     joined(1, np.int64), joined(2, np.int64), joined(3, np.bool_), joined(4, np.float64))


# -- metrics per (method, d_max) ------------------------------------------------------------------

DELTA = 0.1  # eq. 10: a mission may leave 10 % of the target unseen (the paper's figure 7 aims at 90 %)
EPSILON = 0.05  # eq. 10: and 5 % of missions may fall short of that (the paper gives no value)


def calibration_window_s(plan: Plan) -> float:
    """How far from its planned time a fix still counts as that calibration (default).

    A fix counts while the run's progress along the route (by its estimate,
    ``Fixes.progress_s``, so the mission's drift against the nominal
    timetable does not count) is within a beacon's horizontal reach plus the
    error the plan allows at a calibration (``eta * d_max``) of the planned
    point, at the plan's speed.
    """
    dz = max((b.depth - plan.auv_depth_m for b in plan.beacons), default=0.0, key=abs)
    return (models.horizontal_reach(plan.d_max_m, dz) + plan.calibration_threshold_m) / plan.auv_speed_mps


def calibration_hits(result: MonteCarloResult, window_s: float) -> metrics.CalibrationSuccess:
    """Per run and beacon: an accepted fix from that beacon within ``window_s`` of its calibration."""
    f, b = result.fixes, result.beacons
    near = f.accepted & (np.abs(f.progress_s - b.planned_s[f.beacon]) <= window_s)
    hits = np.zeros((result.runs, b.count), dtype=bool)
    hits[f.run[near], f.beacon[near]] = True
    return metrics.CalibrationSuccess(hits)


def planned_counts(plan: Plan, grid: Grid, step_s: float) -> CountArray:
    """Coverage of the nominal track (the plan flown exactly): the theoretical value, (1, n_x, n_y)."""
    track = nominal_track(plan, step_s)
    poses = np.column_stack([track.xy, track.theta])[None]
    return coverage_counts(grid, poses, plan.swath_each_side_m, track.sonar_on[None])


def metrics_row(result: MonteCarloResult, plan: Plan, delta: float = DELTA, epsilon: float = EPSILON,
                window_s: float | None = None, curve_every_s: float = 10.0) -> dict[str, Any]:
    """The paper's section 5 figures of one Monte Carlo, as one JSON-ready row.

    Scalars: coverage over the target (eq. 10's ``P(C >= 1 - delta)``, the
    fraction seen at least once, mean and maximum counts, all means over
    runs), horizontal RMSE over runs and the whole mission (eq. 11), end-point
    error percentiles, calibration success (``None`` without beacons).
    ``curves`` holds the figures' data: RMSE over time every
    ``curve_every_s``, the coverage histogram (Fig. 8), every run's end-point
    error (Fig. 11) and the success per beacon. A run that stopped early is
    frozen at its end point while the others go on: the RMSE (the scalar and
    the curve) counts each run over its own mission only, the end-point
    error counts that end once.
    """
    mask = result.grid.inside
    counts = result.counts
    covered = metrics.covered_once_fraction(counts, mask)
    probability = metrics.p_coverage(covered.values, delta, epsilon)
    planned = planned_counts(plan, result.grid, result.step_s)
    est, tru = result.estimate[..., :2], result.truth[..., :2]

    def f64(a: Float32Array) -> FloatArray:
        return a.astype(np.float64)

    # over time chunks: the float64 copies of a 500-run mission stay small. Eq. 11 over each run's
    # own mission: a run that has finished is frozen at its end point until the slowest one does
    last = np.where(result.finish_step >= 0, result.finish_step, result.poses - 1)
    chunk = 4096
    sums = [metrics.squared_error_sums(f64(est[:, k:k + chunk]), f64(tru[:, k:k + chunk]), last - k)
            for k in range(0, result.poses, chunk)]
    total, flying = np.concatenate([t for t, _ in sums]), np.concatenate([c for _, c in sums])
    rmse = float(np.sqrt(total.sum() / flying.sum()))
    rmse_t = np.sqrt(total / flying)  # the slowest run flies to the last pose: never 0 / 0
    endpoint = metrics.endpoint_errors(f64(est[:, -1:]), f64(tru[:, -1:]))
    ends = metrics.spread(endpoint)
    window = calibration_window_s(plan) if window_s is None else window_s
    calibration = calibration_hits(result, window) if result.beacons.count else None
    every = max(round(curve_every_s / result.step_s), 1)
    done = result.finish_step >= 0
    fixes_accepted = int(result.fixes.accepted.sum())
    return {
        "method": result.method,
        "d_max_m": result.d_max_m,
        "runs": result.runs,
        "beacons": result.beacons.count,
        "covered_once_fraction": covered.mean,
        "mean_coverage": metrics.mean_coverage(counts, mask).mean,
        "max_coverage": metrics.max_coverage(counts, mask).mean,
        "p_coverage": probability.probability,
        "p_coverage_meets": probability.meets,
        "delta": delta,
        "epsilon": epsilon,
        "planned_covered_once_fraction": metrics.covered_once_fraction(planned, mask).mean,
        "planned_mean_coverage": metrics.mean_coverage(planned, mask).mean,
        "rmse_m": rmse,
        "endpoint_error_mean_m": ends.mean,
        "endpoint_error_p50_m": ends.p50,
        "endpoint_error_p95_m": ends.p95,
        "endpoint_error_max_m": ends.max,
        "calibration_success": None if calibration is None else calibration.rate,
        "calibration_window_s": window,
        "fixes_per_run": fixes_accepted / result.runs,
        "fixes_rejected_share": (1.0 - fixes_accepted / len(result.fixes.run)) if len(result.fixes.run) else None,
        "completed_share": float(done.mean()),
        "mission_time_mean_s": float(np.mean(np.where(done, result.finish_step, result.poses - 1)) * result.step_s),
        "cholesky_recoveries": result.cholesky_recoveries,
        "wall_s": result.wall_s,
        "curves": {
            "time_s": (np.arange(0, result.poses, every) * result.step_s).tolist(),
            "rmse_m": rmse_t[::every].tolist(),
            "coverage_histogram": metrics.coverage_histogram(counts, mask).tolist(),
            "endpoint_errors_m": endpoint.tolist(),
            "calibration_per_beacon": [] if calibration is None else calibration.per_point.tolist(),
        },
    }
