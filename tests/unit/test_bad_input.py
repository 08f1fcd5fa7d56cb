"""Bad scenario geometry, bad plan files and inputs past the planner's bounds: each a named error.

Issue 14 item 3 (an obstacle that leaves no free area, GeoJSON positions
given as [lat, lon] or far from the target, degenerate polygons), issue 15's
plan file checks (``Plan.read``: every field, as the scenario reader checks
a scenario) and its bounds (no search of the planner runs unbounded:
``gateway.planning.bounds``).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from shapely.geometry import Polygon, box

from gateway.planning import bounds, lanes
from gateway.planning.bounds import PlanningError
from gateway.planning.lanes import plan_lanes
from gateway.planning.plan import Plan, PlanError
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from protocols.geodesy import LocalFrame


def _quick() -> dict[str, Any]:
    return tomllib.loads((resources.files("gateway.planning") / "scenarios" / "quick.toml").read_text())


def _error(data: dict[str, Any]) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "bad.toml")
    return str(info.value)


# --------------------------------------------------------------------------
# geometry in metres (TOML)

BOX = [[200.0, 150.0], [1000.0, 150.0], [1000.0, 750.0], [200.0, 750.0]]  # quick's target


@pytest.mark.parametrize("obstacle, margin", [
    ([[100.0, 100.0], [1100.0, 100.0], [1100.0, 800.0], [100.0, 800.0]], 0.0),  # larger than the target
    ([[400.0, 300.0], [800.0, 300.0], [800.0, 600.0], [400.0, 600.0]], 400.0),  # its margin reaches the edges
])
def test_obstacles_that_leave_no_free_area_are_named(obstacle: list[list[float]], margin: float) -> None:
    data = _quick()
    data["area"]["obstacles"] = [obstacle]
    data.setdefault("planner", {})["obstacle_margin_m"] = margin
    data["auv"]["start"] = data["auv"]["end"] = data["usv"]["start"] = [-2000.0, -2000.0]
    message = _error(data)
    assert "'area.obstacles'" in message and "no free area" in message, message
    assert "'planner.obstacle_margin_m'" in message, message


def test_the_lanes_say_so_too_when_no_free_area_is_left() -> None:
    """Called without the scenario reader, the planner says what is wrong (it said: cannot convert NaN)."""
    target = box(0.0, 0.0, 100.0, 100.0)
    with pytest.raises(PlanningError, match="cover the whole target"):
        plan_lanes(target, (box(-10.0, -10.0, 110.0, 110.0),), 20.0, 5.0, (-50.0, -50.0), (-50.0, -50.0))


@pytest.mark.parametrize("target, problem", [
    ([[0.0, 0.0], [100.0, 0.0]], "at least 3"),
    ([[0.0, 0.0], [500.0, 500.0], [1000.0, 1000.0]], "degenerate"),  # on one line
    ([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]], "1 distinct point"),  # zero area, one point
    ([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]], "degenerate"),  # a quarter of a square metre
    ([[200.0, 150.0], [1000.0, 750.0], [1000.0, 150.0], [200.0, 750.0]], "self-intersecting"),  # bow tie
    ([[200.0, 150.0], [float("nan"), 150.0], [1000.0, 750.0]], "finite"),
    ([[200.0, 150.0], [float("inf"), 150.0], [1000.0, 750.0]], "finite"),
])
def test_degenerate_targets_are_named(target: list[list[float]], problem: str) -> None:
    data = _quick()
    data["area"]["target"] = target
    message = _error(data)
    assert "'area.target'" in message and problem in message, message


def test_a_degenerate_obstacle_is_named_by_its_index() -> None:
    data = _quick()
    data["area"]["obstacles"] = [[[400.0, 300.0], [500.0, 300.0], [450.0, 350.0]],
                                 [[400.0, 400.0], [500.0, 400.0], [600.0, 400.0]]]
    message = _error(data)
    assert "'area.obstacles[1]'" in message and "degenerate" in message, message


@pytest.mark.parametrize("table, key, value, named", [
    ("area", "obstacles", [[[300e3, 0.0], [301e3, 0.0], [301e3, 1e3]]], "'area.obstacles[0]'"),
    ("auv", "start", [0.0, 250e3], "'auv.start'"),
    ("usv", "start", [-250e3, 0.0], "'usv.start'"),
])
def test_geometry_far_from_the_target_is_named(table: str, key: str, value: Any, named: str) -> None:
    data = _quick()
    data[table][key] = value
    message = _error(data)
    assert named in message and "km from the target's centroid" in message, message


def test_too_many_obstacles_or_points_are_refused() -> None:
    data = _quick()
    data["area"]["obstacles"] = [[[400.0 + 5 * i, 300.0], [402.0 + 5 * i, 300.0], [400.0 + 5 * i, 302.0]]
                                 for i in range(bounds.MAX_OBSTACLES + 1)]
    assert f"more than the planner's {bounds.MAX_OBSTACLES}" in _error(data)
    data = _quick()
    n = bounds.MAX_POLYGON_POINTS + 1
    data["area"]["target"] = [[600.0 + 300.0 * math.cos(2 * math.pi * i / n),
                               450.0 + 300.0 * math.sin(2 * math.pi * i / n)] for i in range(n)]
    message = _error(data)
    assert "'area.target'" in message and f"more than the planner's {bounds.MAX_POLYGON_POINTS}" in message


# --------------------------------------------------------------------------
# geometry in WGS84 (GeoJSON)


def _geojson(frame: LocalFrame, target: list[tuple[float, float]],
             obstacles: tuple[list[tuple[float, float]], ...] = (), swap: bool = False) -> dict[str, Any]:
    """A FeatureCollection of polygons given in local metres (``swap``: written [lat, lon] by mistake)."""
    def ring(points: list[tuple[float, float]]) -> list[list[list[float]]]:
        out = []
        for x, y in [*points, points[0]]:
            lat, lon = frame.to_geo(x, y)
            out.append([lat, lon] if swap else [lon, lat])
        return [out]

    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "target", "name": "zone"},
         "geometry": {"type": "Polygon", "coordinates": ring(target)}},
        *({"type": "Feature", "properties": {"role": "obstacle", "name": f"rock {i}"},
           "geometry": {"type": "Polygon", "coordinates": ring(o)}} for i, o in enumerate(obstacles)),
    ]}


def _geo_data(doc: dict[str, Any]) -> dict[str, Any]:
    data = _quick()
    del data["area"]["target"], data["area"]["obstacles"]
    data["area"]["geojson"] = doc
    return data


QUICK_FRAME = LocalFrame(43.2, 5.3)
QUICK_BOX = [(float(x), float(y)) for x, y in BOX]


def test_the_geojson_base_is_valid() -> None:
    sc = parse_scenario(_geo_data(_geojson(QUICK_FRAME, QUICK_BOX)), "good.toml")
    assert sc.target.symmetric_difference(Polygon(QUICK_BOX)).area < 1.0


def test_geojson_written_lat_lon_is_named_as_such() -> None:
    """Every position swapped: each one is still a valid [lon, lat] (43 E, 5 N), 4 000 km away."""
    message = _error(_geo_data(_geojson(QUICK_FRAME, QUICK_BOX, swap=True)))
    assert "'area.geojson'" in message and "feature 0 ('zone')" in message, message
    assert "looks like [lat, lon]" in message, message


def test_a_geojson_position_far_from_the_origin_is_named() -> None:
    doc = _geojson(QUICK_FRAME, QUICK_BOX)
    doc["features"][0]["geometry"]["coordinates"][0][1] = [12.0, 43.2]  # 550 km east, not a swap
    message = _error(_geo_data(doc))
    assert "'area.geojson'" in message and "from the scenario's origin" in message, message


def test_a_geojson_feature_far_from_the_target_is_named() -> None:
    """Both within 200 km of the origin, 300 km apart: the obstacle is named."""
    north = [(x + 150e3, y) for x, y in QUICK_BOX]
    south = [(x - 150e3, y) for x, y in QUICK_BOX]
    data = _geo_data(_geojson(QUICK_FRAME, north, (south,)))
    data["auv"]["start"] = data["auv"]["end"] = data["usv"]["start"] = [150e3, 0.0]
    message = _error(data)
    assert "feature 1 ('rock 0')" in message and "km from the target's centroid" in message, message


@pytest.mark.parametrize("ring, problem", [
    ([(200.0, 150.0), (1000.0, 150.0)], "at least 3"),
    ([(200.0, 150.0), (600.0, 450.0), (1000.0, 750.0)], "degenerate"),
])
def test_degenerate_geojson_polygons_are_named(ring: list[tuple[float, float]], problem: str) -> None:
    message = _error(_geo_data(_geojson(QUICK_FRAME, ring)))
    assert "feature 0 ('zone')" in message and problem in message, message


def test_a_geojson_given_as_the_scenario_says_where_it_goes(tmp_path: Path) -> None:
    path = tmp_path / "zone.geojson"
    path.write_text(json.dumps(_geojson(QUICK_FRAME, QUICK_BOX)))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert "looks like JSON" in str(info.value) and "geojson = 'zone.geojson'" in str(info.value), info.value
    path.write_text("name = \n")  # and TOML that is wrong is still called wrong TOML
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(path)


# --------------------------------------------------------------------------
# the plan file


@pytest.fixture(scope="module")
def plan_doc() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(make_plan(load_scenario("quick"), seed=0).to_json())
    assert doc["beacons"], "the mutations below need a beacon"
    return doc


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        *keys, last = path.split(".")
        node: Any = doc
        for k in keys:
            node = node[int(k)] if k.isdigit() else node[k]
        node[int(last) if last.isdigit() else last] = value
    return mutate


def _just_out_of_reach(doc: dict[str, Any]) -> None:
    """The first beacon half its horizontal reach beyond it: west of the route's westmost point."""
    b = doc["beacons"][0]
    reach = math.sqrt(doc["d_max_m"] ** 2 - (b["depth"] - doc["auv_depth_m"]) ** 2)
    west = min(doc["auv_route"], key=lambda w: w["y"])
    b.update(x=west["x"], y=west["y"] - 1.5 * reach)


