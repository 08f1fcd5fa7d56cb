"""The plan: everything the gateway and the exports need, as one JSON document.

``plan.json`` is the contract between the offline planner and the online
gateway: the AUV route (lanes and transits, local metres and WGS84), the
obstacles, the beacons with their planned time and deadline, the USV route
with its drop points, the predicted error along the path and the timing
(how long the USV leads the AUV).

Every command that loads a plan (the gateway, the evaluation, the demo)
loads it through ``Plan.read``, which checks it as the scenario reader checks
a scenario: the schema version, every field's type, finiteness and range
(the ranges are the scenario's own), at least two route points, each
beacon released once by the USV and lying within the USBL's horizontal
reach of the AUV's route (a beacon beyond it can never be heard), every
point within ``bounds.MAP_RADIUS_M`` of the target; unknown fields are
refused. Each error names the field (``beacons[2].depth``).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from shapely.geometry import LineString, Point, Polygon

from gateway.nav.filter import FILTER_LIMITS, FilterParams
from gateway.nav.models import horizontal_reach
from gateway.planning import scenario as sc
from gateway.planning.bounds import MAX_POLYGON_POINTS, SEED_MAX
from gateway.planning.scenario_geojson import checked_polygon, far_problem
from protocols.sensor_grades import SENSOR_LIMITS, SensorGrades
from protocols.settings import Limits, Reader, SettingsError

PLAN_SCHEMA = "auvgw.plan/1"
WAYPOINT_KINDS = ("transit", "lane_start", "lane", "lane_end")
PLACED_BY = ("range", "max_error", "coverage")

Point2 = tuple[float, float]


class PlanError(SettingsError):
    pass


SWEEP_FROM = ("lane_start", "lane")
SWEEP_TO = ("lane", "lane_end")


def is_swept(from_kind: str, to_kind: str) -> bool:
    """Whether the sonar sweeps the leg between waypoints of these kinds: from a lane's
    start (or a point inside it) to a point inside it (or its end). The one rule."""
    return from_kind in SWEEP_FROM and to_kind in SWEEP_TO


@dataclass(frozen=True)
class Waypoint:
    x: float
    y: float
    lat: float
    lon: float
    kind: str  # "transit" | "lane_start" | "lane" | "lane_end": the sonar sweeps from a start to its end


@dataclass(frozen=True)
class PlannedBeacon:
    beacon_id: int  # also the USV's release slot
    x: float
    y: float
    lat: float
    lon: float
    depth: float
    planned_time_s: float  # AUV expected at the calibration point, s from the AUV's start
    deadline_s: float  # latest drop (a margin before the AUV first comes within reach), s from the USV's start
    usv_arrival_s: float  # planned drop, s from the USV's start
    # the constraint that placed it: "range" (Algorithm 1, eta * d_max), "max_error" (the explicit cap) or
    # "coverage" (a lower threshold, for the predicted coverage to meet planner.coverage_target)
    placed_by: str = "range"


@dataclass(frozen=True)
class UsvWaypoint:
    x: float
    y: float
    lat: float
    lon: float
    release_beacon: int | None  # release this beacon on arrival


@dataclass(frozen=True)
class Plan:
    scenario: str
    origin: tuple[float, float]
    seed: int
    d_max_m: float
    eta: float
    auv_speed_mps: float
    auv_depth_m: float
    auv_start_heading_deg: float
    usv_speed_mps: float
    auv_start_delay_s: float  # AUV starts this long after the USV
    sweep_direction_deg: float
    lane_spacing_m: float
    swath_each_side_m: float
    target: tuple[Point2, ...]
    obstacles: tuple[tuple[Point2, ...], ...]
    auv_route: tuple[Waypoint, ...]
    beacons: tuple[PlannedBeacon, ...]
    usv_route: tuple[UsvWaypoint, ...]
    predicted_time_s: tuple[float, ...]
    predicted_radius_m: tuple[float, ...]
    predicted_radius_no_fix_m: tuple[float, ...]
    filter_params: dict[str, Any] = field(default_factory=dict)
    initial_position_sigma_m: float = 2.0
    initial_heading_sigma_deg: float = 10.0
    # share of the AUV's lanes an observer of the beacons and the USV reconstructs
    # (gateway.planning.concealment), and the same for the naive plan
    concealment_score: float = 0.0
    naive_concealment_score: float = 0.0
    concealment_by_reconstruction: dict[str, float] = field(default_factory=dict)
    # the scenario's sensor grades (protocols.sensor_grades.SensorGrades), for simulations of the plan
    sensor_grades: dict[str, float] = field(default_factory=dict)
    # the predicted error at which the plan calibrates: eta * d_max, or less when the coverage asks
    calibration_threshold_m: float = 0.0
    # the error model it was planned with (scenario planner.prediction): "filter" or "eq4"
    prediction: str = "filter"
    # planner.coverage_target (0: none) and the coverage model's prediction (gateway.planning.coverage_model):
    # the expected share of the target covered at least once, what the plan flown exactly covers, and
    # eq. 10's P(C >= 1 - delta) at delta = 0.1
    coverage_target: float = 0.0
    predicted_covered_fraction: float = 0.0
    predicted_planned_fraction: float = 0.0
    predicted_p_coverage: float = 0.0
    predicted_covered_fraction_no_fix: float = 0.0  # the same route without beacons

    @property
    def path_length_m(self) -> float:
        pts = [(w.x, w.y) for w in self.auv_route]
        return float(sum(math.dist(a, b) for a, b in itertools.pairwise(pts)))

    def route_runs(self) -> list[tuple[str, list[Waypoint]]]:
        """The AUV route as alternating runs: ``("lane", ...)`` swept from a
        ``lane_start`` to its ``lane_end``, ``("transit", ...)`` between them."""
        runs: list[tuple[str, list[Waypoint]]] = []
        for a, b in itertools.pairwise(self.auv_route):
            kind = "lane" if is_swept(a.kind, b.kind) else "transit"
            if runs and runs[-1][0] == kind:
                runs[-1][1].append(b)
            else:
                runs.append((kind, [a, b]))
        return runs

    def swept_legs(self) -> list[tuple[Waypoint, Waypoint]]:
        """The legs of the AUV route with the sonar sweeping (lanes and contour passes)."""
        return [(a, b) for a, b in itertools.pairwise(self.auv_route) if is_swept(a.kind, b.kind)]

    def swept_chains(self) -> list[list[tuple[float, float]]]:
        """The swept legs joined where one ends as the next begins: each chain (a lane, or a contour
        pass round a keep-out) is flown with the sonar on through its turns, so its swath turns with it
        (the ping lines fan round the outside of a corner, as the coverage painting counts them)."""
        chains: list[list[tuple[float, float]]] = []
        last = -2  # the leg that ended the last chain
        for i, (a, b) in enumerate(itertools.pairwise(self.auv_route)):
            if not is_swept(a.kind, b.kind):
                continue
            if i != last + 1:
                chains.append([(a.x, a.y)])
            chains[-1].append((b.x, b.y))
            last = i
        return chains

    @property
    def duration_s(self) -> float:
        return self.auv_start_delay_s + self.path_length_m / self.auv_speed_mps

    def to_json(self) -> str:
        return json.dumps({"schema": PLAN_SCHEMA, **asdict(self)}, indent=1)

    def write(self, path: Path) -> None:
        path.write_text(self.to_json())

    @classmethod
    def read(cls, path: Path) -> Plan:
        """Load and check a ``plan.json`` (see the module's docstring); a bad one raises ``PlanError``."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise PlanError(f"cannot read plan {path}: {exc}") from None
        return cls.from_dict(data, f"plan {path}")

    @classmethod
    def from_dict(cls, data: Any, source: str = "plan") -> Plan:
        """The plan of a parsed ``plan.json`` document, checked; ``source`` names it in errors."""
        if not isinstance(data, dict):
            raise PlanError(f"{source}: not a {PLAN_SCHEMA} document (a JSON object)")
        return _read_plan(Reader(data, source, error=PlanError))


# Ranges of the plan's numbers: the scenario's own, in the plan's units.
_ANY = (-math.inf, math.inf, False)
_NON_NEGATIVE = (0.0, math.inf, False)
_LAT, _LON = (-90.0, 90.0, False), (-180.0, 180.0, False)
_POINT_LIMITS: Limits = {"x": _ANY, "y": _ANY, "lat": _LAT, "lon": _LON}
_BEACON_LIMITS: Limits = {**_POINT_LIMITS, "beacon_id": (1.0, math.inf, False), "depth": (0.0, 11000.0, False),
                          "planned_time_s": _NON_NEGATIVE, "deadline_s": _ANY, "usv_arrival_s": _NON_NEGATIVE}
_SHARE = (0.0, 1.0, False)


def _number_or(r: Reader, key: str, limits: tuple[float, float, bool], default: float = 0.0) -> float:
    lo, hi, lo_open = limits
    return r.number(key, default, lo=lo, hi=hi, lo_open=lo_open)


def _number(r: Reader, key: str, limits: tuple[float, float, bool], scale: float = 1.0) -> float:
    lo, hi, lo_open = limits
    return r.number(key, lo=lo * scale, hi=hi * scale, lo_open=lo_open)


def _polygon(r: Reader, key: str) -> tuple[Point2, ...]:
    ring = r.pairs(key, min_count=3, max_count=MAX_POLYGON_POINTS)
    checked_polygon(ring, lambda problem: r.fail(key, problem))
    return ring


def _read_plan(r: Reader) -> Plan:
    schema = r.text("schema")
    if schema != PLAN_SCHEMA:
        raise r.fail("schema", f"is {schema!r}, this version reads {PLAN_SCHEMA!r} (is it an auvgw plan.json?)")
    origin = r.pair("origin", what="[lat, lon]")
    if not (abs(origin[0]) <= 89.9 and abs(origin[1]) <= 180.0):
        raise r.fail("origin", f"is {list(origin)}, must be [lat, lon] within [-89.9, 89.9] x [-180, 180]")
    d_max = _number(r, "d_max_m", sc.D_MAX_LIMITS)
    auv_depth = _number(r, "auv_depth_m", sc.AUV_DEPTH_LIMITS)
    target = _polygon(r, "target")
    obstacles_r = r.elements("obstacles")
    obstacles = tuple(_polygon(obstacles_r, k) for k in obstacles_r.data)
    auv_route = tuple(_read_waypoint(w) for w in r.items("auv_route", min_count=2))
    beacons = tuple(w.dataclass(PlannedBeacon, _BEACON_LIMITS) for w in r.items("beacons"))
    usv_items = r.items("usv_route", min_count=1)
    usv_route = tuple(_read_usv_waypoint(w) for w in usv_items)
    times = r.numbers("predicted_time_s", lo=0.0)
    radius = r.numbers("predicted_radius_m", lo=0.0)
    radius_no_fix = r.numbers("predicted_radius_no_fix_m", lo=0.0)
    if not len(times) == len(radius) == len(radius_no_fix):
        raise r.fail("predicted_radius_m", f"has {len(radius)} entries and predicted_radius_no_fix_m "
                     f"{len(radius_no_fix)}, predicted_time_s {len(times)}: they must match")
    params = r.table("filter_params").dataclass(FilterParams, FILTER_LIMITS)
    grades_r = r.table("sensor_grades", required=False)
    grades = grades_r.dataclass(SensorGrades, SENSOR_LIMITS)
    conceal_r = r.table("concealment_by_reconstruction", required=False)
    plan = Plan(
        scenario=r.text("scenario"), origin=origin, seed=r.integer("seed", lo=0, hi=SEED_MAX),
        d_max_m=d_max, eta=_number(r, "eta", sc.ETA_LIMITS),
        auv_speed_mps=_number(r, "auv_speed_mps", sc.AUV_SPEED_KN_LIMITS, sc.KNOT), auv_depth_m=auv_depth,
        auv_start_heading_deg=_number(r, "auv_start_heading_deg", sc.HEADING_LIMITS),
        usv_speed_mps=_number(r, "usv_speed_mps", sc.USV_SPEED_KN_LIMITS, sc.KNOT),
        auv_start_delay_s=_number(r, "auv_start_delay_s", _NON_NEGATIVE),
        sweep_direction_deg=_number(r, "sweep_direction_deg", sc.HEADING_LIMITS),
        lane_spacing_m=_number(r, "lane_spacing_m", sc.SWATH_LIMITS, 2.0),
        swath_each_side_m=_number(r, "swath_each_side_m", sc.SWATH_LIMITS),
        target=target, obstacles=obstacles, auv_route=auv_route, beacons=beacons, usv_route=usv_route,
        predicted_time_s=times, predicted_radius_m=radius, predicted_radius_no_fix_m=radius_no_fix,
        filter_params=asdict(params),
        initial_position_sigma_m=r.number("initial_position_sigma_m", 2.0, lo=0.0, lo_open=True),
        initial_heading_sigma_deg=_number(r, "initial_heading_sigma_deg", sc.INITIAL_HEADING_SIGMA_LIMITS),
        concealment_score=_number(r, "concealment_score", _SHARE),
        naive_concealment_score=_number(r, "naive_concealment_score", _SHARE),
        concealment_by_reconstruction={k: conceal_r.number(k, lo=0.0, hi=1.0) for k in conceal_r.data},
        sensor_grades={k: getattr(grades, k) for k in grades_r.data},
        calibration_threshold_m=r.number("calibration_threshold_m", 0.0, lo=0.0),
        prediction=r.text("prediction", "filter", choices=sc.PREDICTIONS),
        coverage_target=_number_or(r, "coverage_target", _SHARE),
        predicted_covered_fraction=_number_or(r, "predicted_covered_fraction", _SHARE),
        predicted_planned_fraction=_number_or(r, "predicted_planned_fraction", _SHARE),
        predicted_p_coverage=_number_or(r, "predicted_p_coverage", _SHARE),
        predicted_covered_fraction_no_fix=_number_or(r, "predicted_covered_fraction_no_fix", _SHARE),
    )
    for i, b in enumerate(beacons):
        if b.placed_by not in PLACED_BY:
            raise r.fail(f"beacons[{i}].placed_by",
                         f"is {b.placed_by!r}, must be one of {', '.join(map(repr, PLACED_BY))}")
    r.check_unknown()
    _check_consistency(r, plan, usv_items)
    return plan


def _read_waypoint(w: Reader) -> Waypoint:
    point = w.dataclass(Waypoint, _POINT_LIMITS)
    if point.kind not in WAYPOINT_KINDS:
        raise w.fail("kind", f"is {point.kind!r}, must be one of {', '.join(map(repr, WAYPOINT_KINDS))}")
    return point


def _read_usv_waypoint(w: Reader) -> UsvWaypoint:
    x, y, lat, lon = (_number(w, k, _POINT_LIMITS[k]) for k in ("x", "y", "lat", "lon"))
    point = UsvWaypoint(x, y, lat, lon, release_beacon=w.optional_integer("release_beacon", lo=1))
    w.check_unknown()
    return point


def _check_consistency(r: Reader, plan: Plan, usv_items: list[Reader]) -> None:
    """What no single field shows: the geometry in one map, every beacon heard and released once."""
    c = Polygon(plan.target).centroid
    for key, points in [("auv_route", [(w.x, w.y) for w in plan.auv_route]),
                        ("usv_route", [(w.x, w.y) for w in plan.usv_route]),
                        *((f"obstacles[{i}]", list(o)) for i, o in enumerate(plan.obstacles))]:
        problem = far_problem(points, (c.x, c.y))
        if problem:
            raise r.fail(key, problem)
    route = LineString([(w.x, w.y) for w in plan.auv_route]) if len(set(
        (w.x, w.y) for w in plan.auv_route)) > 1 else Point(plan.auv_route[0].x, plan.auv_route[0].y)
    ids = [b.beacon_id for b in plan.beacons]
    for i, b in enumerate(plan.beacons):
        if ids.index(b.beacon_id) != i:
            raise r.fail(f"beacons[{i}].beacon_id",
                         f"is {b.beacon_id}, the same as beacons[{ids.index(b.beacon_id)}]'s")
        reach = horizontal_reach(plan.d_max_m, b.depth - plan.auv_depth_m)
        off = route.distance(Point(b.x, b.y))
        if off > reach + 0.01 + 1e-9 * reach:  # a centimetre for the JSON's rounding
            raise r.fail(f"beacons[{i}]", f"at ({b.x:.1f}, {b.y:.1f}) lies {off:.1f} m from the AUV route, beyond "
                         f"the USBL's horizontal reach of {reach:.1f} m (d_max_m {plan.d_max_m:g} at "
                         f"{b.depth - plan.auv_depth_m:g} m below the AUV): the AUV can never hear it")
    released: dict[int, int] = {}
    for j, w in enumerate(plan.usv_route):
        if w.release_beacon is None:
            continue
        if w.release_beacon not in ids:
            raise usv_items[j].fail("release_beacon", f"is {w.release_beacon}, which is no beacon's id")
        if w.release_beacon in released:
            raise usv_items[j].fail("release_beacon", f"is {w.release_beacon}, already released at "
                                    f"usv_route[{released[w.release_beacon]}]")
        released[w.release_beacon] = j
    missing = [b for b in ids if b not in released]
    if missing:
        raise r.fail("usv_route", f"releases no beacon {missing[0]} (of beacons 1 to {len(ids)}): no waypoint "
                     "has it as release_beacon")
