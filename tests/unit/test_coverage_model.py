"""The planner's coverage model (issue 12, parts 1 and 2): hand-computed cases, a Monte Carlo, a target met."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from gateway.evaluation import monte_carlo as mc
from gateway.evaluation.coverage import coverage_counts, target_grid
from gateway.nav.pass_prediction import BeaconField, PassCovariances, PassPredictor
from gateway.nav.prediction import ErrorPropagator, NominalPath, sample_path
from gateway.planning.coverage_model import (
    coverage_geometry,
    expected_excess,
    pass_predictor,
    predict_coverage,
    sample_steps,
)
from gateway.planning.lanes import Lane
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, load_scenario

SWATH = 50.0


def test_expected_excess_by_hand() -> None:
    # X ~ N(0, 20^2), o = 15: E[max(X - o, 0)] = s phi(o/s) - o (1 - Phi(o/s))
    s, o = 20.0, 15.0
    phi = math.exp(-0.5 * (o / s) ** 2) / math.sqrt(2 * math.pi)
    big_phi = 0.5 * (1 + math.erf(o / s / math.sqrt(2)))
    mean, var = expected_excess(np.array([s]), np.array([o]))
    assert mean[0] == pytest.approx(s * phi - o * (1 - big_phi), rel=1e-12)
    draws = np.random.default_rng(0).normal(0.0, s, 2_000_000)
    excess = np.maximum(draws - o, 0.0)
    assert mean[0] == pytest.approx(excess.mean(), rel=5e-3)
    assert var[0] == pytest.approx(excess.var(), rel=1e-2)
    # no spread: nothing lost while the overlap holds
    assert expected_excess(np.array([0.0]), np.array([5.0]))[0][0] == pytest.approx(0.0, abs=1e-12)


def _two_lanes(gap: float, length: float = 1000.0) -> tuple[list[tuple[float, float, str]], list[Lane], NominalPath]:
    """Two lanes along north, ``gap`` apart in east, swept up then down, 1 m a step."""
    lanes = [Lane((0.0, 0.0), (length, 0.0)), Lane((length, gap), (0.0, gap))]
    route = [(0.0, 0.0, "lane_start"), (length, 0.0, "lane_end"), (length, gap, "lane_start"), (0.0, gap, "lane_end")]
    path = sample_path(np.array([(x, y) for x, y, _ in route]), 1.0, 1.0)
    return route, lanes, path


def test_two_parallel_lanes_against_their_own_monte_carlo() -> None:
    """Two lanes 90 m apart (swaths overlap 10 m), offsets across drawn with a known joint law: the
    model's expected covered fraction against painting the offset tracks, draw by draw."""
    gap, length = 90.0, 1000.0
    route, lanes, path = _two_lanes(gap, length)
    # the target: the two swaths' outer edges 10 m inside it on either side, the lanes' length
    target = [(0.0, -SWATH + 10.0), (length, -SWATH + 10.0), (length, gap + SWATH - 10.0), (0.0, gap + SWATH - 10.0)]
    from shapely.geometry import Polygon

    geom = coverage_geometry(route, lanes, path, Polygon(target), SWATH, gap, 0.0, 1.0, 1.0, cell_m=2.0)
    assert len(geom.strip_steps) == 20  # every 50 m of the first lane sees the second
    assert np.allclose(geom.strip_overlap, 2 * SWATH - gap)
    assert np.allclose(geom.edge_margin, 10.0)  # swath less the 40 m to the boundary, on each outer side
    assert len(geom.end_steps) == 4
    # the joint law of the two lanes' east offsets: sd 12 and 16, correlation 0.5
    sd1, sd2, rho = 12.0, 16.0, 0.5
    rel_sd = math.sqrt(sd1**2 + sd2**2 - 2 * rho * sd1 * sd2)
    strip, _ = expected_excess(np.array([rel_sd]), np.array([2 * SWATH - gap]))
    edge1, _ = expected_excess(np.array([sd1]), np.array([10.0]))
    edge2, _ = expected_excess(np.array([sd2]), np.array([10.0]))
    area = geom.target_area_m2
    predicted = geom.planned_fraction - length * (strip[0] + edge1[0] + edge2[0]) / area
    # the model itself, fed that law at its sample steps (east only: no along-track error)
    steps, pairs = sample_steps(geom)
    on_first = steps < length + gap
    position = np.zeros((len(steps), 2, 2))
    position[:, 1, 1] = np.where(on_first, sd1**2, sd2**2)
    cross = np.zeros((len(pairs), 2, 2))
    cross[:, 1, 1] = rho * sd1 * sd2
    model = predict_coverage(geom, PassCovariances(position, cross))
    assert model.covered_fraction == pytest.approx(predicted, abs=1e-9)
    assert np.allclose(model.strip_probability, 0.5 * (1 + math.erf((2 * SWATH - gap) / rel_sd / math.sqrt(2))))
    # the same by painting: offsets constant along each lane (fully correlated along it)
    rng = np.random.default_rng(1)
    cov = np.array([[sd1**2, rho * sd1 * sd2], [rho * sd1 * sd2, sd2**2]])
    offsets = rng.multivariate_normal([0.0, 0.0], cov, 400)
    grid = target_grid(target, 2.0)
    n = len(path.xy)
    on_second = np.arange(n) * 1.0 >= length + gap
    tracks = np.repeat(np.column_stack([path.xy, path.theta])[None], len(offsets), axis=0)
    tracks[:, :, 1] += np.where(on_second, offsets[:, 1:2], offsets[:, 0:1])
    sonar = np.ones(n, dtype=bool)
    sonar[(np.arange(n) > length) & (np.arange(n) < length + gap)] = False  # the turn between them
    counts = coverage_counts(grid, tracks, SWATH, sonar)
    painted = float(np.mean([np.mean(c[grid.inside] > 0) for c in counts]))
    assert predicted == pytest.approx(painted, abs=0.004)