def _release_twice(doc: dict[str, Any]) -> None:
    at = next(i for i, w in enumerate(doc["usv_route"]) if w["release_beacon"] == 1)
    doc["usv_route"][at + 1 if at + 1 < len(doc["usv_route"]) else at - 1]["release_beacon"] = 1


PLAN_CASES: list[tuple[str, Callable[[dict[str, Any]], None], str]] = [
    ("schema", _set("schema", "auvgw.plan/2"), "'schema'"),
    ("negative d_max", _set("d_max_m", -1.0), "'d_max_m'"),
    ("NaN speed", _set("auv_speed_mps", float("nan")), "'auv_speed_mps'"),
    ("one route point", lambda d: d.update(auv_route=d["auv_route"][:1]), "'auv_route'"),
    ("route kind", _set("auv_route.3.kind", "swim"), "'auv_route[3].kind'"),
    ("route point infinite", _set("auv_route.2.x", float("inf")), "'auv_route[2].x'"),
    ("beacon out of the map", _set("beacons.0.x", 5e5), "'beacons[0]'"),
    ("beacon out of reach", lambda d: _just_out_of_reach(d), "'beacons[0]'"),
    ("beacon depth", _set("beacons.0.depth", -5.0), "'beacons[0].depth'"),
    ("beacon released twice", _release_twice, "release_beacon"),
    ("beacon never released", lambda d: _set("usv_route", [{**w, "release_beacon": None} for w in d["usv_route"]])(d),
     "'usv_route'"),
    ("no such beacon", _set("usv_route.1.release_beacon", 7), "'usv_route[1].release_beacon'"),
    ("flat target", _set("target", [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), "'target'"),
    ("obstacle point", _set("obstacles", [[[0.0, 0.0], [1.0, "x"], [2.0, 0.0]]]), "'obstacles[0]'"),
    ("far obstacle", _set("obstacles", [[[9e5, 0.0], [9e5 + 10, 0.0], [9e5, 10.0]]]), "'obstacles[0]'"),
    ("curves of unequal length", lambda d: d["predicted_radius_m"].pop(), "'predicted_radius_m'"),
    ("negative radius", _set("predicted_radius_m.0", -1.0), "'predicted_radius_m'"),
    ("filter step", _set("filter_params.step_s", 0.0), "'filter_params.step_s'"),
    ("sensor rate", _set("sensor_grades.dvl_rate_hz", 0.0), "'sensor_grades.dvl_rate_hz'"),
    ("unknown field", _set("d_max", 300.0), "'d_max'"),
    ("seed", _set("seed", -1), "'seed'"),
    ("origin", _set("origin", [95.0, 5.3]), "'origin'"),
    ("score", _set("concealment_score", 1.5), "'concealment_score'"),
]


@pytest.mark.parametrize("mutate, named", [pytest.param(m, n, id=i) for i, m, n in PLAN_CASES])
def test_a_bad_plan_file_names_the_field(mutate: Callable[[dict[str, Any]], None], named: str,
                                         plan_doc: dict[str, Any], tmp_path: Path) -> None:
    doc = copy.deepcopy(plan_doc)
    mutate(doc)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanError) as info:
        Plan.read(path)
    assert named in str(info.value), str(info.value)
    assert str(path) in str(info.value)


