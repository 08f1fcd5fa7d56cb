"""The USV's drop route: deadlines, continuous heading within the turn radius, clearance, seeded randomness."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, MultiPoint, Point, Polygon, box

from gateway.planning import usv_route
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from gateway.planning.transit import Point2, Transits
from gateway.planning.usv_curves import (
    CHECK_SPACING_M,
    MIN_CURVE_M,
    Cubic,
    Line,
    UsvRouteError,
    _keeps_clear,
    clearance_tolerance,
    corner_cut,
    even_points,
    even_samples,
    leg_margin,
    segment_curvature,
    segment_heading,
    segment_length,
    segment_point,
)
from gateway.planning.usv_route import (
    DELAY_SLACK_S,
    LENGTH_SLACK,
    MOVES_PER_STOP,
    UsvRoute,
    _random_order,
    plan_usv_route,
)

T = np.linspace(0.0, 1.0, 2001)
SPEED = 5.0


def _route(drops: list[Point2], deadlines: list[float] | None = None, obstacles: tuple[Polygon, ...] = (),
           margin: float = 50.0, turn_radius: float = 15.0, seed: int = 0, start: Point2 = (0.0, 0.0),
           decoys: int | None = None) -> UsvRoute:
    deadlines = [1e6] * len(drops) if deadlines is None else deadlines
    return plan_usv_route(start, drops, deadlines, obstacles, margin, SPEED, turn_radius,
                          np.random.default_rng(seed), decoys)


def _polyline_length(points: tuple[Point2, ...]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def check_route(route: UsvRoute, start: Point2, drops: list[Point2], deadlines: list[float],
                obstacles: tuple[Polygon, ...], margin: float, turn_radius: float) -> None:
    """Every property the route promises, checked from its own segments and points."""
    # it starts and ends at home and passes exactly through every drop and decoy
    assert route.points[0] == start and route.points[-1] == start
    assert sorted(route.order) == list(range(len(drops)))
    for k, drop in enumerate(drops):
        assert route.points[route.drop_after[k]] == drop
    for j, decoy in enumerate(route.decoys):
        assert route.points[route.decoy_after[j]] == decoy
    # stops come in the visiting order along the points
    stops = sorted([*((route.drop_after[k], ("drop", k)) for k in route.order),
                    *((i, ("decoy", j)) for j, i in enumerate(route.decoy_after))])
    assert [s for _, s in stops if s[0] == "drop"] == [("drop", k) for k in route.order]
    assert [s for _, s in stops if s[0] == "decoy"] == [("decoy", j) for j in range(len(route.decoys))]

    # timing: the waypoint polyline at the USV's speed; each beacon in before its deadline once the
    # AUV waits delay_s, and the randomised order costs at most the slack beyond the deadline order
    for k in range(len(drops)):
        assert route.arrival_s[k] == pytest.approx(_polyline_length(route.points[:route.drop_after[k] + 1]) / SPEED)
    assert route.delay_s == pytest.approx(max([0.0] + [a - d for a, d in zip(route.arrival_s, deadlines,
                                                                              strict=True)]))
    assert all(a <= d + route.delay_s + 1e-9 for a, d in zip(route.arrival_s, deadlines, strict=True))
    if route.deadline_order_delay_s is None:  # the deadline order was not built: the random one was within the slack
        assert route.delay_s <= DELAY_SLACK_S
    else:
        assert route.delay_s <= route.deadline_order_delay_s + DELAY_SLACK_S + 1e-9
    assert route.length_m == pytest.approx(_polyline_length(route.points))

    if not route.segments:
        assert route.points == (start,)
        return
    # the segments join end to end with a continuous heading, from home to home
    segs = route.segments
    assert segs[0].p0 == start
    end = segs[-1].p1 if isinstance(segs[-1], Line) else segs[-1].p3
    assert end == start
    for a, b in itertools.pairwise(segs):
        a_end = a.p1 if isinstance(a, Line) else a.p3
        assert math.dist(a_end, b.p0) < 1e-6
        jump = _wrap(float(segment_heading(b, np.array([0.0]))[0] - segment_heading(a, np.array([1.0]))[0]))
        # continuous, but for corners too small to draw as curves; a boat that turns on the spot has corners
        assert abs(jump) <= 2.0 * MIN_CURVE_M / turn_radius + 1e-9 if turn_radius > 0.0 else True
    # within the turn radius everywhere
    if turn_radius > 0.0:
        for seg in segs:
            if isinstance(seg, Cubic):
                assert np.abs(segment_curvature(seg, T)).max() <= 1.0 / turn_radius * (1.0 + 1e-9)
    else:
        assert all(isinstance(seg, Line) for seg in segs)
    # clear of every obstacle by the margin (less shapely's polygon chords)
    floor = margin - clearance_tolerance(margin)
    for seg in segs:
        geom = LineString([seg.p0, seg.p1] if isinstance(seg, Line) else segment_point(seg, T))
        assert all(o.distance(geom) >= floor for o in obstacles), seg
    # and so do the waypoints
    for p in route.points:
        assert all(o.distance(Point(p)) >= floor for o in obstacles)


# --------------------------------------------------------------------------
# fixed cases

DROPS: list[Point2] = [(300.0, 200.0), (600.0, 500.0), (900.0, 300.0), (400.0, 700.0), (1200.0, 900.0)]
OBSTACLES = (box(400.0, 300.0, 500.0, 420.0), Polygon([(700.0, 100.0), (800.0, 150.0), (760.0, 250.0)]))


def test_open_water_route_with_generous_deadlines_needs_no_delay() -> None:
    deadlines = [5000.0] * len(DROPS)
    route = _route(DROPS, deadlines)
    check_route(route, (0.0, 0.0), DROPS, deadlines, (), 50.0, 15.0)
    assert route.delay_s == 0.0
    assert all(a <= d for a, d in zip(route.arrival_s, deadlines, strict=True))
    assert len(route.decoys) == 3  # about half the drops
    assert any(isinstance(s, Cubic) for s in route.segments)
    assert len(_route(DROPS[:1]).decoys) == 1  # at least one
    assert _route(DROPS, decoys=0).decoys == ()
    # the decoys lie about the drops, not far out
    xs, ys = zip(*[(0.0, 0.0), *DROPS], strict=True)
    grow = 0.5 * math.dist((min(xs), min(ys)), (max(xs), max(ys)))
    assert all(min(xs) - grow <= x <= max(xs) + grow and min(ys) - grow <= y <= max(ys) + grow
               for x, y in route.decoys)


def test_route_among_obstacles() -> None:
    deadlines = [600.0, 900.0, 1200.0, 1500.0, 1800.0]
    route = _route(DROPS, deadlines, OBSTACLES, seed=2)
    check_route(route, (0.0, 0.0), DROPS, deadlines, OBSTACLES, 50.0, 15.0)
    # the legs keep the wider leg margin wherever the stops allow it
    wide = leg_margin(50.0, 15.0)
    lines = [LineString([s.p0, s.p1]) for s in route.segments if isinstance(s, Line)]
    assert min(o.distance(line) for o in OBSTACLES for line in lines) >= wide - clearance_tolerance(wide)


def test_far_start_delays_the_auv_and_the_order_stays_near_the_deadline_order() -> None:
    """The USV starts 3 km away with tight deadlines: the AUV must wait, and no more than the slack."""
    deadlines = [100.0, 160.0, 220.0, 280.0, 340.0]
    start = (-3000.0, -1000.0)
    for seed in range(4):
        route = _route(DROPS, deadlines, OBSTACLES, start=start, seed=seed)
        check_route(route, start, DROPS, deadlines, OBSTACLES, 50.0, 15.0)
        assert route.delay_s > 0.0


def test_reversal_at_a_stop_passes_through_it() -> None:
    """Out to a single drop and straight back: the route turns round at the drop, through it."""
    drops: list[Point2] = [(800.0, 0.0)]
    route = _route(drops, decoys=0)
    check_route(route, (0.0, 0.0), drops, [1e6], (), 50.0, 15.0)
    # the USV crosses the drop across the line out and back
    here = next(i for i, s in enumerate(route.segments) if (s.p1 if isinstance(s, Line) else s.p3) == drops[0])
    heading = float(segment_heading(route.segments[here], np.array([1.0]))[0])
    assert abs(abs(heading) - math.pi / 2) < 1e-6
    # the loop stays within a few turn radii of the drop
    far = max(math.dist(p, drops[0]) for p in route.points if p[0] > 700.0)
    assert far < 8.0 * 15.0


def test_drop_on_the_margin_of_an_obstacle() -> None:
    """A drop exactly ``margin`` from an obstacle's edge (where the AUV's transit hugs it)."""
    obstacle = box(400.0, -300.0, 600.0, 300.0)
    for drop in [(350.0, 0.0), (500.0, 350.0), (650.0, -100.0)]:
        drops: list[Point2] = [drop, (1000.0, 600.0)]
        route = _route(drops, obstacles=(obstacle,), decoys=0)
        check_route(route, (0.0, 0.0), drops, [1e6, 1e6], (obstacle,), 50.0, 15.0)


def test_dead_end_at_an_obstacle() -> None:
    """Straight at an obstacle's face to a drop on its margin and back: the USV crosses it along the face."""
    obstacle = box(400.0, -300.0, 600.0, 300.0)
    drops: list[Point2] = [(350.0, 0.0)]
    route = _route(drops, obstacles=(obstacle,), decoys=0)
    check_route(route, (0.0, 0.0), drops, [1e6], (obstacle,), 50.0, 15.0)
    (here,) = [i for i, s in enumerate(route.segments) if (s.p1 if isinstance(s, Line) else s.p3) == drops[0]]
    heading = float(segment_heading(route.segments[here], np.array([1.0]))[0])
    assert abs(abs(heading) - math.pi / 2) < 1e-6  # along the face (y), not into it (x)


