"""The closed-form predicted error (``error_segments``) against the step-by-step recursion it replaces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point
from test_prediction import lawnmower_10km

from gateway.nav.error_segments import ErrorState, SegmentPredictor
from gateway.nav.filter import FilterParams
from gateway.nav.prediction import ErrorPropagator, after_fix, fix_covariance, predict_error, sample_path
from gateway.planning import beacons
from gateway.planning.lanes import keep_out, plan_lanes
from gateway.planning.planner import auv_route
from gateway.planning.scenario import load_scenario


def _stepped(params: FilterParams, p0: np.ndarray, path: object, start: int, steps: int,
             bias: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    prop = ErrorPropagator(params, p0, path)  # type: ignore[arg-type]
    prop.restore((p0, bias, 0))
    radius = [prop.radius()]
    for k in range(start, start + steps):
        radius.append(prop.step(k))
    return np.array(radius), prop.p


@pytest.mark.parametrize("name", ["paper", "quick"])
def test_closed_form_equals_the_recursion_along_a_lawnmower(name: str) -> None:
    """Turns, lane changes and the compass's slow heading/bias mode: every step within 1e-8."""
    scenario = load_scenario(name)
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    path = lawnmower_10km()
    fast = SegmentPredictor(params, path.theta, path.u)
    assert fast.closed_form
    n = len(path.u)
    seg = fast.segment(ErrorState(p0, (0.0, 0.0), 0), 0, n)
    radius, p_end = _stepped(params, p0, path, 0, n)
    assert seg.radius == pytest.approx(radius, rel=1e-8)
    assert seg.state(n).p == pytest.approx(p_end, rel=1e-7, abs=1e-12)
    assert radius[-1] > 5.0 * radius[0]  # the error does grow: the comparison is not of constants


def test_closed_form_from_a_fix_with_cross_correlations() -> None:
    """A run that starts after a fix (position, heading, bias and scale errors correlated),
    mid-path, with a dead-reckoning bias already built up; long enough to be split in blocks."""
    scenario = load_scenario("paper")
    params = scenario.filter_params()
    path = lawnmower_10km()
    prop = ErrorPropagator(params, scenario.initial_covariance(), path)
    for k in range(1500):
        prop.step(k)
    fixed = after_fix(prop.p, fix_covariance(params, 150.0, 100.0), 1e-4)
    assert abs(fixed[0, 4]) > 1e-9 and abs(fixed[2, 4]) > 1e-12  # correlations with the scale error
    bias = (3.0, -2.0)
    fast = SegmentPredictor(params, path.theta, path.u)
    steps = len(path.u) - 1500
    seg = fast.segment(ErrorState(fixed, bias, 0), 1500, steps)
    radius, _ = _stepped(params, fixed, path, 1500, steps, bias)
    assert seg.radius == pytest.approx(radius, rel=1e-8)


def test_predict_error_without_compass_falls_back_to_stepping() -> None:
    scenario = load_scenario("quick")
    path = lawnmower_10km()
    fast = SegmentPredictor(FilterParams(sigma_compass=0.0), path.theta, path.u)
    assert not fast.closed_form
    with pytest.raises(ValueError):
        fast.segment(ErrorState(scenario.initial_covariance(), (0.0, 0.0), 0), 0, 10)
    no_compass = predict_error(path, scenario.filter_params(), scenario.initial_covariance(), use_compass=False)
    with_compass = predict_error(path, scenario.filter_params(), scenario.initial_covariance())
    assert no_compass.radius[-1] > with_compass.radius[-1]


@pytest.mark.parametrize(("d_max", "seed"), [(300.0, None), (300.0, 3), (500.0, 5)])
def test_closed_form_walk_places_the_same_beacons_as_the_stepped_one(d_max: float, seed: int | None) -> None:
    """Algorithm 1 by runs in closed form and a step at a time: the same fixes, the same curve."""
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
    slow = beacons._stepped_walk(*args, True, rng(), allowed, beacons.MAX_ADVANCE, None)
    assert len(fast.points) >= 2
    assert [(p.step, p.threshold_step) for p in fast.points] == [(p.step, p.threshold_step) for p in slow.points]
    for a, b in zip(fast.points, slow.points, strict=True):
        assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=1e-6)
        assert a.predicted_radius_m == pytest.approx(b.predicted_radius_m, rel=1e-8)
    assert fast.radius == pytest.approx(slow.radius, rel=1e-8)
    assert max(fast.radius) <= sc.eta * d_max + 1e-9
    assert math.isfinite(float(fast.radius.sum()))


def test_the_closed_form_3x3_inverses_equal_numpys() -> None:
    """The cofactor inverse behind every segment's Riccati solution (issue 16: a mutant of one
    cofactor's product survived the end-to-end checks), real and complex stacks."""
    from gateway.nav.error_segments import _inv3

    rng = np.random.default_rng(16)
    real = rng.normal(size=(50, 3, 3)) + 3.0 * np.eye(3)
    cplx = real + 1j * rng.normal(size=(50, 3, 3))
    for a in (real, cplx):
        np.testing.assert_allclose(_inv3(a), np.linalg.inv(a), rtol=1e-9, atol=1e-12)