def test_the_plan_base_reads_back(plan_doc: dict[str, Any]) -> None:
    plan = Plan.from_dict(copy.deepcopy(plan_doc))
    assert json.loads(plan.to_json()) == plan_doc


def test_a_file_that_is_no_plan_is_named(tmp_path: Path) -> None:
    for text, problem in (("[1, 2]", "JSON object"), ("{\"schema\": \"auvgw.plan/1\"", "cannot read plan"),
                          ("\xff\xfe", "cannot read plan")):
        path = tmp_path / "plan.json"
        path.write_bytes(text.encode("latin-1"))
        with pytest.raises(PlanError, match=problem):
            Plan.read(path)


# --------------------------------------------------------------------------
# the planner's bounds: a clear error, fast, instead of a search that does not end


def _timed(call: Callable[[], Any]) -> str:
    started = time.monotonic()
    with pytest.raises(PlanningError) as info:
        call()
    assert time.monotonic() - started < 10.0
    return str(info.value)


def test_a_threshold_below_what_a_fix_leaves_stops_at_the_beacon_bound() -> None:
    """1 mm: a fix due at every step (once 2 300 beacons and a USV route that did not end)."""
    sc = dataclasses.replace(load_scenario("quick"), max_error_m=1e-3)
    message = _timed(lambda: make_plan(sc))
    assert f"more than {bounds.MAX_BEACONS} beacons" in message and "planner.max_error_m" in message


