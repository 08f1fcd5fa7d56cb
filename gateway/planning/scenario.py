"""Scenario files: TOML in, a validated typed model out, errors that name the field.

Geometry is in local NED metres about ``[origin]`` (x north, y east):
polygons are lists of ``[x, y]`` points; or ``area.geojson`` gives it as a
WGS84 GeoJSON FeatureCollection (see ``scenario_geojson``). Two scenarios ship in
``gateway/planning/scenarios/``; ``load_scenario`` accepts their name or a path.

Command-line values that stand for a scenario field (``auvgw plan --d-max``
and the like) are not checked here and there: ``load_scenario`` puts them
into the parsed TOML document (``Override``, ``protocols.settings.with_values``)
and reads the document again, so each goes through exactly the checks of the
field it replaces, range and consistency with the rest of the file alike
(a USBL range that cannot reach the seabed from the AUV's depth, a margin
whose obstacles leave nothing to sweep), and its errors name the field and
the flag. The alternative, checking each flag with its own rule, would
write each rule twice and miss the cross-field ones.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from shapely.geometry import Point, Polygon

from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray, UsblConstants, horizontal_reach
from gateway.planning.bounds import MAP_RADIUS_M, MAX_OBSTACLES, MAX_POLYGON_POINTS, lane_bound_problem
from gateway.planning.lanes import free_area
from gateway.planning.scenario_geojson import checked_polygon, far_problem, geometry_from_geojson
from protocols.geodesy import LocalFrame
from protocols.sensor_grades import SENSOR_LIMITS, SensorGrades
from protocols.settings import Reader, SettingsError, with_values

SCHEMA_VERSION = 1
DEFAULT_COVERAGE_TARGET = 0.98
# The planner's error models (gateway.nav.prediction's module docstring).
PREDICTIONS = ("filter", "eq4")
KNOT = 1852.0 / 3600.0


class ScenarioError(SettingsError):
    """A scenario file with a missing or invalid field; the message names it."""


# Ranges of the fields a plan file repeats (``plan.Plan.read`` checks them by these too).
D_MAX_LIMITS = (0.0, 20000.0, True)
ETA_LIMITS = (0.0, 1.0, True)
AUV_SPEED_KN_LIMITS = (0.0, 20.0, True)
AUV_DEPTH_LIMITS = (0.0, 6000.0, False)
USV_SPEED_KN_LIMITS = (0.0, 40.0, True)
SWATH_LIMITS = (0.0, 1000.0, True)
HEADING_LIMITS = (-360.0, 360.0, False)
INITIAL_HEADING_SIGMA_LIMITS = (0.0, 180.0, True)


def _within(limits: tuple[float, float, bool]) -> dict[str, Any]:
    lo, hi, lo_open = limits
    return {"lo": lo, "hi": hi, "lo_open": lo_open}


@dataclass(frozen=True)
class Override:
    """A value for a scenario field from elsewhere than the file: ``Override("usbl.d_max_m", 300.0, "--d-max")``."""

    field: str  # dotted, as in the file
    value: Any
    given_as: str  # where it came from, named in its errors


@dataclass(frozen=True)
class Scenario:
    name: str
    frame: LocalFrame
    target: Polygon
    obstacles: tuple[Polygon, ...]
    start: tuple[float, float]
    end: tuple[float, float]
    start_heading_deg: float
    initial_position_sigma_m: float
    initial_heading_sigma_deg: float
    auv_speed_mps: float
    auv_depth_m: float
    water_depth_m: float
    swath_each_side_m: float
    lane_overlap: float
    d_max_m: float
    eta: float
    usbl: UsblConstants
    sensors: SensorGrades
    filter_step_s: float
    usv_speed_mps: float
    usv_turn_radius_m: float
    usv_start: tuple[float, float]
    deadline_margin_s: float
    obstacle_margin_m: float
    max_error_m: float | None = None  # calibrate before the error passes this too (coverage), not only eta d_max
    # the error model of the walk: "filter" (covariance with compass + eq. 4 bias) or "eq4" (the paper's alone)
    prediction: str = "filter"
    # the predicted coverage the beacons must give, as a share of what the plan flown exactly covers (0: none)
    coverage_target: float = DEFAULT_COVERAGE_TARGET

    @property
    def lane_spacing_m(self) -> float:
        return 2.0 * self.swath_each_side_m * (1.0 - self.lane_overlap)

    @property
    def beacon_depth_m(self) -> float:
        """Beacons are moored on the seabed."""
        return self.water_depth_m

    def initial_covariance(self) -> FloatArray:
        """What the AUV knows as it dives, over (x, y, theta, compass bias, scale)."""
        return self.filter_params().initial_covariance(self.initial_position_sigma_m,
                                                       math.radians(self.initial_heading_sigma_deg))

    def filter_params(self) -> FilterParams:
        """The noise model the gateway's filter and the planner assume for these sensors."""
        s = self.sensors
        step = self.filter_step_s
        return FilterParams(
            step_s=step,
            sigma_d=s.dvl_sigma_mps * step / math.sqrt(max(s.dvl_rate_hz * step, 1.0)),
            sigma_omega=math.radians(s.gyro_arw_deg_rt_s) * math.sqrt(step),
            sigma_compass=math.radians(s.compass_sigma_deg) / math.sqrt(max(s.imu_rate_hz * step, 1.0)),
            sigma_compass_bias=math.radians(s.compass_bias_sigma_deg),
            compass_bias_tau_s=s.compass_bias_tau_s,
            # the DVL's scale factor, and the 1 - cos e shortening of a persistent heading
            # error e (mean e^2 / 2, spread of the same order) taken as a scale error too
            sigma_scale=math.hypot(s.dvl_scale_factor_sigma, math.radians(s.compass_bias_sigma_deg) ** 2),
            usbl=self.usbl,
        )