@pytest.mark.parametrize("drops", [
    [(0.0, 1.0)],  # a metre from home: out and back on a loop
    [(300.0, 300.0), (310.0, 300.0), (300.0, 312.0), (290.0, 295.0)],  # a tight cluster
])
def test_stops_close_together_in_open_water(drops: list[Point2]) -> None:
    for seed in range(3):
        route = _route(drops, seed=seed)
        check_route(route, (0.0, 0.0), drops, [1e6] * len(drops), (), 50.0, 15.0)


def test_same_seed_same_route_and_different_seeds_differ() -> None:
    a, b = _route(DROPS, seed=7), _route(DROPS, seed=7)
    assert a == b
    orders = {_route(DROPS, seed=s, decoys=0).order for s in range(8)}
    assert len(orders) > 1  # the deadlines leave room, so the order is random
    decoys = {_route(DROPS, seed=s).decoys for s in range(4)}
    assert len(decoys) == 4


def test_tight_deadlines_leave_no_freedom() -> None:
    """Deadlines just met in deadline order, no slack: every seed keeps that order."""
    drops: list[Point2] = [(500.0, 0.0), (1000.0, 0.0), (1500.0, 0.0)]
    route = _route(drops, [100.0, 200.0, 300.0], decoys=0)
    assert route.order == (0, 1, 2)
    deadlines = list(route.arrival_s)
    for seed in range(4):
        r = plan_usv_route((0.0, 0.0), drops, deadlines, (), 50.0, SPEED, 15.0, np.random.default_rng(seed), 0,
                           slack_s=0.0)
        assert r.order == (0, 1, 2)
        assert r.delay_s == pytest.approx(0.0, abs=1e-6)


