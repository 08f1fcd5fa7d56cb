"""The offline planner: scenario, lanes, transits, beacons, USV route, plan JSON, MAVLink missions."""

from __future__ import annotations

import copy
import itertools
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Polygon, box
from shapely.ops import unary_union

from gateway.planning.lanes import plan_lanes
from gateway.planning.missions import auv_mission, usv_mission
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from gateway.planning.transit import TransitError, Transits, shortest_path
from protocols.mavlink_codec import mavlink


def _quick_dict() -> dict[str, Any]:
    text = (resources.files("gateway.planning") / "scenarios" / "quick.toml").read_text()
    return tomllib.loads(text)


QUICK = _quick_dict()


def _scenario(**changes: dict[str, Any]) -> Scenario:
    """The quick scenario with some tables' keys changed (a deep copy; QUICK is never modified)."""
    data = copy.deepcopy(QUICK)
    for table, values in changes.items():
        data.setdefault(table, {}).update(values)
    return parse_scenario(data, "test scenario")


def _square(cx: float, cy: float, half: float) -> list[list[float]]:
    return [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]]


def _length(points: list[tuple[float, float]]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


# --------------------------------------------------------------------------
# scenario


def test_quick_scenario_loads_and_matches_its_file() -> None:
    sc = load_scenario("quick")
    assert sc.name == "quick"
    assert (sc.frame.lat0, sc.frame.lon0) == (43.2, 5.3)
    assert sc.target.area == pytest.approx(800.0 * 600.0)
    assert sc.obstacles == ()
    assert sc.auv_speed_mps == pytest.approx(5.0 * 1852.0 / 3600.0)
    assert sc.lane_spacing_m == pytest.approx(120.0)
    assert sc.beacon_depth_m == 60.0
    assert sc.start == (0.0, 0.0) and sc.end == (0.0, 60.0) and sc.usv_start == (0.0, 100.0)
    assert parse_scenario(_quick_dict(), "copy") == sc


def test_unknown_shipped_scenario_names_the_shipped_ones() -> None:
    with pytest.raises(ScenarioError, match="quick"):
        load_scenario("no-such-scenario")


def _error(data: dict[str, Any]) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "bad.toml")
    message = str(info.value)
    assert message.startswith("bad.toml")
    return message


def test_error_negative_auv_speed() -> None:
    data = copy.deepcopy(QUICK)
    data["auv"]["speed_kn"] = -1.0
    assert "'auv.speed_kn'" in _error(data)


def test_error_zero_auv_speed() -> None:
    data = copy.deepcopy(QUICK)
    data["auv"]["speed_kn"] = 0
    assert "'auv.speed_kn'" in _error(data)


def test_error_missing_target() -> None:
    data = copy.deepcopy(QUICK)
    del data["area"]["target"]
    assert "'area.target'" in _error(data)


def test_error_self_intersecting_target() -> None:
    data = copy.deepcopy(QUICK)
    data["area"]["target"] = [[200.0, 150.0], [1000.0, 750.0], [1000.0, 150.0], [200.0, 750.0]]  # bow tie
    message = _error(data)
    assert "'area.target'" in message and "self-intersecting" in message


def test_error_self_intersecting_obstacle() -> None:
    data = copy.deepcopy(QUICK)
    data["area"]["obstacles"] = [_square(500, 400, 50), [[0, 0], [10, 10], [10, 0], [0, 10]]]
    assert "'area.obstacles[1]'" in _error(data)


def test_error_unknown_key() -> None:
    data = copy.deepcopy(QUICK)
    data["auv"]["colour"] = "yellow"
    assert "auv.colour" in _error(data)
    data = copy.deepcopy(QUICK)
    data["surprise"] = 1
    assert "surprise" in _error(data)


def test_error_water_shallower_than_auv_depth() -> None:
    data = copy.deepcopy(QUICK)
    data["environment"]["water_depth_m"] = 20.0  # the AUV runs at 30 m
    message = _error(data)
    assert "'environment.water_depth_m'" in message and "auv.depth_m" in message


