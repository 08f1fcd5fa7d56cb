"""The offline planner: scenario in, plan out."""

from __future__ import annotations

import gc
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np
import shapely

from gateway.nav.error_segments import StepModel
from gateway.nav.pass_prediction import BeaconField, first_in_reach
from gateway.nav.prediction import eq4_radius, predict_radius, sample_path
from gateway.planning.beacons import CalibrationPoint, ErrorWalk, calibration_threshold, place_calibration_points
from gateway.planning.bounds import MAX_BEACONS, MAX_DECOYS, PlanningError, lane_bound_problem, steps_bound_problem
from gateway.planning.concealment import concealment_score, naive_usv_route
from gateway.planning.coverage_model import CoveragePrediction, coverage_geometry, pass_predictor, predict_coverage
from gateway.planning.lanes import Coverage, keep_out, plan_lanes
from gateway.planning.plan import Plan, PlannedBeacon, UsvWaypoint, Waypoint
from gateway.planning.scenario import Scenario, usbl_reach_problem
from gateway.planning.transit import Transits
from gateway.planning.usv_curves import UsvRouteError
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
    """The walk at one calibration threshold, the USV route that drops its beacons, the coverage predicted.

    A trial without a route (``usv`` None) takes every beacon as on the seabed from the start. A
    route drops each before the AUV first comes within its reach (``auv_deadlines``), so the AUV
    hears the same fixes and the routed plan is predicted the same coverage; a trial without one
    costs nothing to find, so the search runs on those and routes its answer.
    """

    threshold: float  # the walk's max_error
    draw: int  # which of the seed's draws moved its drop points (0: the threshold search's own)
    walk: ErrorWalk | None
    usv: UsvRoute | None
    delay: int  # whole seconds: the AUV waits this long after the USV
    predicted: CoveragePrediction

    @property
    def calib(self) -> tuple[CalibrationPoint, ...]:
        return self.walk.points if self.walk is not None else ()

    @property
    def beacons(self) -> int:
        return len(self.calib)


# The search of the calibration threshold for a coverage target: trials at most, and the lowest
# threshold tried (a fix leaves some metres of error; below a few times that every step would want one).
TARGET_TRIALS = 8
MIN_THRESHOLD_M = 15.0
# Then other draws of the drop points' random moves, at a threshold this much higher each time one
# meets the target with fewer beacons (``_fewer_by_draws``).
OTHER_DRAWS = 6
DRAW_GROWTH = 1.1


def _fewest_for_target(trial: Callable[[float], _Trial], first: _Trial, target: float,
                       first_step: float) -> _Trial:
    """The largest calibration threshold (so the fewest beacons) below ``first``'s, which fails,
    whose predicted coverage meets ``target``.

    The coverage grows as the threshold falls (more, earlier fixes), smoothly in the
    logarithm of the threshold but not strictly (the drop points are random). So the
    threshold is searched by regula falsi on ``log(threshold)``: the first trial lowers it
    by ``first_step``; while nothing meets the target the secant through the last two
    extrapolates down (by ``first_step`` at least); once bracketed, the secant between the
    ends (Illinois: an end kept twice has its shortfall halved), kept inside the middle
    80 % of the bracket. It stops when the ends are one beacon or 2 % apart. A threshold
    asking for more than ``MAX_BEACONS`` counts as meeting it with no known margin (the
    answer lies above). When nothing tried meets it, the best coverage tried is returned.
    """
    def gap(t: _Trial) -> float:
        return t.predicted.share_of_planned - target

    hi = (math.log(first.threshold), gap(first), first.beacons)  # fails
    hi_kept = 0
    lo: tuple[float, float | None, float] | None = None  # meets: log threshold, gap (None: too many), beacons
    floor = math.log(MIN_THRESHOLD_M)
    best_met: _Trial | None = None
    best = first
    previous = hi
    u = hi[0] - first_step
    for _ in range(TARGET_TRIALS):
        u = max(u, floor)
        try:
            candidate = trial(math.exp(u))
        except PlanningError:
            lo = (u, None, math.inf)
        else:
            g = gap(candidate)
            if g >= 0.0:
                lo, best_met = (u, g, candidate.beacons), candidate
                if hi_kept >= 1:
                    hi = (hi[0], hi[1] / 2.0, hi[2])
                hi_kept += 1
            else:
                previous, hi, hi_kept = hi, (u, g, candidate.beacons), 0
                if candidate.predicted.covered_fraction > best.predicted.covered_fraction:
                    best = candidate
        if lo is None:  # not bracketed: extrapolate down the secant of the last two failures
            if u <= floor:
                break
            slope = (hi[1] - previous[1]) / (hi[0] - previous[0]) if hi[0] != previous[0] else 0.0
            step = -hi[1] / slope if slope < 0.0 else -math.inf
            u = hi[0] + max(min(step * 1.2, -first_step), -math.log(2.0))  # at most halving
            continue
        if hi[0] - lo[0] <= math.log(1.02) or lo[2] <= hi[2] + 1:
            break
        width = hi[0] - lo[0]
        if lo[1] is None:
            u = lo[0] + 0.5 * width
        else:
            u = lo[0] + width * lo[1] / (lo[1] - hi[1])
            u = min(max(u, lo[0] + 0.1 * width), hi[0] - 0.1 * width)
    return best_met if best_met is not None else best