def test_no_drops_no_route() -> None:
    route = _route([])
    assert route.points == ((0.0, 0.0),) and route.decoys == () and route.segments == ()
    assert route.delay_s == 0.0 and route.length_m == 0.0


def test_zero_turn_radius_gives_the_straight_legs() -> None:
    route = _route(DROPS, obstacles=OBSTACLES, turn_radius=0.0)
    check_route(route, (0.0, 0.0), DROPS, [1e6] * len(DROPS), OBSTACLES, 50.0, 0.0)


def test_bad_inputs_are_named() -> None:
    with pytest.raises(UsvRouteError, match="drop 1"):
        _route([(100.0, 100.0), (450.0, 360.0)], obstacles=OBSTACLES)
    with pytest.raises(UsvRouteError, match="deadlines"):
        plan_usv_route((0.0, 0.0), DROPS, [1.0], (), 50.0, SPEED, 15.0, np.random.default_rng(0))


# --------------------------------------------------------------------------
# generated cases

coordinate = st.floats(0.0, 2000.0, allow_nan=False)
point = st.tuples(coordinate, coordinate)


@st.composite
def convex_obstacle(draw: st.DrawFn) -> Polygon:
    cx, cy = draw(point)
    radius = draw(st.floats(20.0, 250.0))
    angles = draw(st.lists(st.floats(0.0, 2.0 * math.pi), min_size=3, max_size=8, unique=True))
    hull = MultiPoint([(cx + radius * math.cos(a), cy + radius * math.sin(a)) for a in angles]).convex_hull
    assume(isinstance(hull, Polygon) and hull.area > 100.0)
    return hull