def usbl_reach_problem(d_max: float, water_depth: float, auv_depth: float) -> str | None:
    """Why a USBL of slant range ``d_max`` at ``auv_depth`` hears no beacon on the seabed, or None."""
    dz = water_depth - auv_depth  # the beacons lie on the seabed
    if math.isfinite(d_max) and horizontal_reach(d_max, dz) > 0.0:
        return None
    return (f"is {d_max:g} m: it cannot reach a beacon on the seabed {dz:g} m below the AUV "
            f"(environment.water_depth_m {water_depth:g} less auv.depth_m {auv_depth:g}); it must exceed {dz:g} m")


def load_scenario(name_or_path: str | Path, overrides: Sequence[Override] = ()) -> Scenario:
    """Load a shipped scenario by name (``quick``, ``paper``) or a TOML file by path.

    ``overrides`` replace fields of the file before it is read (see the module's docstring).
    """
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        shipped = resources.files("gateway.planning") / "scenarios" / f"{name_or_path}.toml"
        if not shipped.is_file():
            names = sorted(p.name[:-5] for p in (resources.files("gateway.planning") / "scenarios").iterdir()
                           if p.name.endswith(".toml"))
            raise ScenarioError(f"no scenario file or shipped scenario named {name_or_path!r} "
                                f"(shipped: {', '.join(names)})")
        text = shipped.read_text()
        source = f"shipped scenario {name_or_path!r}"
        base_dir = None
    else:
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"cannot read scenario {path}: {exc.strerror}") from None
        source = str(path)
        base_dir = path.parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        if text.lstrip().startswith("{"):  # the area's GeoJSON given where the scenario belongs
            raise ScenarioError(f"{source}: a scenario is TOML, this looks like JSON; to plan a GeoJSON area, "
                                f"name it in a scenario's [area] as geojson = {path.name!r}") from None
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    data = with_values(data, {o.field: o.value for o in overrides})
    return parse_scenario(data, source, base_dir, {o.field: o.given_as for o in overrides})


class _Reader(Reader):
    """The settings reader, with the scenario's geometry (points and polygons in metres)."""

    def __init__(self, data: dict[str, Any], where: str, source: str,
                 given_as: dict[str, str] | None = None) -> None:
        super().__init__(data, source, where, ScenarioError, given_as)

    def table(self, key: str, required: bool = True) -> _Reader:
        inner = super().table(key, required)
        return _Reader(dict(inner.data), inner.where, self.source, dict(self.given_as))

    def point(self, key: str, default: tuple[float, float] | None = None) -> tuple[float, float]:
        self.used.add(key)
        value = self.data.get(key, default)
        if value is None:
            raise self.fail(key, "is missing")
        return _point(value, lambda p: self.fail(key, p))

    def polygon(self, key: str) -> Polygon:
        self.used.add(key)
        return _polygon(self.data.get(key), lambda p: self.fail(key, p))


def _point(value: Any, fail: Any) -> tuple[float, float]:
    # TOML has nan and inf: a point must be finite too (shapely would take it, then fail far away)
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                       for v in value)):
        raise fail(f"must be a point [x, y] of finite numbers in metres, got {value!r}")
    return float(value[0]), float(value[1])


def _polygon(value: Any, fail: Any) -> Polygon:
    if not isinstance(value, list) or len(value) < 3:
        raise fail("must be a list of at least 3 points [x, y]")
    if len(value) > MAX_POLYGON_POINTS:
        raise fail(f"has {len(value)} points, more than the planner's {MAX_POLYGON_POINTS}: simplify it")
    points = [_point(v, lambda p, i=i: fail(f"point {i} {p}")) for i, v in enumerate(value)]
    return checked_polygon(points, fail)