@pytest.mark.parametrize(
    ("table", "key", "value", "field"),
    [
        ("auv", "depth_m", "deep", "auv.depth_m"),
        ("auv", "depth_m", True, "auv.depth_m"),
        ("auv", "start", [0.0], "auv.start"),
        ("usbl", "d_max_m", 0.0, "usbl.d_max_m"),
        ("usbl", "eta", 1.5, "usbl.eta"),
        ("sonar", "lane_overlap", 0.95, "sonar.lane_overlap"),
        ("sensors", "dvl_rate_hz", 0.0, "sensors.dvl_rate_hz"),
        ("origin", "lat", 95.0, "origin.lat"),
        ("usv", "speed_kn", -3.0, "usv.speed_kn"),
    ],
)
def test_error_names_the_field(table: str, key: str, value: Any, field: str) -> None:
    data = copy.deepcopy(QUICK)
    data[table][key] = value
    assert f"'{field}'" in _error(data)


def test_error_missing_table_and_start_inside_an_obstacle() -> None:
    data = copy.deepcopy(QUICK)
    del data["usbl"]
    assert "'usbl'" in _error(data)
    data = copy.deepcopy(QUICK)
    data["area"]["obstacles"] = [_square(0.0, 0.0, 20.0)]
    assert "'auv.start'" in _error(data)


# --------------------------------------------------------------------------
# lanes


def _lanes(sc: Scenario) -> list[Any]:
    return plan_lanes(sc.target, sc.obstacles, sc.lane_spacing_m, sc.obstacle_margin_m, sc.start, sc.end).lanes


def _swath_coverage(sc: Scenario, lanes: list[Any], area: Any) -> float:
    strips = unary_union([LineString([lane.start, lane.end]).buffer(sc.swath_each_side_m, cap_style="flat")
                          for lane in lanes])
    return float(strips.intersection(area).area / area.area)


def test_quick_lanes_cover_the_target() -> None:
    sc = load_scenario("quick")
    lanes = _lanes(sc)
    assert lanes
    assert _swath_coverage(sc, lanes, sc.target) >= 0.995
    for lane in lanes:  # inside the target: its edges are parallel to the lanes
        assert sc.target.buffer(1e-6).contains(LineString([lane.start, lane.end]))
    # spacing: parallel lanes no farther apart than the swath allows
    assert len(lanes) >= math.ceil(600.0 / sc.lane_spacing_m)


@pytest.mark.parametrize("overlap", [0.0, 0.2, 0.5])
def test_lanes_cover_a_rotated_target(overlap: float) -> None:
    target = [[200.0, 150.0], [800.0, 500.0], [600.0, 900.0], [0.0, 550.0]]  # a tilted quadrilateral
    sc = _scenario(area={"target": target}, sonar={"lane_overlap": overlap})
    assert _swath_coverage(sc, _lanes(sc), sc.target) >= 0.995


obstacle_st = st.tuples(st.floats(350.0, 850.0), st.floats(300.0, 600.0), st.floats(15.0, 100.0))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obstacle_st, st.sampled_from([0.0, 10.0, 50.0]))
def test_lanes_never_enter_an_obstacle(obstacle: tuple[float, float, float], margin: float) -> None:
    cx, cy, half = obstacle
    sc = _scenario(area={"obstacles": [_square(cx, cy, half)]}, planner={"obstacle_margin_m": margin})
    (obs,) = sc.obstacles
    assert sc.target.contains(obs)
    lanes = _lanes(sc)
    assert lanes
    for lane in lanes:
        seg = LineString([lane.start, lane.end])
        assert not seg.relate_pattern(obs, "T********"), (lane, obs)  # no interior point in the obstacle
        # and they keep the margin (less the chord sag of shapely's round buffer)
        assert seg.distance(obs) >= margin - 0.1
    # lanes on both sides of the obstacle: it splits lanes instead of removing them
    assert len(lanes) >= math.ceil(600.0 / sc.lane_spacing_m)


# --------------------------------------------------------------------------
# transits

OBSTACLE = box(-100.0, -100.0, 100.0, 100.0)