@st.composite
def scenario(draw: st.DrawFn) -> tuple[Point2, list[Point2], list[float], tuple[Polygon, ...], float, float, int]:
    """Random drops, some squeezed against an obstacle's margin, among a few convex obstacles.

    Within the documented domain: obstacles far enough apart for the USV to
    turn between them, stops a few turn radii apart (closer stops are fine
    in open water, see the fixed cases, but may find no room against an
    obstacle).

    Turning between two obstacles takes both their leg margins plus a turning
    circle's diameter. The filter once counted one margin and one radius, so
    two obstacles' margins could overlap and close a pocket that no USV can
    get into or out of: see the issue-16 example below.
    """
    turn_radius = draw(st.floats(5.0, 40.0))
    margin = draw(st.floats(5.0, 80.0))
    obstacles = tuple(draw(st.lists(convex_obstacle(), max_size=3)))
    gap = 2.0 * (leg_margin(margin, turn_radius) + turn_radius)
    assume(all(a.distance(b) > gap for a, b in itertools.combinations(obstacles, 2)))

    def clear(p: Point2) -> bool:
        return all(o.distance(Point(p)) >= margin for o in obstacles)

    start = draw(point.filter(clear))
    drops: list[Point2] = []
    for _ in range(draw(st.integers(1, 7))):
        hug = draw(st.booleans())
        if obstacles and hug:  # on an obstacle's margin, where the AUV's transits run
            o = obstacles[draw(st.integers(0, len(obstacles) - 1))]
            q = o.exterior.interpolate(draw(st.floats(0.0, 1.0)), normalized=True)
            away = np.array([q.x - o.centroid.x, q.y - o.centroid.y])
            p = np.array([q.x, q.y]) + away / np.hypot(*away) * (margin + draw(st.floats(0.0, 3.0)))
            drop = (float(p[0]), float(p[1]))
        else:
            drop = draw(point)
        if clear(drop) and all(math.dist(drop, q) >= 4.0 * turn_radius for q in [start, *drops]):
            drops.append(drop)
    assume(drops)
    deadlines = draw(st.lists(st.floats(0.0, 3000.0), min_size=len(drops), max_size=len(drops)))
    return start, drops, deadlines, obstacles, margin, turn_radius, draw(st.integers(0, 2**32 - 1))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scenario())
