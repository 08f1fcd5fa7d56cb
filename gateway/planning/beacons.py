"""Beacon drop points by Algorithm 1 of the paper, made irregular.

Walk the path at the filter step and grow the predicted error (covariance
with compass updates plus the eq. 4 bias). Where its 95 % radius reaches
``V_max = eta * d_max`` (or a lower ``max_error`` that the coverage asks
for, when given) a calibration point is due: the predicted error is
reset to what a USBL fix at that geometry leaves, and the walk goes on from
there.

Drop points exactly on the threshold points would draw the lawnmower for
anyone who sees them, so each is moved by a random offset that keeps it
reachable:

* along the track, only earlier (up to ``max_advance`` of the way back to the
  previous fix): the AUV then gets its fix sooner, with a smaller error, and
  the walk resumes from the earlier point, so every later point moves too;
* across the track, at most the range margin left at that point: a beacon at
  lateral offset ``c`` is heard by an AUV ``r`` off its track as long as
  ``c + r <= sqrt(d_max^2 - dz^2)``, with ``r`` the predicted radius there;
* never inside an obstacle's keep-out (offsets are redrawn, then dropped).

Without a random generator the points stay on the track (the naive plan).
The k-th beacon draws from its own stream (seeded by one draw of the
generator and k), so a walk at a slightly different threshold moves each
beacon by the same share of its room: the planner's search over thresholds
then sees the coverage change with the threshold, not with the dice.

The walk computes the error a run of steps at a time (``gateway.nav.error_segments``,
compiled), each run about as long as the last interval between fixes, and
finds the first step at the threshold in it.

``prediction="eq4"`` is the paper as written: the error is eq. 4 alone
(``prediction.eq4_radius``, no compass, no covariance), reset to zero at each
fix, and the threshold is ``eta * d_max`` only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gateway.nav import models
from gateway.nav.error_segments import ErrorState, Segment, SegmentPredictor, StepModel, fix_reset, radius_of
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray
from gateway.nav.prediction import NominalPath, eq4_radius
from gateway.planning.bounds import PlanningError
from gateway.planning.scenario import PREDICTIONS

# Share of the way back to the previous fix a drop point may move up the track.
MAX_ADVANCE = 0.5
OFFSET_ATTEMPTS = 8
# Steps of the first run of the closed-form walk (each further run without a fix doubles).
FIRST_RUN_STEPS = 4096


@dataclass(frozen=True, slots=True)
class CalibrationPoint:
    step: int  # index into the nominal path where the AUV passes the beacon
    x: float  # drop point
    y: float
    time_s: float  # planned AUV time at the point, from the AUV's start
    predicted_radius_m: float  # predicted error as the AUV reaches it, before the fix
    threshold_step: int  # where the error would have reached V_max
    lateral_offset_m: float  # signed, from the track (positive to starboard)


@dataclass(frozen=True, slots=True)
class ErrorWalk:
    points: tuple[CalibrationPoint, ...]
    radius: FloatArray  # predicted 95 % error radius per step, with the planned fixes


def calibration_threshold(d_max: float, eta: float, max_error: float | None) -> float:
    """The predicted error at which a fix is due: what a beacon can still correct, or less."""
    return eta * d_max if max_error is None else min(eta * d_max, max_error)


def place_calibration_points(path: NominalPath, params: FilterParams, p0: FloatArray,
                             d_max: float, eta: float, dz: float, use_compass: bool = True,
                             rng: np.random.Generator | None = None,
                             allowed: Callable[[float, float], bool] | None = None,
                             max_advance: float = MAX_ADVANCE, max_error: float | None = None,
                             max_points: int | None = None, prediction: str = "filter",
                             model: StepModel | None = None) -> ErrorWalk:
    """The walk; more than ``max_points`` fixes raise ``PlanningError`` as soon as they are due (a
    threshold below what a fix leaves asks for one at every step, and the USV route for as many).
    ``prediction`` is ``"filter"`` or ``"eq4"`` (the module's docstring); ``"eq4"`` ignores ``max_error``.
    ``model`` is the path's ``StepModel`` (``SegmentPredictor``'s), when the caller walks it again and again."""
    if prediction not in PREDICTIONS:
        raise ValueError(f"prediction is {prediction!r}, must be one of {', '.join(map(repr, PREDICTIONS))}")
    streams = None if rng is None else _BeaconStreams(int(rng.integers(2**63)))
    if prediction == "eq4":
        return _eq4_walk(path, params, d_max, eta, dz, streams, allowed, max_advance, max_points)
    fast = SegmentPredictor(params, path.theta, path.u, use_compass, model)
    v_max = calibration_threshold(d_max, eta, max_error)
    reach = models.horizontal_reach(d_max, dz)
    n = len(path.u)
    radius = np.zeros(n + 1)
    state = ErrorState(np.asarray(p0, dtype=np.float64), (0.0, 0.0), 0)
    radius[0] = _radius(state)
    since_fix: list[Segment] = []  # the runs computed since the last fix, to move a fix earlier
    last_fix = k = 0
    chunk = FIRST_RUN_STEPS
    points: list[CalibrationPoint] = []
    while k < n:
        seg = fast.segment(state, k, chunk, stop_at=v_max)
        since_fix.append(seg)
        over = np.flatnonzero(seg.radius[1:] >= v_max)
        if over.size == 0:  # no fix due in this run: go on from its end, with a longer one
            steps = len(seg.radius) - 1
            radius[k + 1:k + steps + 1] = seg.radius[1:]
            k += steps
            state = seg.state(steps)
            chunk *= 2
            continue
        due = k + int(over[0]) + 1
        radius[k + 1:due + 1] = seg.radius[1:due - k + 1]
        j, x, y, offset = due, float(path.xy[due, 0]), float(path.xy[due, 1]), 0.0
        if streams is not None:
            j, x, y, offset = _irregular(path, radius, due, last_fix, reach, streams.of(len(points)), allowed,
                                         max_advance)
        run = next(s for s in reversed(since_fix) if s.start <= j)
        at_j = run.state(j - run.start)
        points.append(CalibrationPoint(j, x, y, float(path.time[j]), float(radius[j]), due, offset))
        _check_count(points, max_points, path, v_max)
        state = ErrorState(fix_reset(at_j.p, math.hypot(offset, dz), dz, d_max, params), (0.0, 0.0), 0)
        radius[j] = _radius(state)
        # the next fix is due about as far on as this one was: compute a little more than that
        chunk = max(FIRST_RUN_STEPS // 8, math.ceil(1.25 * (due - last_fix)))
        k = last_fix = j
        since_fix = []
    return ErrorWalk(tuple(points), radius)


def _eq4_walk(path: NominalPath, params: FilterParams, d_max: float, eta: float, dz: float,
              streams: _BeaconStreams | None, allowed: Callable[[float, float], bool] | None,
              max_advance: float, max_points: int | None) -> ErrorWalk:
    """Algorithm 1 on eq. 4: a fix where ``|mu|`` reaches ``eta * d_max``, ``mu`` restarting there."""
    v_max = eta * d_max
    reach = models.horizontal_reach(d_max, dz)
    n = len(path.u)
    radius = np.zeros(n + 1)
    points: list[CalibrationPoint] = []
    k = 0
    while k < n:
        run = eq4_radius(path, params.sigma_omega, k)
        over = np.flatnonzero(run[1:] >= v_max)
        if over.size == 0:
            radius[k:] = run
            break
        due = k + int(over[0]) + 1
        radius[k:due + 1] = run[:due - k + 1]
        j, x, y, offset = due, float(path.xy[due, 0]), float(path.xy[due, 1]), 0.0
        if streams is not None:
            j, x, y, offset = _irregular(path, radius, due, k, reach, streams.of(len(points)), allowed, max_advance)
        points.append(CalibrationPoint(j, x, y, float(path.time[j]), float(radius[j]), due, offset))
        _check_count(points, max_points, path, v_max)
        radius[j] = 0.0
        k = j
    return ErrorWalk(tuple(points), radius)


def _radius(state: ErrorState) -> float:
    return float(radius_of(state.p[None, :2, :2], np.asarray(state.bias)[None])[0])


def _check_count(points: list[CalibrationPoint], max_points: int | None, path: NominalPath, v_max: float) -> None:
    if max_points is not None and len(points) > max_points:
        raise PlanningError(
            f"more than {max_points} beacons are due in the first {points[-1].time_s / 3600:.2g} h of a "
            f"{float(path.time[-1]) / 3600:.2g} h mission (calibration threshold {v_max:.3g} m): raise usbl.eta, "
            "usbl.d_max_m or planner.max_error_m, or plan a smaller area")


@dataclass(frozen=True, slots=True)
class _BeaconStreams:
    seed: int

    def of(self, k: int) -> np.random.Generator:
        """The k-th beacon's own random stream."""
        return np.random.default_rng([self.seed, k])


