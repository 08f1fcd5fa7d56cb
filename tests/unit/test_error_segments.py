"""The compiled predicted error (``error_segments``) against the reference recursion in numpy (``ErrorPropagator``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from shapely.geometry import Point
from test_prediction import lawnmower_10km

from gateway.nav import models
from gateway.nav.error_segments import CONFIDENCE_95_2D, ErrorState, SegmentPredictor, fix_reset
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray
from gateway.nav.prediction import (
    ErrorPropagator,
    NominalPath,
    after_fix,
    fix_covariance,
    pass_heading_variance,
    predict_error,
    sample_path,
)
from gateway.planning import beacons
from gateway.planning.lanes import keep_out, plan_lanes
from gateway.planning.planner import auv_route
from gateway.planning.scenario import load_scenario


def _stepped(params: FilterParams, p0: np.ndarray, path: NominalPath, start: int, steps: int,
             bias: tuple[float, float] = (0.0, 0.0), use_compass: bool = True) -> tuple[np.ndarray, np.ndarray]:
    prop = ErrorPropagator(params, p0, path, use_compass)
    prop.restore((p0, bias, 0))
    radius = [prop.radius()]
    for k in range(start, start + steps):
        radius.append(prop.step(k))
    return np.array(radius), prop.p


@pytest.mark.parametrize("name", ["paper", "quick"])
def test_compiled_run_equals_the_recursion_along_a_lawnmower(name: str) -> None:
    """Turns, lane changes and the compass's slow heading/bias mode: every step within 1e-8."""
    scenario = load_scenario(name)
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    path = lawnmower_10km()
    fast = SegmentPredictor(params, path.theta, path.u)
    n = len(path.u)
    seg = fast.segment(ErrorState(p0, (0.0, 0.0), 0), 0, n)
    radius, p_end = _stepped(params, p0, path, 0, n)
    assert seg.radius == pytest.approx(radius, rel=1e-8)
    assert seg.state(n).p == pytest.approx(p_end, rel=1e-7, abs=1e-12)
    assert radius[-1] > 5.0 * radius[0]  # the error does grow: the comparison is not of constants
    # the eq. 4 bias itself, each axis (the radius sees only its length)
    reference = predict_error(path, params, p0)  # keeps every step's covariance, for the middle of the run
    prop = ErrorPropagator(params, p0, path)
    biases = [prop.bias]
    for k in range(n):
        prop.step(k)
        biases.append(prop.bias)
    assert seg.bias == pytest.approx(np.array(biases), rel=1e-8, abs=1e-12)
    assert np.abs(seg.bias[-1]).min() > 0.0  # both axes carry a bias: a sign on either would show
    # the state in the middle of a run (run again from its start) and at its end
    assert seg.state(n // 3).p == pytest.approx(reference.covariance[n // 3], rel=1e-9, abs=1e-12)
    assert seg.state(n).steps_since_fix == n
    with pytest.raises(IndexError):
        seg.state(n + 1)
    with pytest.raises(dataclasses.FrozenInstanceError):  # a state handed out is not changed behind its back
        seg.first.steps_since_fix = 3  # type: ignore[misc]


def _after_a_fix() -> tuple[FilterParams, NominalPath, ErrorPropagator]:
    """The reference 1500 steps along the lawnmower from the paper's start, then a fix: position,
    heading, bias and scale errors correlated."""
    scenario = load_scenario("paper")
    params = scenario.filter_params()
    path = lawnmower_10km()
    prop = ErrorPropagator(params, scenario.initial_covariance(), path)
    for k in range(1500):
        prop.step(k)
    prop.p = after_fix(prop.p, fix_covariance(params, 150.0, 100.0), 1e-4)
    return params, path, prop


def test_compiled_run_from_a_fix_with_cross_correlations() -> None:
    """A run that starts after a fix (position, heading, bias and scale errors correlated),
    mid-path, with a dead-reckoning bias already built up."""
    params, path, prop = _after_a_fix()
    fixed = prop.p
    assert abs(fixed[0, 4]) > 1e-9 and abs(fixed[2, 4]) > 1e-12  # correlations with the scale error
    bias = (3.0, -2.0)
    fast = SegmentPredictor(params, path.theta, path.u)
    steps = len(path.u) - 1500
    seg = fast.segment(ErrorState(fixed, bias, 0), 1500, steps)
    radius, p_end = _stepped(params, fixed, path, 1500, steps, bias)
    assert seg.radius == pytest.approx(radius, rel=1e-8)
    assert seg.last == pytest.approx(p_end, rel=1e-7, abs=1e-12)
    # the upper triangle is computed and mirrored: symmetric to the bit, as the reference is only nearly
    assert np.array_equal(seg.last, seg.last.T) and np.array_equal(seg.state(steps // 2).p, seg.state(steps // 2).p.T)


@pytest.mark.parametrize(("slant", "dz", "d_max"), [
    (150.0, 100.0, 500.0), (2000.0, 10.0, 2000.0), (100.0, 100.0, 300.0), (40.0, -30.0, 100.0),
    (100.0, 100.0, 100.0),  # heard from overhead only: the chord's 2 m floor
])
def test_compiled_fix_reset_equals_the_reference(slant: float, dz: float, d_max: float) -> None:
    """The walk's compiled reset against ``after_fix`` of ``fix_covariance`` and ``pass_heading_variance``,
    from a covariance with every cross-correlation (a run after an earlier fix): far and near beacons,
    one straight below, one above, one heard only from overhead."""
    params, _, prop = _after_a_fix()
    for k in range(1500, 2500):
        prop.step(k)
    reset = fix_covariance(params, slant, dz)
    reference = after_fix(prop.p, reset, pass_heading_variance(reset, d_max, dz))
    compiled = fix_reset(prop.p, slant, dz, d_max, params)
    assert compiled == pytest.approx(reference, rel=1e-9, abs=1e-15)
    assert np.array_equal(compiled, compiled.T)
    # the fix does pull the position to it: the comparison is not of an unchanged covariance
    assert compiled[0, 0] < 0.9 * prop.p[0, 0] and abs(compiled[2, 4]) > 0.0


def test_the_radius_of_a_small_covariance_equals_the_reference() -> None:
    """Below a square metre of position variance (a fix from a good array, close by), the radius is
    still the largest sigma's 95 %: no floor of a metre."""
    scenario = load_scenario("paper")
    params = scenario.filter_params()
    path = lawnmower_10km()
    p0 = np.diag([0.04, 0.01, 1e-6, 1e-6, 1e-6])
    seg = SegmentPredictor(params, path.theta, path.u).segment(ErrorState(p0, (0.0, 0.0), 0), 0, 5)
    radius, _ = _stepped(params, p0, path, 0, 5)
    assert seg.radius == pytest.approx(radius, rel=1e-8)
    assert seg.radius[0] == pytest.approx(CONFIDENCE_95_2D * 0.2, rel=1e-12)


def test_compiled_run_without_compass_equals_the_recursion() -> None:
    """No compass: the heading error a random walk, the eq. 4 bias from ``i sigma_w^2``, counted
    from the state's own steps since its fix."""
    scenario = load_scenario("quick")
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    path = lawnmower_10km()
    n = len(path.u)
    seg = SegmentPredictor(params, path.theta, path.u, use_compass=False).segment(ErrorState(p0, (0.0, 0.0), 0), 0, n)
    radius, p_end = _stepped(params, p0, path, 0, n, use_compass=False)
    assert seg.radius == pytest.approx(radius, rel=1e-8)
    assert seg.state(n).p == pytest.approx(p_end, rel=1e-7, abs=1e-12)
    with_compass = predict_error(path, params, p0)
    assert radius[-1] > 2.0 * with_compass.radius[-1]  # the compass matters: the two are not the same run
    later = SegmentPredictor(params, path.theta, path.u, use_compass=False).segment(ErrorState(p0, (0.0, 0.0), 40),
                                                                                    0, 10)
    prop = ErrorPropagator(params, p0, path, use_compass=False)
    prop.restore((p0, (0.0, 0.0), 40))
    assert later.radius[1:] == pytest.approx([prop.step(k) for k in range(10)], rel=1e-10)
    assert later.state(10).steps_since_fix == 50
    with pytest.raises(ValueError, match="not a step of the path"):
        SegmentPredictor(params, path.theta, path.u).segment(ErrorState(p0, (0.0, 0.0), 0), n + 1, 10)


def test_a_run_keeps_checkpoints_and_stops_where_asked() -> None:
    """``state(i)`` runs again from the checkpoint before ``i``: the same numbers to the bit as a run
    that kept every step's covariance, either side of a checkpoint and on one. A run asked to stop at
    a radius ends on the first step that reaches it, its radii and end state those of the full run."""
    scenario = load_scenario("paper")
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    path = lawnmower_10km()
    n = len(path.u)
    fast = SegmentPredictor(params, path.theta, path.u)
    start = ErrorState(p0, (0.0, 0.0), 7)
    every = fast.segment(start, 100, n - 100, every=1)
    kept = fast.segment(start, 100, n - 100, every=64)
    assert kept.covariance.shape == ((n - 100) // 64 + 1, 5, 5)
    for i in (0, 1, 63, 64, 65, 127, 128, 1000, n - 101, n - 100):
        assert np.array_equal(kept.state(i).p, every.state(i).p), i
        assert kept.state(i).steps_since_fix == 7 + i
        assert kept.state(i).bias == every.state(i).bias
    at = 150.0  # reached about two thousand steps in (the radius shrinks again on the turns)
    first = int(np.flatnonzero(every.radius[1:] >= at)[0]) + 1
    assert 1000 < first < n - 1000
    stopped = fast.segment(start, 100, n - 100, stop_at=at)
    assert len(stopped.radius) == first + 1
    assert np.array_equal(stopped.radius, every.radius[:first + 1])
    assert np.array_equal(stopped.state(first).p, every.state(first).p)
    assert np.array_equal(stopped.state(first - 70).p, every.state(first - 70).p)
    # without the compass (the bias then counts the steps since the fix; the covariance does not)
    free = SegmentPredictor(params, path.theta, path.u, use_compass=False)
    every, kept = free.segment(start, 100, n - 100, every=1), free.segment(start, 100, n - 100)
    for i in (65, 1000, n - 101):
        assert np.array_equal(kept.state(i).p, every.state(i).p)
        assert kept.state(i).bias == every.state(i).bias and kept.state(i).steps_since_fix == 7 + i
    # a radius never reached: the whole run
    assert len(fast.segment(start, 100, n - 100, stop_at=1e9).radius) == n - 99
    with pytest.raises(ValueError, match="every is 0"):
        fast.segment(start, 0, 10, every=0)


def _reference_walk(path: NominalPath, params: FilterParams, p0: FloatArray, d_max: float, eta: float, dz: float,
                    rng: np.random.Generator | None,
                    allowed: object) -> tuple[list[beacons.CalibrationPoint], np.ndarray]:
    """Algorithm 1 a step at a time on the numpy reference, the same random draws as the planner's walk."""
    v_max = eta * d_max
    reach = models.horizontal_reach(d_max, dz)
    n = len(path.u)
    prop = ErrorPropagator(params, p0, path)
    radius = np.zeros(n + 1)
    radius[0] = prop.radius()
    history = [prop.snapshot()]
    last_fix = k = 0
    points: list[beacons.CalibrationPoint] = []
    streams = None if rng is None else beacons._BeaconStreams(int(rng.integers(2**63)))
    while k < n:
        radius[k + 1] = prop.step(k)
        k += 1
        history.append(prop.snapshot())
        if radius[k] < v_max:
            continue
        j, x, y, offset = k, float(path.xy[k, 0]), float(path.xy[k, 1]), 0.0
        if streams is not None:
            j, x, y, offset = beacons._irregular(path, radius, k, last_fix, reach, streams.of(len(points)),
                                                 allowed, beacons.MAX_ADVANCE)  # type: ignore[arg-type]
            prop.restore(history[j - last_fix])
        reset = fix_covariance(params, math.hypot(offset, dz), dz)
        points.append(beacons.CalibrationPoint(j, x, y, float(path.time[j]), float(radius[j]), k, offset))
        prop.reset(reset, pass_heading_variance(reset, d_max, dz))
        radius[j] = prop.radius()
        k = last_fix = j
        history = [prop.snapshot()]
    return points, radius


@pytest.mark.parametrize(("d_max", "seed"), [(300.0, None), (300.0, 3), (500.0, 5)])
def test_walk_by_runs_places_the_same_beacons_as_a_stepped_one(d_max: float, seed: int | None) -> None:
    """Algorithm 1 by compiled runs and a step at a time on the reference: the same fixes, the same curve."""
    sc = load_scenario("paper")
    coverage = plan_lanes(sc.target, sc.obstacles, sc.lane_spacing_m, sc.obstacle_margin_m, sc.start, sc.end)
    route = auv_route(sc, coverage)
    path = sample_path(np.array([(x, y) for x, y, _ in route]), sc.auv_speed_mps, sc.filter_step_s)
    dz = sc.beacon_depth_m - sc.auv_depth_m
    blocked = keep_out(sc.obstacles, sc.obstacle_margin_m)

    def allowed(x: float, y: float) -> bool:
        return not blocked.contains(Point(x, y))

    def rng() -> np.random.Generator | None:
        return None if seed is None else np.random.default_rng(seed)

    args = (path, sc.filter_params(), sc.initial_covariance(), d_max, sc.eta, dz)
    fast = beacons.place_calibration_points(*args, rng=rng(), allowed=allowed)
    slow_points, slow_radius = _reference_walk(*args, rng(), allowed)
    assert len(fast.points) >= 2
    assert [(p.step, p.threshold_step) for p in fast.points] == [(p.step, p.threshold_step) for p in slow_points]
    for a, b in zip(fast.points, slow_points, strict=True):
        assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=1e-6)
        assert a.predicted_radius_m == pytest.approx(b.predicted_radius_m, rel=1e-8)
    assert fast.radius == pytest.approx(slow_radius, rel=1e-8)
    assert max(fast.radius) <= sc.eta * d_max + 1e-9
    assert math.isfinite(float(fast.radius.sum()))