def test_generated_routes_keep_every_promise(
        case: tuple[Point2, list[Point2], list[float], tuple[Polygon, ...], float, float, int]) -> None:
    start, drops, deadlines, obstacles, margin, turn_radius, seed = case
    route = plan_usv_route(start, drops, deadlines, obstacles, margin, SPEED, turn_radius,
                           np.random.default_rng(seed))
    check_route(route, start, drops, deadlines, obstacles, margin, turn_radius)
    assert route == plan_usv_route(start, drops, deadlines, obstacles, margin, SPEED, turn_radius,
                                   np.random.default_rng(seed))


@pytest.mark.parametrize(("name", "d_max"), [("quick", 60.0), ("paper", 300.0)])
def test_routes_of_the_shipped_scenarios_keep_every_promise(name: str, d_max: float) -> None:
    sc = load_scenario(name)
    plan = make_plan(sc, seed=0, d_max=d_max)
    assert len(plan.beacons) >= 2
    drops = [(b.x, b.y) for b in plan.beacons]
    deadlines = [b.planned_time_s - sc.deadline_margin_s for b in plan.beacons]
    route = plan_usv_route(sc.usv_start, drops, deadlines, sc.obstacles, sc.obstacle_margin_m, SPEED,
                           sc.usv_turn_radius_m, np.random.default_rng(0))
    check_route(route, sc.usv_start, drops, deadlines, sc.obstacles, sc.obstacle_margin_m, sc.usv_turn_radius_m)


# --------------------------------------------------------------------------
# corners that barely turn (issue 16: the generated example that failed)


def test_a_corner_that_barely_turns_is_cut_by_almost_nothing() -> None:
    """The handle table starts at 1 deg; below half a degree the corner used its entry 0, never
    computed (a zero handle): an infinite cut, so a route through near-collinear stops either had
    no room to smooth or came out as NaN. The cut must shrink with the deflection."""
    cuts = [corner_cut(math.radians(deg), 15.0) for deg in (1e-7, 0.01, 0.3, 0.49, 0.51, 1.0, 5.0)]
    assert all(math.isfinite(c) for c in cuts)
    assert cuts == sorted(cuts) and cuts[0] < 1e-6
    assert cuts[3] == pytest.approx(cuts[4] * 0.49 / 0.51, rel=0.05)  # no jump at half a degree


def test_generated_near_collinear_stops_give_a_finite_route() -> None:
    """The example hypothesis found: start, a drop and another drop almost on one line (the start's
    and a drop's east coordinates are subnormal floats, so the route deflects by 1e-9 rad there)."""
    start = (0.0, 2.6999276835412664e-225)
    drops = [(1e-06, 1853.026946509925), (1306.5516891535565, 0.9), (1.1125369292536007e-308, 973.8245931637375)]
    deadlines = [2.069501061685778e-234, 1288.6402044055997, 203.70190950339565]
    margin, turn_radius, seed = 20.322364600500272, 21.98175943268404, 5
    route = plan_usv_route(start, drops, deadlines, (), margin, SPEED, turn_radius, np.random.default_rng(seed))
    assert math.isfinite(route.length_m)
    check_route(route, start, drops, deadlines, (), margin, turn_radius)


ISSUE_16_START: Point2 = (198.59603195510596, 0.864074360037659)
ISSUE_16_DROPS: list[Point2] = [(1178.9250347300183, 1009.2346142390778), (1544.048439086816, 708.8643245113419),
                                (1815.3158059090754, 0.04766834413854655), (721.9593789719336, 1660.9302771827865),
                                (0.0, 0.0)]
ISSUE_16_MARGIN, ISSUE_16_TURN_RADIUS = 61.21701567992264, 30.778898509670416