def test_a_lane_ending_at_a_slanted_edge_loses_only_the_target_it_stops_short_of() -> None:
    """The north edge runs at 45 degrees (x = 960 + y): the first lane's end at (1000, 0) overshoots
    the target by 40 m at its centre line, by 76 m at the strip's west side and 4 m at its east
    side (five offsets 18 m apart across its 90 m). An along-track shift loses target only past
    those margins; the other three ends meet the target (margin 0)."""
    gap, length = 90.0, 1000.0
    route, lanes, path = _two_lanes(gap, length)
    from shapely.geometry import Polygon

    target = Polygon([(0.0, -60.0), (length - 100.0, -60.0), (length + 100.0, 140.0), (0.0, 140.0)])
    geom = coverage_geometry(route, lanes, path, target, SWATH, gap, 0.0, 1.0, 1.0, cell_m=2.0)
    assert len(geom.end_steps) == 4
    assert geom.end_margin[1] == pytest.approx([76.0, 58.0, 40.0, 22.0, 4.0])
    assert np.all(geom.end_margin[[0, 2, 3]] == 0.0)
    # the model's loss at that end, sd 30 m along the lane there and nothing anywhere else
    steps, pairs = sample_steps(geom)
    position = np.zeros((len(steps), 2, 2))
    position[len(steps) - 4 + 1] = np.diag([30.0**2, 0.0])
    model = predict_coverage(geom, PassCovariances(position, np.zeros((len(pairs), 2, 2))))
    parts, _ = expected_excess(np.full(5, 30.0), np.array([76.0, 58.0, 40.0, 22.0, 4.0]))
    assert model.loss_by_kind["ends"] == pytest.approx(parts.sum() * gap / 5 / geom.target_area_m2)
    flush, _ = expected_excess(np.array([30.0]), np.array([0.0]))  # an end square to the edge
    assert model.loss_by_kind["ends"] < flush[0] * gap / geom.target_area_m2 / 3.0  # was the whole of it


def test_cross_covariance_of_passes_matches_the_reference_recursion() -> None:
    """Without fixes: position blocks equal ErrorPropagator's, and the cross-covariance of a step with
    itself is its covariance."""
    plan_scenario = load_scenario("quick")
    plan = make_plan(plan_scenario, seed=0, use_beacons=False)
    path = sample_path(np.array([(w.x, w.y) for w in plan.auv_route]), plan.auv_speed_mps, 1.0)
    params, p0 = plan_scenario.filter_params(), plan_scenario.initial_covariance()
    steps = np.array([0, 10, 500, 1500])
    out = PassPredictor(path, params, p0, steps, [(500, 500), (10, 1500)]).covariances()
    prop = ErrorPropagator(params, p0, path)
    ref = {0: prop.p[:2, :2].copy()}
    for k in range(1500):
        prop.step(k)
        if k + 1 in (10, 500, 1500):
            ref[k + 1] = prop.p[:2, :2].copy()
    for i, k in enumerate(steps):
        assert np.allclose(out.position[i], ref[int(k)], rtol=1e-9, atol=1e-9)
    assert np.allclose(out.cross[0], ref[500], rtol=1e-9)
    # correlated drift: the passes share most of their error, less than the later one's own
    c = out.cross[1]
    assert 0 < c[1, 1] < ref[1500][1, 1]


@functools.cache
def _quick_plans() -> dict[str, Plan]:
    base = [Override("usbl.d_max_m", 200.0, "--d-max")]
    return {"none": make_plan(load_scenario("quick"), seed=0, use_beacons=False),
            "algorithm1": make_plan(load_scenario("quick", [*base, Override("planner.coverage_target", 0.0, "t")]),
                                    seed=0),
            "target": make_plan(load_scenario("quick", [*base, Override("planner.coverage_target", 0.995, "t")]),
                                seed=0)}


