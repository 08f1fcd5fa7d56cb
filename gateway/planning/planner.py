"""The offline planner: scenario in, plan out."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from shapely.geometry import Point
from shapely.prepared import prep

from gateway.nav.pass_prediction import BeaconField
from gateway.nav.prediction import eq4_radius, predict_radius, sample_path
from gateway.planning.beacons import CalibrationPoint, ErrorWalk, calibration_threshold, place_calibration_points
from gateway.planning.bounds import MAX_BEACONS, MAX_DECOYS, PlanningError, lane_bound_problem, steps_bound_problem
from gateway.planning.concealment import concealment_score, naive_usv_route
from gateway.planning.coverage_model import CoveragePrediction, coverage_geometry, pass_predictor, predict_coverage
from gateway.planning.lanes import Coverage, keep_out, plan_lanes
from gateway.planning.plan import Plan, PlannedBeacon, UsvWaypoint, Waypoint
from gateway.planning.scenario import Scenario, usbl_reach_problem
from gateway.planning.transit import Transits
from gateway.planning.usv_route import UsvRoute, plan_usv_route

# Decimation of the stored predicted-error curve (the plan stays small).
PREDICTION_STORE_EVERY_S = 10.0


def auv_route(scenario: Scenario, coverage: Coverage) -> list[tuple[float, float, str]]:
    """Start, lanes in visiting order joined by obstacle-free transits, end.

    A lane is swept from a ``lane_start`` to the next ``lane_end``; chained
    lanes (a contour pass) continue through ``lane`` waypoints.
    """
    transits = Transits(scenario.obstacles, scenario.obstacle_margin_m)
    lanes = coverage.lanes
    route: list[tuple[float, float, str]] = []
    for p in transits.path(scenario.start, lanes[0].start)[:-1]:
        route.append((p[0], p[1], "transit"))
    for i, lane in enumerate(lanes):
        chained = i > 0 and lanes[i - 1].end == lane.start
        if chained:
            x, y, _ = route[-1]
            route[-1] = (x, y, "lane")
        else:
            if i > 0:  # join lanes (and cells) without crossing obstacles
                link = transits.path(lanes[i - 1].end, lane.start)
                route.extend((p[0], p[1], "transit") for p in link[1:-1])
            route.append((lane.start[0], lane.start[1], "lane_start"))
        route.append((lane.end[0], lane.end[1], "lane_end"))
    for p in transits.path(lanes[-1].end, scenario.end)[1:]:
        route.append((p[0], p[1], "transit"))
    return route


@dataclass(frozen=True)
class _Trial:
    """The walk at one calibration threshold, the USV route that drops its beacons, the coverage predicted."""

    threshold: float | None  # the walk's max_error (None: Algorithm 1's eta * d_max)
    walk: ErrorWalk | None
    usv: UsvRoute
    delay: int  # whole seconds: the AUV waits this long after the USV
    predicted: CoveragePrediction

    @property
    def calib(self) -> tuple[CalibrationPoint, ...]:
        return self.walk.points if self.walk is not None else ()

    @property
    def beacons(self) -> int:
        return len(self.calib)


# Bisection of the calibration threshold for a coverage target: steps, and the lowest threshold tried
# (a fix leaves some metres of error; below a few times that every step would want one).
TARGET_BISECTIONS = 9
MIN_THRESHOLD_M = 15.0


def _fewest_for_target(trial: Callable[[float], _Trial], first: _Trial, algorithm1: float,
                       target: float) -> _Trial:
    """The largest calibration threshold (so the fewest beacons) whose predicted coverage meets ``target``.

    The coverage grows as the threshold falls (more, earlier fixes), not strictly (the drop
    points are random): a geometric bisection between Algorithm 1's threshold, which fails,
    and ``MIN_THRESHOLD_M``, until the two ends are one beacon apart; a threshold asking
    for more than ``MAX_BEACONS`` counts as failing. When even the lowest fails, the best
    coverage tried is kept (the plan says it falls short).
    """
    lo, hi = MIN_THRESHOLD_M, algorithm1  # lo: assumed to meet it, hi: fails
    lo_beacons, hi_beacons = math.inf, first.beacons
    best_met: _Trial | None = None
    best = first
    for _ in range(TARGET_BISECTIONS):
        if hi <= lo * 1.02 or lo_beacons <= hi_beacons + 1:
            break
        mid = math.sqrt(lo * hi)
        try:
            candidate = trial(mid)
        except PlanningError:
            lo = mid  # too many beacons: the answer lies above
            continue
        if candidate.predicted.share_of_planned >= target:
            best_met, lo, lo_beacons = candidate, mid, candidate.beacons
        else:
            hi, hi_beacons = mid, candidate.beacons
            if candidate.predicted.covered_fraction > best.predicted.covered_fraction:
                best = candidate
    if best_met is None:
        try:
            candidate = trial(lo)
        except PlanningError:
            return best
        return candidate if candidate.predicted.covered_fraction >= best.predicted.covered_fraction else best
    return best_met


def check_options(scenario: Scenario, d_max: float, direction_deg: float | None, decoys: int | None) -> None:
    """What a caller may pass besides a checked scenario, checked as the scenario reader checks it;
    and the lanes within the planner's bounds (a scenario may have been built in code)."""
    problem = usbl_reach_problem(d_max, scenario.water_depth_m, scenario.auv_depth_m)
    if problem:
        raise PlanningError(f"scenario {scenario.name}: d_max {problem}")
    if decoys is not None and not 0 <= decoys <= MAX_DECOYS:
        raise PlanningError(f"decoys is {decoys}, must be in [0, {MAX_DECOYS}]")
    if direction_deg is not None and not math.isfinite(direction_deg):
        raise PlanningError(f"direction_deg must be a finite number, got {direction_deg}")
    problem = lane_bound_problem(scenario.target, scenario.lane_spacing_m)
    if problem:
        raise PlanningError(f"scenario {scenario.name}: sonar.swath_each_side_m and sonar.lane_overlap {problem}")


