"""The planner on the paper's scenario and on generated ones: safety, coverage, beacons, GeoJSON input."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import unary_union

from gateway.nav.prediction import sample_path
from gateway.planning import planner
from gateway.planning.beacons import place_calibration_points
from gateway.planning.lanes import free_area, keep_out, plan_lanes
from gateway.planning.plan import Plan
from gateway.planning.planner import auv_route, make_plan
from gateway.planning.scenario import KNOT, Scenario, ScenarioError, load_scenario, parse_scenario

PAPER_TEXT = (resources.files("gateway.planning") / "scenarios" / "paper.toml").read_text()
D_MAX_M = (300.0, 500.0, 1000.0, 2000.0)
# A path may run along a keep-out's edge; shapely's round buffers sag by less than this.
CLEARANCE_TOLERANCE_M = 0.1


def _paper_dict() -> dict[str, Any]:
    return tomllib.loads(PAPER_TEXT)


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario("paper")


@pytest.fixture(scope="module")
def paper_plans(paper: Scenario) -> dict[float, Plan]:
    return {d: make_plan(paper, seed=7, d_max=d) for d in D_MAX_M}


def _assert_clear(route: list[tuple[float, float]], obstacles: tuple[Polygon, ...], margin: float) -> None:
    line = LineString(route)
    for o in obstacles:
        assert line.distance(o) >= margin - CLEARANCE_TOLERANCE_M, o


def _swept_share(legs: list[tuple[tuple[float, float], tuple[float, float]]], swath: float,
                 area: Any) -> float:
    strips = unary_union([LineString([a, b]).buffer(swath, cap_style="flat") for a, b in legs])
    return float(strips.intersection(area).area / area.area)


# --------------------------------------------------------------------------
# the paper's scenario


def test_paper_scenario_holds_table_1(paper: Scenario) -> None:
    assert paper.name == "paper"
    minx, miny, maxx, maxy = unary_union([paper.target, *paper.obstacles]).bounds
    assert 0.0 <= minx and 0.0 <= miny and maxx <= 10_000.0 and maxy <= 10_000.0  # the 10 x 10 km map
    assert paper.obstacles
    for p in (paper.start, paper.end):
        assert not paper.target.contains(Point(p))  # start and end outside the zone
    assert paper.auv_speed_mps == pytest.approx(5.0 * KNOT)
    assert paper.auv_depth_m == 100.0 and paper.beacon_depth_m - paper.auv_depth_m == 100.0
    assert paper.swath_each_side_m == 75.0 and paper.eta == 0.9
    params = paper.filter_params()
    assert params.step_s == 1.0
    assert params.sigma_d == pytest.approx(0.1)  # sigma_v = 0.1 m/s over a 1 s step
    assert params.sigma_omega == pytest.approx(math.radians(0.5))  # sigma_theta = 0.5 deg a step
    u = paper.usbl
    assert (u.sound_speed, u.rel_sound_speed_error, u.timing_error_s, u.rel_phase_error,
            u.random_to_constant) == (1500.0, 0.001, 5e-4, 0.01, 1.0)


def test_paper_target_is_concave_with_an_obstacle_across_its_edge(paper: Scenario) -> None:
    assert paper.target.convex_hull.area > paper.target.area * 1.02
    assert any(o.intersects(paper.target) and not paper.target.contains(o) for o in paper.obstacles)
    assert any(paper.target.contains(o) for o in paper.obstacles)


def test_paper_plan_never_enters_a_buffered_obstacle(paper: Scenario, paper_plans: dict[float, Plan]) -> None:
    for plan in paper_plans.values():
        _assert_clear([(w.x, w.y) for w in plan.auv_route], paper.obstacles, paper.obstacle_margin_m)


def test_paper_swaths_cover_the_free_target(paper: Scenario, paper_plans: dict[float, Plan]) -> None:
    plan = paper_plans[500.0]
    legs = [((a.x, a.y), (b.x, b.y)) for a, b in plan.swept_legs()]
    area = free_area(paper.target, paper.obstacles, paper.obstacle_margin_m)
    assert _swept_share(legs, paper.swath_each_side_m, area) >= 0.995
    # cells: the seamount and the bay split the sweep, the keep-outs get contour passes
    coverage = plan_lanes(paper.target, paper.obstacles, paper.lane_spacing_m, paper.obstacle_margin_m,
                          paper.start, paper.end)
    assert len(coverage.cells) >= 4


def test_paper_beacon_count_falls_as_d_max_grows(paper: Scenario, paper_plans: dict[float, Plan]) -> None:
    """Algorithm 1 alone (no coverage target): the count falls with the range. With the default
    coverage target it follows the coverage instead (``test_coverage_model``), never calibrating
    later than Algorithm 1 would."""
    alone = dataclasses.replace(paper, coverage_target=0.0)
    plans = {d: make_plan(alone, seed=7, d_max=d) for d in D_MAX_M[:2]}
    counts = [len(plans[d].beacons) for d in D_MAX_M[:2]]
    assert counts[0] > counts[1] > 0, counts
    for d, plan in [*plans.items(), *paper_plans.items()]:
        assert max(plan.predicted_radius_m) <= plan.eta * d + 1e-9
        assert plan.calibration_threshold_m <= plan.eta * d + 1e-9


def test_paper_beacons_are_dropped_before_their_deadlines(paper_plans: dict[float, Plan]) -> None:
    for plan in paper_plans.values():
        for b in plan.beacons:
            assert b.usv_arrival_s <= b.deadline_s + 1e-9
            assert b.deadline_s < plan.auv_start_delay_s + b.planned_time_s


def test_every_beacon_is_down_before_the_auv_first_comes_within_its_reach(paper: Scenario,
                                                                         paper_plans: dict[float, Plan]) -> None:
    """A pass within reach before the drop would hear nothing: the deadline is the first pass's, less
    the margin, found here by brute force along the nominal path (in the AUV's clock)."""
    for d, plan in paper_plans.items():
        path = sample_path(np.array([(w.x, w.y) for w in plan.auv_route]), paper.auv_speed_mps, paper.filter_step_s)
        reach = math.sqrt(d**2 - (paper.beacon_depth_m - paper.auv_depth_m) ** 2)
        early = 0
        for b in plan.beacons:
            first = path.time[np.flatnonzero(np.hypot(*(path.xy - (b.x, b.y)).T) <= reach)[0]]
            assert b.deadline_s - plan.auv_start_delay_s == pytest.approx(first - paper.deadline_margin_s, abs=1e-6)
            assert b.usv_arrival_s - plan.auv_start_delay_s <= first - paper.deadline_margin_s + 1e-9
            early += first < b.planned_time_s - 600.0
        assert early >= len(plan.beacons) // 2, (d, early)  # most are in reach well before their fix


def test_drops_on_the_track_try_no_other_draw(paper: Scenario, monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``irregular=False`` every draw is the same walk: the coverage search tries each threshold
    once, where the randomised plan walks its last threshold again in other draws."""
    def walked(**kwargs: Any) -> list[float]:
        thresholds: list[float] = []
        real = planner.place_calibration_points

        def recording(*args: Any, **kw: Any) -> Any:
            thresholds.append(kw["max_error"])
            return real(*args, **kw)

        with monkeypatch.context() as m:
            m.setattr(planner, "place_calibration_points", recording)
            make_plan(paper, d_max=500.0, **kwargs)
        return thresholds

    on_track = walked(irregular=False)
    assert len(on_track) == len(set(on_track))
    randomised = walked()
    assert len(randomised) - len(set(randomised)) >= planner.OTHER_DRAWS // 2


def test_same_seed_same_plan_and_another_seed_moves_the_beacons(paper: Scenario) -> None:
    a = make_plan(paper, seed=11, d_max=300.0)
    assert make_plan(load_scenario("paper"), seed=11, d_max=300.0).to_json() == a.to_json()
    b = make_plan(paper, seed=12, d_max=300.0)
    assert [(p.x, p.y) for p in a.beacons] != [(p.x, p.y) for p in b.beacons]


def test_irregular_drop_points_stay_reachable(paper: Scenario) -> None:
    """Never later than the threshold point, never farther across than the range margin allows."""
    coverage = plan_lanes(paper.target, paper.obstacles, paper.lane_spacing_m, paper.obstacle_margin_m,
                          paper.start, paper.end)
    route = auv_route(paper, coverage)
    path = sample_path(np.array([(x, y) for x, y, _ in route]), paper.auv_speed_mps, paper.filter_step_s)
    dz = paper.beacon_depth_m - paper.auv_depth_m
    blocked = keep_out(paper.obstacles, paper.obstacle_margin_m)
    d_max = 300.0
    regular = place_calibration_points(path, paper.filter_params(), paper.initial_covariance(), d_max,
                                       paper.eta, dz)
    walk = place_calibration_points(path, paper.filter_params(), paper.initial_covariance(), d_max,
                                    paper.eta, dz, rng=np.random.default_rng(3),
                                    allowed=lambda x, y: not blocked.contains(Point(x, y)))
    assert walk.points and all(p.lateral_offset_m == 0.0 for p in regular.points)
    reach = math.sqrt(d_max**2 - dz**2)
    offsets = []
    for p in walk.points:
        assert p.step <= p.threshold_step
        assert abs(p.lateral_offset_m) + p.predicted_radius_m <= reach + 1e-9
        assert not blocked.contains(Point(p.x, p.y))
        # the drop point is the stated offset from the track at its step
        assert math.dist((p.x, p.y), tuple(path.xy[p.step])) == pytest.approx(abs(p.lateral_offset_m))
        offsets.append(abs(p.lateral_offset_m))
    assert max(offsets) > 10.0  # they do move off the track
    assert max(walk.radius) <= paper.eta * d_max + 1e-9
    # moving fixes earlier never makes fewer of them
    assert len(walk.points) >= len(regular.points)


# --------------------------------------------------------------------------
# generated scenarios


@st.composite
def _areas(draw: st.DrawFn) -> tuple[Polygon, tuple[Polygon, ...], float]:
    """A star-shaped (often concave) target and up to two obstacles, some across its edge."""
    n = draw(st.integers(5, 9))
    angles = sorted(draw(st.lists(st.floats(0.0, 2.0 * math.pi), min_size=n, max_size=n, unique=True)))
    radii = draw(st.lists(st.floats(400.0, 1200.0), min_size=n, max_size=n))
    target = Polygon([(3000.0 + r * math.cos(a), 3000.0 + r * math.sin(a)) for a, r in zip(angles, radii,
                                                                                         strict=True)])
    obstacles = []
    for _ in range(draw(st.integers(0, 2))):
        cx, cy = draw(st.floats(2000.0, 4000.0)), draw(st.floats(2000.0, 4000.0))
        obstacles.append(Point(cx, cy).buffer(draw(st.floats(30.0, 150.0)), quad_segs=2))
    return target, tuple(obstacles), draw(st.sampled_from([0.0, 20.0, 50.0]))


def _generated(target: Polygon, obstacles: tuple[Polygon, ...], margin: float) -> Scenario:
    data = copy.deepcopy(_paper_dict())
    data["area"] = {"target": [list(p) for p in target.exterior.coords[:-1]],
                    "obstacles": [[list(p) for p in o.exterior.coords[:-1]] for o in obstacles]}
    data["auv"].update(start=[0.0, 0.0], end=[0.0, 500.0])
    data["usv"]["start"] = [0.0, 250.0]
    data["planner"]["obstacle_margin_m"] = margin
    return parse_scenario(data, "generated")


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(_areas())
def test_generated_plans_stay_clear_and_cover(area: tuple[Polygon, tuple[Polygon, ...], float]) -> None:
    target, obstacles, margin = area
    assume(target.is_valid)
    assume(not (obstacles and unary_union(obstacles).intersects(Point(0.0, 0.0).buffer(600.0))))
    sc = _generated(target, obstacles, margin)
    free = free_area(sc.target, sc.obstacles, margin)
    assume(free.area >= 0.2 * sc.target.area)
    coverage = plan_lanes(sc.target, sc.obstacles, sc.lane_spacing_m, margin, sc.start, sc.end)
    route = auv_route(sc, coverage)
    _assert_clear([(x, y) for x, y, _ in route], sc.obstacles, margin)
    legs = [(lane.start, lane.end) for lane in coverage.lanes]
    assert _swept_share(legs, sc.swath_each_side_m, free) >= 0.995, (sc.target.wkt, [o.wkt for o in sc.obstacles])


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(0.0, 180.0), st.integers(0, 2**31))
def test_generated_sweep_directions_cover_the_paper_target(direction_deg: float, seed: int) -> None:
    sc = load_scenario("paper")
    plan = make_plan(sc, seed=seed, d_max=1000.0, direction_deg=direction_deg)
    _assert_clear([(w.x, w.y) for w in plan.auv_route], sc.obstacles, sc.obstacle_margin_m)
    legs = [((a.x, a.y), (b.x, b.y)) for a, b in plan.swept_legs()]
    assert _swept_share(legs, sc.swath_each_side_m, free_area(sc.target, sc.obstacles,
                                                              sc.obstacle_margin_m)) >= 0.995
    for b in plan.beacons:
        assert b.usv_arrival_s <= b.deadline_s + 1e-9


# --------------------------------------------------------------------------
# GeoJSON input


def _paper_as_geojson(sc: Scenario) -> dict[str, Any]:
    def ring(poly: Polygon) -> list[list[float]]:
        return [[lon, lat] for lat, lon in (sc.frame.to_geo(x, y) for x, y in poly.exterior.coords)]

    def point(p: tuple[float, float]) -> list[float]:
        lat, lon = sc.frame.to_geo(*p)
        return [lon, lat]

    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "target", "name": "zone"},
         "geometry": {"type": "Polygon", "coordinates": [ring(sc.target)]}},
        *({"type": "Feature", "properties": {"role": "obstacle"},
           "geometry": {"type": "Polygon", "coordinates": [ring(o)]}} for o in sc.obstacles),
        {"type": "Feature", "properties": {"role": "auv_start"},
         "geometry": {"type": "Point", "coordinates": point(sc.start)}},
    ]}


def test_geojson_scenario_file_equals_the_metric_one(paper: Scenario, tmp_path: Path) -> None:
    (tmp_path / "zone.geojson").write_text(json.dumps(_paper_as_geojson(paper)))
    text = PAPER_TEXT.replace("start = [1200.0, 1800.0]\n", "")
    head, rest = text.split("[area]", 1)
    rest = rest[rest.index("[auv]"):]
    (tmp_path / "paper_geo.toml").write_text(f'{head}[area]\ngeojson = "zone.geojson"\n\n{rest}')
    geo = load_scenario(tmp_path / "paper_geo.toml")
    assert geo.start == pytest.approx(paper.start, abs=1e-3)
    assert geo.target.symmetric_difference(paper.target).area < 1.0
    assert len(geo.obstacles) == len(paper.obstacles)
    a, b = make_plan(geo, seed=1), make_plan(paper, seed=1)
    assert len(a.beacons) == len(b.beacons)
    assert a.path_length_m == pytest.approx(b.path_length_m, rel=1e-6)


def _geo_error(sc: Scenario, doc: Any, **auv: Any) -> str:
    data = _paper_dict()
    del data["area"]["target"], data["area"]["obstacles"]
    data["area"]["geojson"] = doc
    data["auv"].update(auv)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "bad.toml")
    return str(info.value)


def test_geojson_errors_name_the_feature(paper: Scenario) -> None:
    good = _paper_as_geojson(paper)
    no_role = copy.deepcopy(good)
    del no_role["features"][1]["properties"]["role"]
    assert "'area.geojson'" in _geo_error(paper, no_role) and "feature 1" in _geo_error(paper, no_role)
    two_targets = copy.deepcopy(good)
    two_targets["features"].append(copy.deepcopy(good["features"][0]))
    assert "exactly one" in _geo_error(paper, two_targets)
    swapped = copy.deepcopy(good)
    swapped["features"][0]["geometry"]["coordinates"][0][2] = [36.0, 120.5]  # [lat, lon] by mistake
    message = _geo_error(paper, swapped)
    assert "feature 0 ('zone')" in message and "[lon, lat]" in message
    holes = copy.deepcopy(good)
    ring = holes["features"][0]["geometry"]["coordinates"][0]
    holes["features"][0]["geometry"]["coordinates"].append(ring)
    assert "holes" in _geo_error(paper, holes)
    # the start given twice
    assert "'auv.start'" in _geo_error(paper, good, start=[1.0, 2.0])
    assert "FeatureCollection" in _geo_error(paper, {"type": "Feature"})


def test_geojson_and_metric_geometry_together_is_an_error() -> None:
    data = _paper_dict()
    data["area"]["geojson"] = "zone.geojson"
    with pytest.raises(ScenarioError, match=r"'area\.geojson'.*one way"):
        parse_scenario(data, "bad.toml")


def test_a_coverage_error_cap_calibrates_sooner(paper: Scenario, paper_plans: dict[float, Plan]) -> None:
    data = _paper_dict()
    data["planner"]["max_error_m"] = 150.0
    capped = parse_scenario(data, "capped")
    assert capped.max_error_m == 150.0 and paper.max_error_m is None
    for d in (300.0, 1000.0):
        plan = make_plan(capped, seed=7, d_max=d)
        assert plan.calibration_threshold_m == 150.0
        assert max(plan.predicted_radius_m) <= 150.0 + 1e-9
        assert len(plan.beacons) > len(paper_plans[d].beacons)
    # without a cap: Algorithm 1's eta * d_max, or lower where the coverage target (default 0.98) asks
    default = paper_plans[300.0]
    assert default.calibration_threshold_m <= 0.9 * 300.0 + 1e-9
    if default.calibration_threshold_m < 0.9 * 300.0 - 1e-9:
        assert {b.placed_by for b in default.beacons} == {"coverage"}
    assert {b.placed_by for b in make_plan(capped, seed=7, d_max=300.0).beacons} <= {"max_error", "coverage"}
    data["planner"]["max_error_m"] = -5.0
    with pytest.raises(ScenarioError, match=r"'planner\.max_error_m'"):
        parse_scenario(data, "bad.toml")