def _issue_16_obstacles() -> tuple[Polygon, ...]:
    from shapely import wkt

    return tuple(wkt.loads(w) for w in (
        "POLYGON ((1459.3347256624786 684.817573361873, 1448.2606277408313 685.0191280966775, "
        "1313.6060739743716 810.7320833743306, 1459.3347256624786 684.817573361873))",
        "POLYGON ((1558.758737750008 768.5451516657602, 1546.806593722545 770.4817036395691, "
        "1478.2418496831142 1205.264565059947, 1511.1833092294855 1220.0552982727374, "
        "1823.8320900875358 1000.1139705659556, 1558.758737750008 768.5451516657602))",
        "POLYGON ((790.0391378063604 1358.4906812899644, 743.6510565966327 1472.808730587811, "
        "781.0780468590702 1458.4277277029526, 806.9694382602415 1412.832673032967, "
        "807.5055774682744 1404.2656181810987, 807.1970186168564 1397.7609901679618, "
        "795.7326969180613 1365.8032726122958, 790.0391378063604 1358.4906812899644))"))


def test_generated_drop_between_two_overlapping_obstacle_margins_has_no_route() -> None:
    """Issue 16: the property test once generated a drop in a corner that no USV can get through.

    The drop lies 5 cm outside the second obstacle's margin, where that
    margin is straight, so the USV must cross it along the margin. Either
    way along it, the USV comes from or goes on into the corner where that
    margin meets the first obstacle's (the obstacles are 122.43 m apart,
    their margins 2 x 61.22 m), too tight to turn in within the radius;
    only shapely's chord allowance (clearance_tolerance) leaves a 16 cm slot
    between them. The generator now keeps obstacles far enough apart for
    the USV to turn between them, as documented. Here the route is
    impossible and says where; with the obstacles as far apart as the
    generator asks, the same drop is routed.
    """
    from shapely import affinity
    from shapely.ops import nearest_points

    obstacles = _issue_16_obstacles()
    deadlines = [0.0] * len(ISSUE_16_DROPS)
    margin, turn_radius = ISSUE_16_MARGIN, ISSUE_16_TURN_RADIUS
    assert obstacles[0].distance(obstacles[1]) < 2.0 * margin
    with pytest.raises(UsvRouteError, match=r"no room to smooth the USV's stop at \(1544\.0, 708\.9\)"):
        plan_usv_route(ISSUE_16_START, ISSUE_16_DROPS, deadlines, obstacles, margin, SPEED, turn_radius,
                       np.random.default_rng(0))

    # the first obstacle moved straight away from the second to the generator's gap
    gap = 2.0 * (leg_margin(margin, turn_radius) + turn_radius)
    a, b = nearest_points(obstacles[0], obstacles[1])
    away = np.array([a.x - b.x, a.y - b.y])
    shift = (gap - obstacles[0].distance(obstacles[1])) * away / np.hypot(*away)
    moved = (affinity.translate(obstacles[0], float(shift[0]), float(shift[1])), *obstacles[1:])
    assert moved[0].distance(moved[1]) == pytest.approx(gap)
    route = plan_usv_route(ISSUE_16_START, ISSUE_16_DROPS, deadlines, moved, margin, SPEED, turn_radius,
                           np.random.default_rng(0))
    check_route(route, ISSUE_16_START, ISSUE_16_DROPS, deadlines, moved, margin, turn_radius)


# --------------------------------------------------------------------------
# the fast paths, held to the plain computations they replace