def make_plan(scenario: Scenario, seed: int = 0, d_max: float | None = None,
              use_beacons: bool = True, direction_deg: float | None = None,
              irregular: bool = True, decoys: int | None = None) -> Plan:
    """Plan a scenario.

    ``seed`` drives every random choice (drop point offsets, the USV's order
    and decoys): the same seed gives the same plan. ``direction_deg`` fixes
    the sweep direction instead of choosing it; ``irregular=False`` leaves
    the drop points on the track (the naive plan); ``decoys`` sets the
    number of decoy stops on the USV route (default: the route's own choice).
    """
    d_max = scenario.d_max_m if d_max is None else d_max
    check_options(scenario, d_max, direction_deg, decoys)
    frame = scenario.frame
    params = scenario.filter_params()
    direction = None if direction_deg is None else math.radians(direction_deg)
    coverage = plan_lanes(scenario.target, scenario.obstacles, scenario.lane_spacing_m,
                          scenario.obstacle_margin_m, scenario.start, scenario.end, direction)
    if not coverage.cells:
        raise ValueError(f"scenario {scenario.name}: the target area leaves no room for a lane")
    route = auv_route(scenario, coverage)

    points = np.array([(x, y) for x, y, _ in route])
    problem = steps_bound_problem(float(np.hypot(*np.diff(points, axis=0).T).sum()), scenario.auv_speed_mps,
                                  scenario.filter_step_s)
    if problem:
        raise PlanningError(f"scenario {scenario.name}: {problem}")
    path = sample_path(points, scenario.auv_speed_mps, scenario.filter_step_s)
    dz = scenario.beacon_depth_m - scenario.auv_depth_m
    blocked = prep(keep_out(scenario.obstacles, scenario.obstacle_margin_m)) if scenario.obstacles else None

    def allowed(x: float, y: float) -> bool:
        return blocked is None or not blocked.contains(Point(x, y))

    geometry = coverage_geometry(route, coverage.lanes, path, scenario.target, scenario.swath_each_side_m,
                                 coverage.spacing, coverage.direction, scenario.auv_speed_mps,
                                 scenario.filter_step_s)
    eq4 = scenario.prediction == "eq4"
    cap = None if eq4 else scenario.max_error_m
    target = scenario.coverage_target if use_beacons and not eq4 and scenario.coverage_target > 0.0 else None
    predictor = pass_predictor(geometry, path, params, scenario.initial_covariance())

    def auv_deadlines(calib: tuple[CalibrationPoint, ...]) -> list[float]:
        """When each beacon must be on the seabed, in the AUV's clock (the USV's is shifted by the delay)."""
        return [c.time_s - scenario.deadline_margin_s for c in calib]

    def trial(threshold: float | None) -> _Trial:
        """The walk at ``threshold`` (None: Algorithm 1's own), its USV route, its predicted coverage."""
        rng = np.random.default_rng(seed)
        walk = place_calibration_points(path, params, scenario.initial_covariance(), d_max, scenario.eta, dz,
                                        rng=rng if irregular else None, allowed=allowed,
                                        max_error=threshold, max_points=MAX_BEACONS,
                                        prediction=scenario.prediction) if use_beacons else None
        calib = walk.points if walk is not None else ()
        usv = plan_usv_route(scenario.usv_start, [(c.x, c.y) for c in calib], auv_deadlines(calib),
                             scenario.obstacles, scenario.obstacle_margin_m, scenario.usv_speed_mps,
                             scenario.usv_turn_radius_m, rng, decoys)
        delay = math.ceil(usv.delay_s)
        on_seabed = np.array([(usv.arrival_s[k] - delay) / scenario.filter_step_s for k in range(len(calib))])
        field = BeaconField(np.array([(c.x, c.y) for c in calib]).reshape(-1, 2), dz, on_seabed, d_max)
        return _Trial(threshold, walk, usv, delay, predict_coverage(geometry, predictor.covariances(field)))

    algorithm1 = calibration_threshold(d_max, scenario.eta, cap)
    chosen = trial(cap)
    if target is not None and chosen.predicted.share_of_planned < target:
        chosen = _fewest_for_target(trial, chosen, algorithm1, target)
    walk, calib, usv, delay, predicted = chosen.walk, chosen.calib, chosen.usv, chosen.delay, chosen.predicted
    threshold_used = algorithm1 if chosen.threshold is None else min(chosen.threshold, algorithm1)
    placed_by = ("coverage" if threshold_used < algorithm1 - 1e-9
                 else "max_error" if cap is not None and cap < scenario.eta * d_max else "range")

    deadlines = auv_deadlines(calib)
    beacons = []
    for k, c in enumerate(calib):
        lat, lon = frame.to_geo(c.x, c.y)
        beacons.append(PlannedBeacon(
            beacon_id=k + 1, x=c.x, y=c.y, lat=lat, lon=lon, depth=scenario.beacon_depth_m,
            planned_time_s=c.time_s, deadline_s=deadlines[k] + delay, usv_arrival_s=usv.arrival_s[k],
            placed_by=placed_by))
    release_at = {idx: k + 1 for k, idx in enumerate(usv.drop_after)}
    usv_wps = tuple(UsvWaypoint(x, y, *frame.to_geo(x, y), release_at.get(i))
                    for i, (x, y) in enumerate(usv.points))

    lanes = [(lane.start, lane.end) for lane in coverage.lanes]
    stops = np.array([usv.points[i] for i in sorted(usv.drop_after + usv.decoy_after)]).reshape(-1, 2)
    concealment = concealment_score(lanes, stops, np.array(usv.points), coverage.spacing)
    # the naive plan of the same beacons: each on the track where the error would reach V_max
    naive_points = np.array([path.xy[c.threshold_step] for c in calib]).reshape(-1, 2)
    naive_concealment = concealment_score(lanes, naive_points, naive_usv_route(naive_points, scenario.usv_start),
                                          coverage.spacing)

    keep = max(round(PREDICTION_STORE_EVERY_S / scenario.filter_step_s), 1)
    radius_no_fix = (eq4_radius(path, params.sigma_omega) if eq4
                     else predict_radius(path, params, scenario.initial_covariance()))
    radius = walk.radius if walk is not None else radius_no_fix
    return Plan(
        scenario=scenario.name, origin=(frame.lat0, frame.lon0), seed=seed, d_max_m=d_max,
        eta=scenario.eta, prediction=scenario.prediction, calibration_threshold_m=threshold_used,
        coverage_target=0.0 if target is None else target,
        predicted_covered_fraction=predicted.covered_fraction,
        predicted_planned_fraction=predicted.planned_fraction,
        predicted_p_coverage=predicted.p_coverage,
        predicted_covered_fraction_no_fix=predicted.covered_fraction if not calib else predict_coverage(
            geometry, predictor.covariances()).covered_fraction,
        auv_speed_mps=scenario.auv_speed_mps, auv_depth_m=scenario.auv_depth_m,
        auv_start_heading_deg=scenario.start_heading_deg, usv_speed_mps=scenario.usv_speed_mps,
        auv_start_delay_s=float(delay), sweep_direction_deg=math.degrees(coverage.direction),
        # what the lanes are apart: the nominal spacing narrowed to fit the area
        lane_spacing_m=coverage.spacing, swath_each_side_m=scenario.swath_each_side_m,
        target=tuple((float(x), float(y)) for x, y in scenario.target.exterior.coords[:-1]),
        obstacles=tuple(tuple((float(x), float(y)) for x, y in o.exterior.coords[:-1])
                        for o in scenario.obstacles),
        auv_route=tuple(Waypoint(x, y, *frame.to_geo(x, y), kind) for x, y, kind in route),
        beacons=tuple(beacons), usv_route=usv_wps,
        predicted_time_s=tuple(float(t) for t in path.time[::keep]),
        predicted_radius_m=tuple(float(r) for r in radius[::keep]),
        predicted_radius_no_fix_m=tuple(float(r) for r in radius_no_fix[::keep]),
        filter_params=asdict(params),
        initial_position_sigma_m=scenario.initial_position_sigma_m,
        initial_heading_sigma_deg=scenario.initial_heading_sigma_deg,
        concealment_score=concealment.score, naive_concealment_score=naive_concealment.score,
        concealment_by_reconstruction=concealment.by_reconstruction,
        sensor_grades=asdict(scenario.sensors),
    )