def test_the_planner_meets_a_coverage_target_with_the_fewest_beacons_it_finds() -> None:
    plans = _quick_plans()
    alg1, target = plans["algorithm1"], plans["target"]
    assert alg1.coverage_target == 0.0 and all(b.placed_by == "range" for b in alg1.beacons)
    assert alg1.predicted_covered_fraction / alg1.predicted_planned_fraction < 0.995  # the target asks for more
    assert target.predicted_covered_fraction / target.predicted_planned_fraction >= 0.995
    assert len(target.beacons) > len(alg1.beacons)
    assert all(b.placed_by == "coverage" for b in target.beacons)
    assert target.calibration_threshold_m < alg1.calibration_threshold_m
    # still within the USBL's reach of the route (Plan.read checks it) and moved off the track
    assert Plan.from_dict(json.loads(target.to_json())).beacons == target.beacons
    assert any(abs(b.x) > 0 for b in target.beacons)


def test_the_model_against_a_small_monte_carlo() -> None:
    """Predicted covered fraction within 3 points of 48 closed-loop runs (their own spread ~1 point)."""
    for name, plan in _quick_plans().items():
        method = "proposed" if plan.beacons else "ukf_only"
        result = mc.simulate(plan, method, 48, seed=3)
        row = mc.metrics_row(result, plan)
        assert plan.predicted_planned_fraction == pytest.approx(row["planned_covered_once_fraction"], abs=1e-9)
        assert plan.predicted_covered_fraction == pytest.approx(row["covered_once_fraction"], abs=0.03), name


def test_beacons_in_the_model_are_heard_only_once_on_the_seabed() -> None:
    plan = _quick_plans()["target"]
    scenario = load_scenario("quick")
    path = sample_path(np.array([(w.x, w.y) for w in plan.auv_route]), plan.auv_speed_mps, 1.0)
    xy = np.array([(b.x, b.y) for b in plan.beacons])
    dz = plan.beacons[0].depth - plan.auv_depth_m
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    never = BeaconField(xy, dz, np.full(len(xy), 1e9), plan.d_max_m)
    always = BeaconField(xy, dz, np.zeros(len(xy)), plan.d_max_m)
    nothing = BeaconField(np.zeros((0, 2)), dz, np.zeros(0), plan.d_max_m)
    route = [(w.x, w.y, w.kind) for w in plan.auv_route]
    from gateway.planning.lanes import plan_lanes

    cov = plan_lanes(scenario.target, scenario.obstacles, scenario.lane_spacing_m, scenario.obstacle_margin_m,
                     scenario.start, scenario.end, None)
    geom = coverage_geometry(route, cov.lanes, path, scenario.target, plan.swath_each_side_m, cov.spacing,
                             cov.direction, plan.auv_speed_mps, 1.0)
    predictor = pass_predictor(geom, path, params, p0)
    a = predict_coverage(geom, predictor.covariances(never)).covered_fraction
    b = predict_coverage(geom, predictor.covariances(nothing)).covered_fraction
    c = predict_coverage(geom, predictor.covariances(always)).covered_fraction
    assert a == pytest.approx(b, abs=1e-12)
    assert c > b


def test_cross_covariance_against_a_simulated_error_process() -> None:
    """``Cov(e_late, e_early)`` against sampled errors of the linearised filter itself (predict, noise,
    compass update): e+ = (I - K h)(F e + w) - K v, with the gains of the reference recursion."""
    scenario = load_scenario("quick")
    plan = make_plan(scenario, seed=0, use_beacons=False)
    path = sample_path(np.array([(w.x, w.y) for w in plan.auv_route]), plan.auv_speed_mps, 1.0)
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    early, late = 300, 1200
    out = PassPredictor(path, params, p0, [early, late], [(early, late)]).covariances()
    prop = ErrorPropagator(params, p0, path)
    rng = np.random.default_rng(4)
    samples = 20_000
    e = rng.multivariate_normal(np.zeros(5), p0, samples)
    h = np.zeros(5)
    h[2] = h[3] = 1.0
    r = params.sigma_compass**2
    kept = None
    for k in range(late):
        f, q = prop._f[k], prop._q[k]
        prior = f @ prop.p @ f.T + q
        gain = prior @ h / (h @ prior @ h + r)
        w = rng.multivariate_normal(np.zeros(5), q + 1e-18 * np.eye(5), samples, method="eigh")
        e = e @ f.T + w
        e = e - np.outer(e @ h + np.sqrt(r) * rng.standard_normal(samples), gain)
        prop.step(k)
        if k + 1 == early:
            kept = e[:, :2].copy()
    assert kept is not None
    sampled = (e[:, :2].T @ kept) / samples
    assert np.allclose(np.cov(e[:, :2].T), out.position[1], rtol=0.05, atol=1.0)
    assert np.allclose(sampled, out.cross[0], rtol=0.06, atol=2.0)
    # and it is far from zero: the two passes share their drift
    assert out.cross[0][1, 1] > 0.3 * math.sqrt(out.position[0][1, 1] * out.position[1][1, 1])