def _fewer_by_draws(trial: Callable[[float, int], _Trial], found: _Trial, target: float, ceiling: float,
                    draws: int = OTHER_DRAWS) -> _Trial:
    """Fewer beacons than ``found`` (which meets ``target``), from other draws of the random moves.

    A drop point moves at random, up the track and across it, and the walk resumes from
    the moved fix, so one draw at a threshold may need a beacon or two more than another,
    and reach a different coverage (at the paper's 2000 m, 9 to 12 beacons at one threshold,
    covering 97.8 to 98.9 % of the plan's share). The threshold search runs on one draw,
    where the coverage changes with the threshold alone; then each of ``draws`` more
    draws is tried at a threshold ``DRAW_GROWTH`` above the best so far (at most
    ``ceiling``), and one that meets the target with fewer beacons, or as many and more
    coverage, becomes the best. Every draw is as random as the first: choosing among a
    few leaves the drop points no more predictable to an observer.
    """
    best = found
    for draw in range(1, draws + 1):
        try:
            candidate = trial(min(best.threshold * DRAW_GROWTH, ceiling), draw)
        except PlanningError:  # more beacons than the planner's bound: not fewer
            continue
        if candidate.predicted.share_of_planned >= target and (
                candidate.beacons < best.beacons or (candidate.beacons == best.beacons and
                                                     candidate.predicted.share_of_planned
                                                     > best.predicted.share_of_planned)):
            best = candidate
    return best


def _routed_for_target(trial: Callable[[float, bool, int], _Trial], algorithm1: float, target: float,
                       draws: int = OTHER_DRAWS) -> _Trial:
    """The fewest beacons whose routed plan is predicted to meet ``target`` (``_fewest_for_target``).

    The search runs on unrouted trials (beacons on the seabed from the start), then on other
    draws (``_fewer_by_draws``), and its answer is routed. That plan falls short only where the
    route could not drop a beacon where the walk put it (a drop squeezed against an obstacle,
    walked again with more room: ``trial``): the search then goes on from there on routed
    trials of the first draw, in steps of a tenth of the threshold.
    """
    first = trial(algorithm1, False, 0)
    found = first
    if first.predicted.share_of_planned < target:
        found = _fewest_for_target(lambda t: trial(t, False, 0), first, target, math.log(2.0))
    if found.predicted.share_of_planned < target:  # out of reach even unrouted: the best found
        return trial(found.threshold, True, found.draw)
    found = _fewer_by_draws(lambda t, draw: trial(t, False, draw), found, target, algorithm1, draws)
    routed = trial(found.threshold, True, found.draw)
    if routed.predicted.share_of_planned >= target:
        return routed
    return _fewest_for_target(lambda t: trial(t, True, 0), routed, target, math.log(1.0 / 0.9))