def _geojson_document(area: _Reader, base_dir: Path | None) -> Any:
    """``area.geojson``: a file name (relative to the scenario file) or an inline table."""
    area.used.add("geojson")
    value = area.data["geojson"]
    if isinstance(value, dict):
        return value
    if not isinstance(value, str):
        raise area.fail("geojson", "must be a file name or an inline GeoJSON table")
    path = Path(value) if base_dir is None else base_dir / value
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise area.fail("geojson", f"cannot read {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise area.fail("geojson", f"{path} is not valid JSON: {exc}") from None


def _point_once(table: _Reader, key: str, from_geojson: tuple[float, float] | None) -> tuple[float, float]:
    """A point from the TOML table or from the GeoJSON, never from both."""
    if from_geojson is None:
        return table.point(key)
    if key in table.data:
        raise table.fail(key, "is also given as a GeoJSON point; give it one way")
    return from_geojson


def parse_scenario(data: dict[str, Any], source: str = "scenario", base_dir: Path | None = None,
                   given_as: dict[str, str] | None = None) -> Scenario:
    """The scenario of a parsed TOML document; ``given_as`` names the fields set from elsewhere (flags)."""
    root = _Reader(data, "", source, given_as)
    root.require_version(SCHEMA_VERSION, "this planner")
    name = root.text("name")
    origin = root.table("origin")
    try:
        frame = LocalFrame(origin.number("lat", lo=-89.9, hi=89.9), origin.number("lon", lo=-180, hi=180))
    except ValueError as exc:
        raise origin.fail("lat", str(exc)) from None
    origin.check_unknown()

    area = root.table("area")
    geo_points: dict[str, tuple[float, float]] = {}
    if "geojson" in area.data:
        if "target" in area.data or "obstacles" in area.data:
            raise area.fail("geojson", "comes with area.target or area.obstacles; give the geometry one way")
        geo = geometry_from_geojson(_geojson_document(area, base_dir), frame,
                                    lambda p: area.fail("geojson", p))
        target, obstacles, geo_points = geo.target, geo.obstacles, geo.points
    else:
        target = area.polygon("target")
        obstacles = []
        raw_obstacles = area.data.get("obstacles", [])
        area.used.add("obstacles")
        if not isinstance(raw_obstacles, list):
            raise area.fail("obstacles", "must be a list of polygons")
        for i, raw in enumerate(raw_obstacles):
            obstacles.append(_polygon(raw, lambda p, i=i: area.fail(f"obstacles[{i}]", p)))
    geometry_field = "geojson" if "geojson" in area.data else "obstacles"
    if len(obstacles) > MAX_OBSTACLES:
        raise area.fail(geometry_field, f"has {len(obstacles)} obstacles, more than the planner's {MAX_OBSTACLES}")
    corners = sum(len(o.exterior.coords) - 1 for o in obstacles)
    if corners > MAX_POLYGON_POINTS or len(target.exterior.coords) - 1 > MAX_POLYGON_POINTS:
        raise area.fail("geojson" if "geojson" in area.data else "obstacles" if corners > MAX_POLYGON_POINTS
                        else "target", f"has polygons of more than the planner's {MAX_POLYGON_POINTS} points "
                        "(the target's, or the obstacles' together): simplify them")
    centroid = (target.centroid.x, target.centroid.y)
    for i, o in enumerate(obstacles if geometry_field == "obstacles" else ()):
        problem = far_problem(list(o.exterior.coords), centroid)
        if problem:
            raise area.fail(f"obstacles[{i}]", problem)
    area.check_unknown()

    auv = root.table("auv")
    start = _point_once(auv, "start", geo_points.get("auv_start"))
    end = _point_once(auv, "end", geo_points.get("auv_end")) if (
        "end" in auv.data or "auv_end" in geo_points) else start
    speed = auv.number("speed_kn", 5.0, **_within(AUV_SPEED_KN_LIMITS)) * KNOT
    depth = auv.number("depth_m", **_within(AUV_DEPTH_LIMITS))
    heading = auv.number("start_heading_deg", 0.0, **_within(HEADING_LIMITS))
    # A GNSS fix before the dive; the heading only from the (biased) compass itself.
    init_pos = auv.number("initial_position_sigma_m", 2.0, lo=0.0, hi=10_000.0, lo_open=True)
    init_heading = auv.number("initial_heading_sigma_deg", 10.0, **_within(INITIAL_HEADING_SIGMA_LIMITS))
    auv.check_unknown()

    env = root.table("environment")
    water_depth = env.number("water_depth_m", lo=0.0, hi=11000.0, lo_open=True)
    if water_depth <= depth:
        raise env.fail("water_depth_m", f"is {water_depth} m, must exceed auv.depth_m ({depth} m)")
    env.check_unknown()

    sonar = root.table("sonar")
    swath = sonar.number("swath_each_side_m", 75.0, **_within(SWATH_LIMITS))
    overlap = sonar.number("lane_overlap", 0.1, lo=0.0, hi=0.9)
    problem = lane_bound_problem(target, 2.0 * swath * (1.0 - overlap))
    if problem:
        raise sonar.fail("swath_each_side_m", f"with {sonar.label('lane_overlap')} {overlap:g} {problem}: "
                         "widen the swath or lower the overlap")
    sonar.check_unknown()

    usbl_t = root.table("usbl")
    d_max = usbl_t.number("d_max_m", **_within(D_MAX_LIMITS))
    problem = usbl_reach_problem(d_max, water_depth, depth)
    if problem:
        raise usbl_t.fail("d_max_m", problem)
    eta = usbl_t.number("eta", 0.9, **_within(ETA_LIMITS))
    usbl = UsblConstants(
        sound_speed=usbl_t.number("sound_speed_mps", 1500.0, lo=1300.0, hi=1700.0),
        rel_sound_speed_error=usbl_t.number("rel_sound_speed_error", 0.001, lo=0.0, hi=0.1),
        timing_error_s=usbl_t.number("timing_error_s", 5e-4, lo=0.0, hi=0.1),
        rel_phase_error=usbl_t.number("rel_phase_error", 0.01, lo=0.0, hi=0.5),
        random_to_constant=usbl_t.number("random_to_constant", 1.0, lo=0.0, hi=10.0, lo_open=True),
        angle_floor_rad=math.radians(usbl_t.number("angle_floor_deg", 0.1, lo=0.0, hi=10.0)),
    )
    usbl_t.check_unknown()

    grades = root.table("sensors", required=False).dataclass(SensorGrades, SENSOR_LIMITS)

    plan_t = root.table("planner", required=False)
    step = plan_t.number("filter_step_s", 1.0, lo=0.05, hi=10.0)
    margin_s = plan_t.number("deadline_margin_s", 120.0, lo=0.0, hi=86_400.0)
    obstacle_margin = plan_t.number("obstacle_margin_m", 50.0, lo=0.0, hi=MAP_RADIUS_M)
    max_error = plan_t.optional_number("max_error_m", lo=0.0, lo_open=True)
    prediction = plan_t.text("prediction", "filter", choices=PREDICTIONS)
    coverage_target = plan_t.number("coverage_target", DEFAULT_COVERAGE_TARGET, lo=0.0, hi=1.0)
    plan_t.check_unknown()

    usv = root.table("usv")
    usv_speed = usv.number("speed_kn", 8.0, **_within(USV_SPEED_KN_LIMITS)) * KNOT
    turn_radius = usv.number("turn_radius_m", 20.0, lo=0.0, hi=10_000.0)
    usv_start = _point_once(usv, "start", geo_points.get("usv_start")) if (
        "start" in usv.data or "usv_start" in geo_points) else start
    usv.check_unknown()
    root.check_unknown()

    for label, point in (("auv.start", start), ("auv.end", end), ("usv.start", usv_start)):
        problem = far_problem([point], centroid)
        if problem:
            raise ScenarioError(f"{source}: field '{label}' {problem}")
        if any(o.buffer(obstacle_margin).contains(Point(point)) for o in obstacles):
            raise ScenarioError(f"{source}: field '{label}' {point} lies inside an obstacle's margin "
                                f"({plan_t.label('obstacle_margin_m')} {obstacle_margin:g} m)")
    if obstacles and free_area(target, tuple(obstacles), obstacle_margin).area < 1.0:
        raise area.fail(geometry_field, f"leaves no free area: its obstacles grown by "
                        f"{plan_t.label('obstacle_margin_m')} {obstacle_margin:g} m cover the whole target")

    return Scenario(
        name=name, frame=frame, target=target, obstacles=tuple(obstacles), start=start, end=end,
        start_heading_deg=heading, initial_position_sigma_m=init_pos,
        initial_heading_sigma_deg=init_heading, auv_speed_mps=speed, auv_depth_m=depth, water_depth_m=water_depth,
        swath_each_side_m=swath, lane_overlap=overlap, d_max_m=d_max, eta=eta, usbl=usbl,
        sensors=grades, filter_step_s=step, usv_speed_mps=usv_speed, usv_turn_radius_m=turn_radius,
        usv_start=usv_start, deadline_margin_s=margin_s, obstacle_margin_m=obstacle_margin, max_error_m=max_error,
        prediction=prediction, coverage_target=coverage_target,
    )