def test_a_crawling_auv_stops_at_the_step_bound() -> None:
    data = _quick()
    data["auv"]["speed_kn"] = 1e-4
    message = _timed(lambda: make_plan(parse_scenario(data, "slow")))
    assert "filter steps" in message and "auv.speed_kn" in message


def test_lanes_past_the_bound_are_named() -> None:
    data = _quick()
    data["sonar"]["swath_each_side_m"] = 0.01
    message = _error(data)
    assert "'sonar.swath_each_side_m'" in message and f"more than the planner's {bounds.MAX_LANES}" in message
    # a scenario built in code meets the planner's own check
    sc: Scenario = dataclasses.replace(load_scenario("quick"), swath_each_side_m=0.01)
    assert "lanes" in _timed(lambda: make_plan(sc))


def test_cells_past_the_bound_are_named(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(lanes, "MAX_CELLS", 2)  # the paper's free area splits into more than 2
    assert "cells, more than the planner's 2" in _timed(lambda: make_plan(load_scenario("paper")))


def test_options_given_in_code_are_checked_like_flags() -> None:
    sc = load_scenario("quick")
    assert "cannot reach" in _timed(lambda: make_plan(sc, d_max=10.0))
    assert "decoys" in _timed(lambda: make_plan(sc, decoys=bounds.MAX_DECOYS + 1))
    assert "direction_deg" in _timed(lambda: make_plan(sc, direction_deg=float("nan")))


@pytest.mark.parametrize("seed", [-1, 1.5, True])
def test_a_seed_that_is_not_a_natural_number_is_named(seed: object) -> None:
    with pytest.raises(PlanningError, match=r"seed is .*, must be an integer >= 0"):
        make_plan(load_scenario("quick"), seed=seed)  # type: ignore[arg-type]