def _check_transit(path: list[tuple[float, float]], start: tuple[float, float], goal: tuple[float, float],
                   obstacles: tuple[Polygon, ...], margin: float) -> None:
    assert path[0] == start and path[-1] == goal
    line = LineString(path)
    for o in obstacles:
        assert line.intersection(o.buffer(margin)).length < 1e-6
        assert line.distance(o) >= margin - 0.1


def test_transit_straight_when_visible() -> None:
    assert shortest_path((-500.0, 300.0), (500.0, 300.0), (OBSTACLE,), 50.0) == [(-500.0, 300.0),
                                                                                   (500.0, 300.0)]
    assert shortest_path((0.0, 0.0), (5.0, 5.0), (), 50.0) == [(0.0, 0.0), (5.0, 5.0)]


@pytest.mark.parametrize(
    "margin",
    [
        0.0,
        10.0,
        50.0,
        100.0,
    ],
)
def test_transit_avoids_a_buffered_obstacle_and_is_no_longer_than_going_round(margin: float) -> None:
    start, goal = (-500.0, 0.0), (500.0, 0.0)
    path = shortest_path(start, goal, (OBSTACLE,), margin)
    _check_transit(path, start, goal, (OBSTACLE,), margin)
    # a hand-made detour over the top, clear of the buffered obstacle
    c = 100.0 + margin + 10.0
    around = [start, (-c, c), (c, c), goal]
    assert LineString(around).intersection(OBSTACLE.buffer(margin)).length == 0.0
    assert math.dist(start, goal) < _length(path) <= _length(around) + 1e-6


def test_transit_between_two_obstacles_with_the_default_margin() -> None:
    obstacles = (box(-100.0, -300.0, 100.0, -20.0), box(-100.0, 20.0, 100.0, 300.0))
    start, goal = (-500.0, 0.0), (500.0, 0.0)
    path = shortest_path(start, goal, obstacles, 50.0)  # the 40 m gap is closed by the margin
    _check_transit(path, start, goal, obstacles, 50.0)
    assert _length(path) <= _length([start, (-160.0, 360.0), (160.0, 360.0), goal]) + 1e-6


def test_transit_through_a_gap_wider_than_the_margin() -> None:
    obstacles = (box(-100.0, -300.0, 100.0, -30.0), box(-100.0, 30.0, 100.0, 300.0))
    start, goal = (-500.0, 0.0), (500.0, 0.0)
    path = shortest_path(start, goal, obstacles, 10.0)
    assert path == [start, goal]  # the 60 m gap leaves 40 m with a 10 m margin


def test_transit_into_a_channel_narrower_than_the_coarse_ring() -> None:
    """A lane end in a 6.8 m channel between two keep-outs (a generated case of the concave property
    test): the coarse ring's corners there lie inside the other keep-out, so nothing in the channel
    saw a node and the route failed; the finer ring finds the way, and the distance matrix agrees."""
    obstacles = (box(4923.378, 4980.99, 5076.622, 5020.99), box(5183.407, 4906.282, 5391.564, 5095.698))
    start, goal = (5076.621580677771, 5081.134488693504), (5126.767425922411, 5009.144672118782)
    path = shortest_path(start, goal, obstacles, 50.0)
    _check_transit(path, start, goal, obstacles, 50.0)
    transits = Transits(obstacles, 50.0)
    assert transits.distances([start, goal])[0, 1] == pytest.approx(_length(path), rel=1e-9)
    # a goal walled in (four walls 20 m apart at the corners, closed by the margin) stays refused
    walls = (box(-300.0, 200.0, 290.0, 240.0), box(310.0, -300.0, 350.0, 290.0),
             box(-290.0, -340.0, 300.0, -300.0), box(-340.0, -290.0, -300.0, 200.0))
    with pytest.raises(TransitError, match="no obstacle-free transit"):
        shortest_path((600.0, 600.0), (0.0, 0.0), walls, 50.0)