def check_options(scenario: Scenario, d_max: float, direction_deg: float | None, decoys: int | None,
                  seed: int = 0) -> None:
    """What a caller may pass besides a checked scenario, checked as the scenario reader checks it;
    and the lanes within the planner's bounds (a scenario may have been built in code)."""
    problem = usbl_reach_problem(d_max, scenario.water_depth_m, scenario.auv_depth_m)
    if problem:
        raise PlanningError(f"scenario {scenario.name}: d_max {problem}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise PlanningError(f"seed is {seed!r}, must be an integer >= 0")
    if decoys is not None and not 0 <= decoys <= MAX_DECOYS:
        raise PlanningError(f"decoys is {decoys}, must be in [0, {MAX_DECOYS}]")
    if direction_deg is not None and not math.isfinite(direction_deg):
        raise PlanningError(f"direction_deg must be a finite number, got {direction_deg}")
    problem = lane_bound_problem(scenario.target, scenario.lane_spacing_m)
    if problem:
        raise PlanningError(f"scenario {scenario.name}: sonar.swath_each_side_m and sonar.lane_overlap {problem}")


@contextmanager
def _cycles_uncollected() -> Iterator[None]:
    """Python's cyclic garbage collector paused (and restored as it was).

    A large plan allocates millions of small objects (geometries, segments, waypoints) and keeps
    hundreds of thousands alive, so the collector's full passes over them took a tenth of its time;
    what the planner leaves unreferenced is freed by reference counting all the same, and any
    cycles it makes are collected at the next pass after it.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


@_cycles_uncollected()
def make_plan(scenario: Scenario, seed: int = 0, d_max: float | None = None,
              use_beacons: bool = True, direction_deg: float | None = None,
              irregular: bool = True, decoys: int | None = None,
              progress: Callable[[str], None] | None = None) -> Plan:
    """Plan a scenario.

    ``seed`` drives every random choice (drop point offsets, the USV's order
    and decoys): the same seed gives the same plan. ``direction_deg`` fixes
    the sweep direction instead of choosing it; ``irregular=False`` leaves
    the drop points on the track (the naive plan); ``decoys`` sets the
    number of decoy stops on the USV route (default: the route's own choice).
    ``progress`` is told each stage and each trial of the beacon search, a line each.
    """
    say = progress if progress is not None else (lambda line: None)
    d_max = scenario.d_max_m if d_max is None else d_max
    check_options(scenario, d_max, direction_deg, decoys, seed)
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
    say(f"{len(coverage.lanes)} lanes at {math.degrees(coverage.direction):.1f} deg, {path.u[:, 0].sum() / 1000:.1f} "
        f"km of route, {len(path.u)} filter steps")
    dz = scenario.beacon_depth_m - scenario.auv_depth_m
    margin = scenario.obstacle_margin_m
    keep_outs = {False: keep_out(scenario.obstacles, margin),
                 # room for the USV to turn at the drop: a turning circle beyond the margin
                 True: keep_out(scenario.obstacles, margin + scenario.usv_turn_radius_m)
                 } if scenario.obstacles else None
    if keep_outs is not None:
        shapely.prepare(list(keep_outs.values()))

    def allowed_for(roomy: bool) -> Callable[[float, float], bool]:
        def allowed(x: float, y: float) -> bool:
            return keep_outs is None or not shapely.contains_xy(keep_outs[roomy], x, y)
        return allowed

    geometry = coverage_geometry(route, coverage.lanes, path, scenario.target, scenario.swath_each_side_m,
                                 coverage.spacing, coverage.direction, scenario.auv_speed_mps,
                                 scenario.filter_step_s)
    eq4 = scenario.prediction == "eq4"
    cap = None if eq4 else scenario.max_error_m
    target = scenario.coverage_target if use_beacons and not eq4 and scenario.coverage_target > 0.0 else None
    model = StepModel.of(params, path.theta, path.u)  # once: every walk and recursion of the path steps by it
    predictor = pass_predictor(geometry, path, params, scenario.initial_covariance(), model)

    deadlines: dict[tuple[CalibrationPoint, ...], list[float]] = {}  # the routed trials' (and so the plan's)

    def auv_deadlines(calib: tuple[CalibrationPoint, ...]) -> list[float]:
        """When each beacon must be on the seabed, in the AUV's clock (the USV's is shifted by the delay):
        a margin before the AUV first comes within its reach. Algorithm 1 needs it by the fix it was
        placed for; but the AUV passes within reach earlier, on the lanes before, and a pass before
        the drop hears nothing (at 2000 m that was 0.5 points of coverage, a dozen more beacons)."""
        if calib not in deadlines:
            first = first_in_reach(path, np.array([(c.x, c.y) for c in calib]).reshape(-1, 2), dz, d_max)
            deadlines[calib] = [min(c.time_s, float(path.time[f]) if f >= 0 else math.inf)
                                - scenario.deadline_margin_s for c, f in zip(calib, first, strict=True)]
        return deadlines[calib]

    walks: dict[tuple[float, bool, int], ErrorWalk | None] = {}

    def walk_at(threshold: float, roomy: bool = False, draw: int = 0) -> ErrorWalk | None:
        if (threshold, roomy, draw) not in walks:
            walks[(threshold, roomy, draw)] = place_calibration_points(
                path, params, scenario.initial_covariance(), d_max, scenario.eta, dz,
                rng=np.random.default_rng([seed, 0] if draw == 0 else [seed, 0, draw]) if irregular else None,
                allowed=allowed_for(roomy), max_error=threshold, max_points=MAX_BEACONS,
                prediction=scenario.prediction, model=model) if use_beacons else None
        return walks[(threshold, roomy, draw)]

    def usv_route_for(calib: tuple[CalibrationPoint, ...]) -> UsvRoute:
        return plan_usv_route(scenario.usv_start, [(c.x, c.y) for c in calib], auv_deadlines(calib),
                              scenario.obstacles, margin, scenario.usv_speed_mps, scenario.usv_turn_radius_m,
                              np.random.default_rng([seed, 1]), decoys)

    def trial(threshold: float, routed: bool = True, draw: int = 0) -> _Trial:
        """The walk at ``threshold`` (the seed's ``draw``), its USV route (``routed``), its predicted coverage."""
        walk = walk_at(threshold, draw=draw)
        calib = walk.points if walk is not None else ()
        usv, delay, on_seabed = None, 0, np.zeros(len(calib))
        if routed:
            try:
                usv = usv_route_for(calib)
            except UsvRouteError:
                # a drop squeezed against an obstacle (a narrow channel): the walk again, every drop
                # with a turning circle's room beyond the margin; if the route still fails, it says where
                walk = walk_at(threshold, roomy=True, draw=draw)
                calib = walk.points if walk is not None else ()
                usv = usv_route_for(calib)
            delay = math.ceil(usv.delay_s)
            on_seabed = np.array([(usv.arrival_s[k] - delay) / scenario.filter_step_s for k in range(len(calib))])
        field = BeaconField(np.array([(c.x, c.y) for c in calib]).reshape(-1, 2), dz, on_seabed, d_max)
        found = _Trial(threshold, draw, walk, usv, delay, predict_coverage(geometry, predictor.covariances(field)))
        say(f"threshold {threshold:.1f} m" + (f", draw {draw}" if draw else "") + (", routed" if routed else "")
            + f": {found.beacons} beacons, predicted {found.predicted.share_of_planned:.4f} of the planned coverage"
            + (f" (target {target:g})" if target is not None else ""))
        return found

    algorithm1 = calibration_threshold(d_max, scenario.eta, cap)
    if target is None:
        chosen = trial(algorithm1)
    else:
        # drop points on the track (irregular=False) are the same in every draw
        chosen = _routed_for_target(trial, algorithm1, target, OTHER_DRAWS if irregular else 0)
    assert chosen.usv is not None
    walk, calib, usv, delay, predicted = chosen.walk, chosen.calib, chosen.usv, chosen.delay, chosen.predicted
    threshold_used = min(chosen.threshold, algorithm1)
    placed_by = ("coverage" if threshold_used < algorithm1 - 1e-9
                 else "max_error" if cap is not None and cap < scenario.eta * d_max else "range")

    due = auv_deadlines(calib)
    beacons = []
    for k, c in enumerate(calib):
        lat, lon = frame.to_geo(c.x, c.y)
        beacons.append(PlannedBeacon(
            beacon_id=k + 1, x=c.x, y=c.y, lat=lat, lon=lon, depth=scenario.beacon_depth_m,
            planned_time_s=c.time_s, deadline_s=due[k] + delay, usv_arrival_s=usv.arrival_s[k],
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
                     else predict_radius(path, params, scenario.initial_covariance(), model))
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
        predicted_time_s=tuple(path.time[::keep].tolist()),
        predicted_radius_m=tuple(radius[::keep].tolist()),
        predicted_radius_no_fix_m=tuple(radius_no_fix[::keep].tolist()),
        filter_params=asdict(params),
        initial_position_sigma_m=scenario.initial_position_sigma_m,
        initial_heading_sigma_deg=scenario.initial_heading_sigma_deg,
        concealment_score=concealment.score, naive_concealment_score=naive_concealment.score,
        concealment_by_reconstruction=concealment.by_reconstruction,
        sensor_grades=asdict(scenario.sensors),
    )