def _reference_order(base: list[int], dist: np.ndarray, deadlines: np.ndarray, speed: float,
                     rng: np.random.Generator, slack_s: float) -> list[int]:
    """The random walk in plain Python, one relocation at a time (as ``_random_order`` was)."""
    rows, due = dist.tolist(), deadlines.tolist()

    def estimate(seq: list[int]) -> tuple[float, float]:
        here, travelled, delay = 0, 0.0, 0.0
        for stop in seq:
            travelled += rows[here][stop]
            delay = max(delay, travelled / speed - due[stop - 1])
            here = stop
        return delay, travelled + rows[here][0]

    base_delay, base_length = estimate(base)
    seq = list(base)
    if len(seq) < 2:
        return seq
    for _ in range(MOVES_PER_STOP * len(seq)):
        i, j = rng.integers(len(seq), size=2).tolist()
        if i == j:
            continue
        cand = list(seq)
        cand.insert(j, cand.pop(i))
        delay, length = estimate(cand)
        if delay <= base_delay + slack_s + 1e-9 and length <= base_length * (1.0 + LENGTH_SLACK) + 1e-9:
            seq = cand
    return seq


@pytest.mark.parametrize("seed", range(12))
def test_the_compiled_random_walk_is_the_plain_one(seed: int) -> None:
    """Same orders and the same draws from the generator, on tight and loose deadlines."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 40))
    pts = rng.uniform(-2000.0, 2000.0, size=(n + 1, 2))
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    deadlines = np.append(rng.uniform(0.0, 400.0 * (seed % 3), size=n - n // 3), np.full(n // 3, math.inf))
    base = [int(k) for k in rng.permutation(np.arange(1, n + 1))]
    mine, theirs = np.random.default_rng([seed, 1]), np.random.default_rng([seed, 1])
    assert _random_order(base, dist, deadlines, SPEED, mine, 30.0) == _reference_order(
        base, dist, deadlines, SPEED, theirs, 30.0)
    assert mine.bit_generator.state == theirs.bit_generator.state


def _obstacles(rng: np.random.Generator) -> tuple[Polygon, ...]:
    """A convex and a concave obstacle, at random."""
    square = box(*rng.uniform(-300.0, -100.0, size=2), *rng.uniform(0.0, 200.0, size=2))
    x, y = rng.uniform(200.0, 400.0, size=2)
    notch = Polygon([(x, y), (x + 300.0, y), (x + 300.0, y + 200.0), (x + 150.0, y + 40.0), (x, y + 200.0)])
    return square, notch


@pytest.mark.parametrize("margin", [0.0, 0.012, 20.0, 60.0])
def test_the_visibility_prefilter_changes_no_answer(margin: float) -> None:
    """``visible_many`` against the keep-outs tested one segment at a time (the polygons round and in
    them are in place, so the prefilter is what is tested)."""
    rng = np.random.default_rng(int(margin * 1000))
    transits = Transits(_obstacles(rng), margin)
    assert all(bracket is not None for bracket in transits._brackets)
    # segments from everywhere, many of them grazing the keep-outs (ends on and near the rings)
    ends = np.concatenate([rng.uniform(-500.0, 900.0, size=(3000, 2)), np.asarray(transits.nodes),
                           np.asarray(transits.nodes) + rng.normal(0.0, 0.02, size=(len(transits.nodes), 2))])
    a, b = ends[rng.integers(len(ends), size=20000)], ends[rng.integers(len(ends), size=20000)]
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    blocked = np.zeros(len(a), dtype=bool)
    for k in transits._inside:
        blocked |= shapely.intersects(lines, k)
    assert 0 < blocked.sum() < len(a)
    assert np.array_equal(transits.visible_many(a, b), ~blocked)


def _reference_keeps_clear(segments: list[Line | Cubic], obstacles: tuple[Polygon, ...], floor: float,
                           turn_radius: float) -> bool:
    """``_keeps_clear`` without its boxes: every segment (cubics sampled the same way) measured."""
    sag = CHECK_SPACING_M**2 / (8.0 * turn_radius)
    for seg in segments:
        if isinstance(seg, Line):
            path, need = LineString([seg.p0, seg.p1]), floor
        else:
            n = max(2, math.ceil(segment_length(seg) / CHECK_SPACING_M))
            path, need = LineString(even_points(seg, n)), floor + sag
        if any(o.distance(path) < need for o in obstacles):
            return False
    return True


def test_the_clearance_check_skips_only_what_is_far() -> None:
    rng = np.random.default_rng(3)
    obstacles = _obstacles(rng)
    answers = []
    for _ in range(400):
        p = rng.uniform(-500.0, 900.0, size=2)
        size = rng.uniform(1.0, 80.0)
        segments: list[Line | Cubic] = [
            Cubic(*(tuple(map(float, q)) for q in p + rng.normal(0.0, size, size=(4, 2)))),
            Line(tuple(map(float, p)), tuple(map(float, p + rng.normal(0.0, size, size=2))))]
        floor = float(rng.uniform(0.0, 60.0))
        answers.append(_keeps_clear(segments, obstacles, floor, 15.0))
        assert answers[-1] == _reference_keeps_clear(segments, obstacles, floor, 15.0)
    assert 0 < sum(answers) < len(answers)


def test_waypoint_samples_are_each_cubics_own() -> None:
    rng = np.random.default_rng(4)
    cubics = [Cubic(*(tuple(map(float, q)) for q in rng.uniform(-1.0, 1.0, size=2) * 1e4
                      + rng.normal(0.0, rng.uniform(0.01, 300.0), size=(4, 2)))) for _ in range(300)]
    for cubic, points in zip(cubics, even_samples(cubics, 7.5), strict=True):
        n = max(2, math.ceil(segment_length(cubic) / 7.5))
        assert points == [(float(x), float(y)) for x, y in even_points(cubic, n)]
    assert even_samples([], 7.5) == []


@pytest.mark.parametrize(("random_delay", "deadline_delay", "chosen", "reported", "built"), [
    (30.0, 500.0, "random", None, ["random"]),  # within the slack of any: the deadline order is not built
    (400.0, 380.0, "random", 380.0, ["random", "deadline"]),  # within the slack of the deadline order's
    (500.0, 380.0, "deadline", 380.0, ["random", "deadline"]),  # beyond it
    (None, 380.0, "deadline", 380.0, ["random", "deadline"]),  # the random order cannot be smoothed
    (400.0, None, "random", math.inf, ["random", "deadline"]),  # nor the deadline order
])
def test_the_order_is_chosen_by_the_delays_of_the_orders_built(random_delay: float | None,
                                                               deadline_delay: float | None, chosen: str,
                                                               reported: float | None, built: list[str]) -> None:
    """``_choose_order`` on stand-in routes (one stop, deadline 0, the slack 60 s): which order is
    flown, the deadline order's delay reported, which orders were built (each costs a smoothing)."""
    base, shuffled = [1, 2], [2, 1]
    delays = {"deadline": deadline_delay, "random": random_delay}
    asked: list[str] = []

    def build(seq: list[int]) -> usv_route._Built:
        name = "deadline" if seq == base else "random"
        asked.append(name)
        if delays[name] is None:
            raise UsvRouteError(f"the {name} order squeezes against an obstacle")
        return usv_route._Built([], [], [0], [float(delays[name])])  # type: ignore[arg-type]

    visit, route, deadline_order_delay = usv_route._choose_order(base, shuffled, build, [0.0], 60.0)
    assert visit == (base if chosen == "deadline" else shuffled)
    assert route.arrival_s == [delays[chosen]]
    assert deadline_order_delay == reported
    assert asked == built


def test_the_order_fails_only_when_neither_can_be_built() -> None:
    def build(seq: list[int]) -> usv_route._Built:
        raise UsvRouteError(f"order {seq} squeezes against an obstacle")

    with pytest.raises(UsvRouteError, match=r"order \[1, 2\]"):
        usv_route._choose_order([1, 2], [2, 1], build, [0.0], 60.0)
    with pytest.raises(UsvRouteError, match=r"order \[1, 2\]"):  # one order: built once
        usv_route._choose_order([1, 2], [1, 2], build, [0.0], 60.0)