def test_transit_refuses_a_start_inside_the_margin() -> None:
    with pytest.raises(TransitError, match="start"):
        shortest_path((0.0, 120.0), (500.0, 500.0), (OBSTACLE,), 50.0)
    with pytest.raises(TransitError, match="goal"):
        shortest_path((500.0, 500.0), (0.0, 0.0), (OBSTACLE,), 10.0)


# --------------------------------------------------------------------------
# the whole plan


@pytest.fixture(scope="module")
def quick_plan() -> Plan:
    return make_plan(load_scenario("quick"), seed=3)


@pytest.fixture(scope="module")
def beacon_plan() -> Plan:
    """A plan with several beacons and a USV that starts far away (so the AUV must wait)."""
    sc = _scenario(usv={"start": [-2500.0, -2500.0]})
    plan = make_plan(sc, seed=5, d_max=40.0)
    assert len(plan.beacons) >= 3
    assert plan.auv_start_delay_s > 0.0
    return plan


@pytest.mark.parametrize("bias_deg", [3.0, 10.0, 15.0])
def test_beacon_count_does_not_grow_with_d_max(bias_deg: float) -> None:
    sc = _scenario(sensors={"compass_bias_sigma_deg": bias_deg})
    counts = [len(make_plan(sc, seed=0, d_max=d).beacons) for d in (60.0, 100.0, 200.0, 400.0)]
    assert counts[0] > 0
    assert all(a >= b for a, b in itertools.pairwise(counts)), counts
    # more bias never means fewer beacons at the same range
    assert len(make_plan(sc, seed=0, d_max=60.0).beacons) >= len(make_plan(
        _scenario(), seed=0, d_max=60.0).beacons)


def test_no_beacons_when_asked() -> None:
    plan = make_plan(load_scenario("quick"), seed=0, d_max=40.0, use_beacons=False)
    assert plan.beacons == ()
    assert all(w.release_beacon is None for w in plan.usv_route)
    assert plan.predicted_radius_m == plan.predicted_radius_no_fix_m


def test_the_cyclic_collector_pauses_while_planning_and_is_restored_after() -> None:
    """Paused during the plan (the progress lines see it), as it was after, a failed plan too."""
    import gc

    seen: list[bool] = []
    assert gc.isenabled()
    make_plan(load_scenario("quick"), d_max=40.0, progress=lambda line: seen.append(gc.isenabled()))
    assert seen and not any(seen) and gc.isenabled()
    with pytest.raises(ValueError):
        make_plan(load_scenario("quick"), d_max=-1.0)
    assert gc.isenabled()
    gc.disable()
    try:
        make_plan(load_scenario("quick"), d_max=40.0, use_beacons=False)
        assert not gc.isenabled()  # a caller's choice stays
    finally:
        gc.enable()


def test_beacons_bound_the_predicted_error(beacon_plan: Plan) -> None:
    v_max = beacon_plan.eta * beacon_plan.d_max_m
    assert max(beacon_plan.predicted_radius_m) <= v_max + 1e-9
    assert max(beacon_plan.predicted_radius_no_fix_m) > v_max


@pytest.mark.parametrize("seed", [0, 1, 42])
def test_same_seed_gives_identical_plan_json(seed: int) -> None:
    sc = load_scenario("quick")
    assert make_plan(sc, seed=seed, d_max=50.0).to_json() == make_plan(sc, seed=seed, d_max=50.0).to_json()
    # and a scenario parsed afresh gives the same plan too
    assert make_plan(parse_scenario(_quick_dict(), "again"), seed=seed, d_max=50.0).to_json() == \
        make_plan(sc, seed=seed, d_max=50.0).to_json()


@pytest.mark.parametrize("which", ["quick_plan", "beacon_plan"])
def test_plan_json_round_trip_is_lossless(which: str, request: pytest.FixtureRequest, tmp_path: Path) -> None:
    plan: Plan = request.getfixturevalue(which)
    path = tmp_path / "plan.json"
    plan.write(path)
    back = Plan.read(path)
    assert back == plan
    assert back.to_json() == plan.to_json()
    assert back.duration_s == plan.duration_s