def _irregular(path: NominalPath, radius: FloatArray, k: int, last_fix: int, reach: float,
               rng: np.random.Generator, allowed: Callable[[float, float], bool] | None,
               max_advance: float) -> tuple[int, float, float, float]:
    """A random drop point no later than step ``k``, within the range margin, outside keep-outs;
    failing that, the latest allowed point on the track back to ``earliest`` (else the track at ``k``)."""
    earliest = max(last_fix + 1, k - math.floor(max_advance * (k - last_fix)))
    for _ in range(OFFSET_ATTEMPTS):
        j = int(rng.integers(earliest, k + 1))
        margin = max(reach - float(radius[j]), 0.0)
        offset = float(rng.uniform(-margin, margin))
        heading = float(path.theta[j])
        # starboard of a heading theta (x north, y east) is (-sin theta, cos theta)
        x = float(path.xy[j, 0]) - offset * math.sin(heading)
        y = float(path.xy[j, 1]) + offset * math.cos(heading)
        if allowed is None or allowed(x, y):
            return j, x, y, offset
    for j in range(k, earliest - 1, -1):
        if allowed is None or allowed(float(path.xy[j, 0]), float(path.xy[j, 1])):
            return j, float(path.xy[j, 0]), float(path.xy[j, 1]), 0.0
    return k, float(path.xy[k, 0]), float(path.xy[k, 1]), 0.0