def test_every_beacon_is_dropped_before_its_deadline(beacon_plan: Plan, quick_plan: Plan) -> None:
    margin = _scenario().deadline_margin_s
    for plan in (beacon_plan, quick_plan):
        assert plan.beacons
        for b in plan.beacons:
            assert b.usv_arrival_s <= b.deadline_s
            # deadline: the AUV's planned arrival less the margin, on the USV's clock
            assert b.deadline_s <= plan.auv_start_delay_s + b.planned_time_s - margin + 1e-9
        # the USV releases each beacon once, at the beacon's position
        releases = [w for w in plan.usv_route if w.release_beacon is not None]
        assert sorted(w.release_beacon for w in releases) == [b.beacon_id for b in plan.beacons]
        for b in plan.beacons:
            (w,) = [w for w in releases if w.release_beacon == b.beacon_id]
            assert (w.x, w.y) == pytest.approx((b.x, b.y))
            assert (w.lat, w.lon) == pytest.approx((b.lat, b.lon))


def test_usv_route_timing_is_consistent(beacon_plan: Plan) -> None:
    """Arrival times are the route's length to each drop at the USV's speed."""
    pts = [(w.x, w.y) for w in beacon_plan.usv_route]
    for b in beacon_plan.beacons:
        idx = next(i for i, w in enumerate(beacon_plan.usv_route) if w.release_beacon == b.beacon_id)
        assert _length(pts[:idx + 1]) / beacon_plan.usv_speed_mps == pytest.approx(b.usv_arrival_s)


def test_route_starts_and_ends_where_the_scenario_says(quick_plan: Plan) -> None:
    sc = load_scenario("quick")
    assert (quick_plan.auv_route[0].x, quick_plan.auv_route[0].y) == sc.start
    assert (quick_plan.auv_route[-1].x, quick_plan.auv_route[-1].y) == sc.end
    kinds = [w.kind for w in quick_plan.auv_route]
    assert kinds.count("lane_start") == kinds.count("lane_end") == len(_lanes(sc))
    assert [k for k, _ in quick_plan.route_runs()] == ["transit"] + ["lane", "transit"] * len(_lanes(sc))


def test_plan_with_an_obstacle_in_the_target_never_drives_through_it() -> None:
    sc = _scenario(area={"obstacles": [_square(550.0, 450.0, 60.0)]})
    plan = make_plan(sc, seed=0)
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    (obs,) = sc.obstacles
    assert route.intersection(obs).length < 1e-6
    assert route.distance(obs) >= sc.obstacle_margin_m - 0.1


def test_plan_with_an_obstacle_and_a_small_margin() -> None:
    sc = _scenario(area={"obstacles": [_square(700.0, 300.0, 25.0)]}, planner={"obstacle_margin_m": 10.0})
    plan = make_plan(sc, seed=0)
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    assert route.distance(sc.obstacles[0]) >= 10.0 - 0.1


def test_plan_with_an_obstacle_and_a_small_margin_elsewhere() -> None:
    """Where the lane ends do not land on a rounded corner, the plan avoids the obstacle."""
    sc = _scenario(area={"obstacles": [_square(400.0, 450.0, 100.0)]}, planner={"obstacle_margin_m": 10.0})
    plan = make_plan(sc, seed=0)
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    (obs,) = sc.obstacles
    assert route.intersection(obs).length < 1e-6
    assert route.distance(obs) >= 10.0 - 0.1
    free = sc.target.difference(obs.buffer(10.0))
    lanes = plan.swept_legs()
    strips = unary_union([LineString([(a.x, a.y), (b.x, b.y)]).buffer(sc.swath_each_side_m, cap_style="flat")
                          for a, b in lanes])
    assert strips.intersection(free).area / free.area >= 0.98


# --------------------------------------------------------------------------
# MAVLink missions


def test_auv_mission_items(beacon_plan: Plan) -> None:
    items = auv_mission(beacon_plan)
    assert len(items) == len(beacon_plan.auv_route)
    assert [it.seq for it in items] == list(range(len(items)))
    home = items[0]
    start = beacon_plan.auv_route[0]
    assert home.command == mavlink.MAV_CMD_NAV_WAYPOINT
    assert home.frame == mavlink.MAV_FRAME_GLOBAL
    assert (home.x, home.y) == (round(start.lat * 1e7), round(start.lon * 1e7))
    for item, w in zip(items[1:], beacon_plan.auv_route[1:], strict=True):
        assert item.command == mavlink.MAV_CMD_NAV_WAYPOINT
        assert item.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        assert item.z == -beacon_plan.auv_depth_m
        assert item.z < 0.0
        assert (item.x, item.y) == (round(w.lat * 1e7), round(w.lon * 1e7))
        assert item.autocontinue == 1 and item.current == 0


def test_usv_mission_releases_each_beacon_after_its_drop_waypoint(beacon_plan: Plan) -> None:
    items = usv_mission(beacon_plan)
    assert [it.seq for it in items] == list(range(len(items)))
    assert items[0].frame == mavlink.MAV_FRAME_GLOBAL  # home
    grippers = [i for i, it in enumerate(items) if it.command == mavlink.MAV_CMD_DO_GRIPPER]
    assert len(grippers) == len(beacon_plan.beacons)
    assert sorted(items[i].param1 for i in grippers) == [float(b.beacon_id) for b in beacon_plan.beacons]
    by_id = {b.beacon_id: b for b in beacon_plan.beacons}
    for i in grippers:
        item = items[i]
        assert item.param2 == 0.0
        b = by_id[int(item.param1)]
        drop = items[i - 1]
        assert drop.command == mavlink.MAV_CMD_NAV_WAYPOINT
        assert drop.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        assert (drop.x, drop.y) == (round(b.lat * 1e7), round(b.lon * 1e7))
    navs = [it for it in items[1:] if it.command == mavlink.MAV_CMD_NAV_WAYPOINT]
    assert len(navs) == len(beacon_plan.usv_route) - 1
    assert all(it.z == 0.0 for it in navs)  # on the surface


def test_error_usbl_without_random_error() -> None:
    data = copy.deepcopy(QUICK)
    data["usbl"]["random_to_constant"] = 0.0
    assert "'usbl.random_to_constant'" in _error(data)


def test_the_planner_reports_each_stage_and_trial_of_its_search(tmp_path: Path) -> None:
    """``progress`` hears the lanes, then one line per trial of the coverage target's search (the
    search's own, the other draws', the routed answer last), the routed line the plan's beacons; the
    command line prints them to stderr with ``--progress`` (or on a terminal), and without it, to a
    pipe, nothing but its summary on stdout (a failed plan says one line)."""
    import re
    import subprocess
    import sys

    lines: list[str] = []
    plan = make_plan(load_scenario("quick"), progress=lines.append)
    assert re.fullmatch(r"\d+ lanes at -?[\d.]+ deg, [\d.]+ km of route, \d+ filter steps", lines[0])
    trial = re.compile(r"threshold ([\d.]+) m(, draw \d+)?(, routed)?: (\d+) beacons, predicted ([\d.]+) of the "
                       r"planned coverage \(target 0.98\)")
    matches = [trial.fullmatch(line) for line in lines[1:]]
    assert all(matches) and len(matches) >= 2
    assert [m.group(3) is not None for m in matches if m] == [False] * (len(matches) - 1) + [True]
    last = matches[-1]
    assert last is not None and int(last.group(4)) == len(plan.beacons)
    assert float(last.group(5)) == pytest.approx(plan.predicted_covered_fraction / plan.predicted_planned_fraction,
                                                 abs=1e-4)
    out = subprocess.run([sys.executable, "-m", "gateway.cli", "plan", "quick", "--progress", "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stderr.splitlines() == [f"planning: {line}" for line in lines]
    quiet = subprocess.run([sys.executable, "-m", "gateway.cli", "plan", "quick", "--out", str(tmp_path)],
                           capture_output=True, text=True)
    assert quiet.returncode == 0 and quiet.stderr == "" and quiet.stdout.startswith("quick: ")
