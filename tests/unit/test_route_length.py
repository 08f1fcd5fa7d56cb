"""The shortest complete route: lanes placed against the edges, pieces ordered as a GTSP, contours
only where lanes leave water dark; checked with shapely on the issue's square and on generated areas."""

from __future__ import annotations

import copy
import itertools
import math
import time
import tomllib
from importlib import resources
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import unary_union

from gateway.planning import sweep_order
from gateway.planning.lane_offsets import edge_windows, lane_offsets
from gateway.planning.lanes import free_area, route_lower_bound
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Scenario, load_scenario, parse_scenario
from gateway.planning.sweep_order import improve, joins_lower_bound, tour_length

# Issue 14's second, as what a generated plan costs its thread in CPU time once the process has loaded
# the compiled code: the planner runs on the calling thread alone, so that does not grow with whatever
# else the machine runs (these plans take 0.1 to 0.25 s of it). The wall clock is bounded only against
# a hang: on a loaded machine it is not the planner's to keep.
PLAN_CPU_BOUND_S = 1.0
PLAN_TIME_BOUND_S = 10.0
# The best route this planner finds on the square (the issue asks 675 km: see the README).
SQUARE_ROUTE_BOUND_KM = 678.0
# Share of the free area a generated plan may leave dark: slivers in the target's acute corners,
# where no lane's square end and no contour pass reaches.
DARK_SHARE = 2e-3


def _swept(plan: Plan, swath: float) -> Any:
    """What the sonar sweeps: each chain of swept legs with its swath turning at the joints (round
    joins: the ping lines fan round the outside of a corner, as the coverage painting counts them),
    square at its ends."""
    return unary_union([LineString(chain).buffer(swath, cap_style="flat", join_style="round")
                        for chain in plan.swept_chains()])


@pytest.fixture(scope="module")
def square() -> tuple[Scenario, Plan]:
    sc = load_scenario("square")
    return sc, make_plan(sc, use_beacons=False)


def test_square_route_covers_all_free_water_and_never_enters_an_obstacle(square: tuple[Scenario, Plan]) -> None:
    sc, plan = square
    assert sc.obstacle_margin_m == 0.0 and len(sc.obstacles) == 2
    free = free_area(sc.target, sc.obstacles, 0.0)
    dark = free.difference(_swept(plan, sc.swath_each_side_m))
    assert dark.area < 1.0, dark.area  # m2 of 99 km2: rounding
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    for o in sc.obstacles:
        assert route.intersection(o).length == 0.0  # not even along an edge
    assert plan.path_length_m / 1000.0 <= SQUARE_ROUTE_BOUND_KM
    # without the edge windows the lanes would be 149.25 m apart and a sliver stay dark
    assert plan.lane_spacing_m == pytest.approx(150.0)


def test_square_route_is_within_a_third_of_a_percent_of_any_order_of_its_pieces(
        square: tuple[Scenario, Plan]) -> None:
    """675.31 km is the least any order of these 76 pieces could fly (the README says why fewer or
    shorter pieces could not cover the square): the order found leaves 2.24 km above it."""
    sc, plan = square
    bound = route_lower_bound(plan.swept_chains(), sc.obstacles, sc.obstacle_margin_m, sc.start, sc.end)
    assert bound == pytest.approx(675_312.0, abs=1.0)
    assert bound <= plan.path_length_m <= 1.0035 * bound


def test_square_needs_no_contour_pass_and_reports_the_spacing_it_used(square: tuple[Scenario, Plan]) -> None:
    sc, plan = square
    legs = plan.swept_legs()
    # every swept leg is a lane along the sweep direction: no contour pass round the obstacles
    direction = math.radians(plan.sweep_direction_deg)
    for a, b in legs:
        heading = math.atan2(b.y - a.y, b.x - a.x)
        assert abs(math.sin(heading - direction)) < 1e-6
    across = sorted({round(-a.x * math.sin(direction) + a.y * math.cos(direction), 6) for a, _ in legs})
    assert max(np.diff(across)) == pytest.approx(plan.lane_spacing_m)
    assert max(np.diff(across)) <= 2.0 * sc.swath_each_side_m + 1e-9


def test_lane_offsets_put_swath_edges_on_the_edges_along_the_lanes() -> None:
    area = box(0.0, 0.0, 10_000.0, 1_000.0).difference(box(2_000.0, 300.0, 3_000.0, 520.0))
    ys = lane_offsets(area, 150.0)
    gaps = np.diff(ys)
    assert ys[0] == pytest.approx(75.0) and ys[-1] == pytest.approx(925.0)
    assert gaps.max() <= 150.0 + 1e-9
    for lo, hi in edge_windows(area, 150.0):  # the obstacle's two long sides: a lane beside each
        assert any(lo <= y <= hi for y in ys), (lo, hi, ys)
    assert len(ys) == math.ceil(1000.0 / 150.0)  # and no more lanes than even spacing needs


def _euclidean(xy: Any) -> Any:
    """The straight-line distances between all points (a tour's ``dist`` where nothing is in the way)."""
    a = np.asarray(xy, dtype=np.float64)
    return np.hypot(*(a[:, None, :] - a[None, :, :]).transpose(2, 0, 1))


def test_piece_order_improves_a_bad_start_to_the_zigzag() -> None:
    """Six parallel lanes given in a scrambled order, all the same way round: the local search
    finds the zigzag, whose joins are the five lane changes."""
    lanes = [((0.0, 150.0 * k), (1000.0, 150.0 * k)) for k in range(6)]
    dist = _euclidean([(0.0, -100.0), (0.0, 850.0)] + [p for lane in lanes for p in lane])
    start = [(3, False), (0, False), (5, False), (1, False), (4, False), (2, False)]
    best = improve(start, dist)
    assert tour_length(best, dist) < tour_length(start, dist)
    assert tour_length(best, dist) == pytest.approx(100.0 + 5 * 150.0 + 100.0)


def test_a_block_moved_the_same_way_round_when_turning_it_would_cost() -> None:
    """Five parallel lanes of different lengths, scrambled: the shortest tour found needs a lane
    moved elsewhere without turning it (the block move's unflipped case); a search that only
    turns the blocks it moves stops 340 m longer."""
    ends = [824.0, 1192.0, 1037.0, 920.0, 1192.0]
    points = [(0.0, -100.0), (0.0, 750.0)] + [p for k, e in enumerate(ends) for p in ((0.0, 150.0 * k), (e, 150.0 * k))]
    dist = _euclidean(points)
    start = [(3, False), (4, False), (1, False), (2, False), (0, True)]
    assert tour_length(improve(start, dist), dist) == pytest.approx(1763.857, abs=1e-3)


def test_piece_order_matches_brute_force_on_small_random_instances() -> None:
    rng = np.random.default_rng(4)
    for _ in range(5):
        n = 5
        dist = _euclidean(rng.uniform(0.0, 1000.0, (2 + 2 * n, 2)))
        brute = min(tour_length(list(zip(perm, flips, strict=True)), dist)
                    for perm in itertools.permutations(range(n))
                    for flips in itertools.product([False, True], repeat=n))
        found = tour_length(improve([(i, False) for i in range(n)], dist), dist)
        assert found <= 1.10 * brute  # a local search: near the optimum, never worse than the start
        assert 0.5 * brute < joins_lower_bound(dist) <= brute + 1e-9


def test_the_joins_bound_of_no_piece_is_the_way_from_start_to_end() -> None:
    assert joins_lower_bound(_euclidean([(0.0, 0.0), (300.0, 400.0)])) == pytest.approx(500.0)


@pytest.mark.parametrize("reverse", [False, True])
def test_the_joins_bound_of_one_piece_is_its_shorter_way_round(reverse: bool) -> None:
    ends = [(0.0, 10.0), (500.0, 10.0)]
    dist = _euclidean([(0.0, 0.0), (0.0, 100.0), *(ends[::-1] if reverse else ends)])  # start, end, the piece
    assert joins_lower_bound(dist) == pytest.approx(tour_length([(0, reverse)], dist))


def _reversals(tour: list[tuple[int, bool]]) -> Any:
    """Every tour one of ``_best_reversal``'s moves away, written out plainly: a run reversed (each piece
    from its other end), or mirrored (reversed order, each piece the same way round)."""
    n = len(tour)
    for i in range(n):
        for j in range(i, n):
            yield tour[:i] + [(p, not r) for p, r in reversed(tour[i:j + 1])] + tour[j + 1:]
            if j > i:
                yield tour[:i] + list(reversed(tour[i:j + 1])) + tour[j + 1:]


def _block_moves(tour: list[tuple[int, bool]]) -> Any:
    """Every tour one of ``_best_block_move``'s moves away: one to three consecutive pieces put
    anywhere else, either way round (turning a block where it stands is a reversal)."""
    for length in (1, 2, 3):
        for s in range(len(tour) - length + 1):
            block, rest = tour[s:s + length], tour[:s] + tour[s + length:]
            for at in range(len(rest) + 1):
                if at != s:
                    for moved in (block, [(p, not r) for p, r in reversed(block)]):
                        yield rest[:at] + moved + rest[at:]


def _random_instance(rng: np.random.Generator, n: int) -> tuple[Any, list[tuple[int, bool]]]:
    dist = _euclidean(rng.uniform(0.0, 1000.0, (2 + 2 * n, 2)))
    return dist, [(int(i), bool(r)) for i, r in zip(rng.permutation(n), rng.integers(0, 2, n), strict=True)]


@pytest.mark.parametrize("move, moves", [(sweep_order._best_reversal, _reversals),
                                         (sweep_order._best_block_move, _block_moves)])
def test_each_move_is_the_best_of_its_kind(move: Any, moves: Any) -> None:
    """Each kind of move's gains are computed for every position at once in numpy; the move made is the
    one the plain enumeration of its kind finds shortest, and none is made when none shortens the tour."""
    rng = np.random.default_rng(5)
    made = 0
    for _ in range(30):
        dist, tour = _random_instance(rng, 7)
        best = min(tour_length(t, dist) for t in moves(tour))
        before = tour_length(tour, dist)
        after = list(tour)
        if move(after, dist):
            made += 1
            assert tour_length(after, dist) == pytest.approx(best, abs=1e-6)
        else:
            assert after == tour and best >= before - 1e-6
        optimum = improve(tour, dist)  # where no move of any kind shortens it: none is made
        assert not move(list(optimum), dist)
    assert made >= 20  # random tours are far from optimal: the comparison ran


def test_the_improved_order_has_no_shorter_neighbour() -> None:
    """What improve returns is a local optimum of its moves: none of them shortens it."""
    rng = np.random.default_rng(11)
    for _ in range(6):
        dist, start = _random_instance(rng, 8)
        found = improve(start, dist)
        assert sorted(p for p, _ in found) == list(range(8))
        length = tour_length(found, dist)
        assert length <= tour_length(start, dist)
        assert min(tour_length(t, dist) for t in (*_reversals(found), *_block_moves(found))) >= length - 1e-6


@pytest.mark.parametrize("lane_m", [40.0, 1000.0])
def test_the_joins_bound_of_a_lawnmower_is_its_zigzag(lane_m: float) -> None:
    """Parallel lanes 100 m apart, the start at the first one's foot, the end where the zigzag leaves the
    last: every end's nearest other end is its neighbour's, so the bound is the zigzag's joins exactly,
    however short the lanes (a lane's own other end is no join)."""
    n = 5
    lanes = [((100.0 * i, 0.0), (100.0 * i, lane_m)) for i in range(n)]
    end = lanes[-1][1] if n % 2 else lanes[-1][0]
    dist = _euclidean([lanes[0][0], end, *(p for lane in lanes for p in lane)])
    zigzag = [(i, i % 2 == 1) for i in range(n)]
    assert tour_length(zigzag, dist) == pytest.approx(100.0 * (n - 1))
    assert joins_lower_bound(dist) == pytest.approx(100.0 * (n - 1))


# --------------------------------------------------------------------------
# generated concave areas with obstacles

PAPER = tomllib.loads((resources.files("gateway.planning") / "scenarios" / "paper.toml").read_text())


@st.composite
def _concave_areas(draw: st.DrawFn) -> tuple[Polygon, tuple[Polygon, ...], float]:
    """A star, L or U shaped target of 1 to 2 km and up to four obstacles (rectangles and
    rotated polygons, inside it or across its edge)."""
    shape = draw(st.sampled_from(["star", "L", "U"]))
    size = draw(st.floats(1000.0, 2000.0))
    if shape == "star":
        n = draw(st.integers(5, 9))
        angles = sorted(draw(st.lists(st.floats(0.0, 2.0 * math.pi), min_size=n, max_size=n, unique=True)))
        radii = draw(st.lists(st.floats(0.3 * size, 0.6 * size), min_size=n, max_size=n))
        target = Polygon([(r * math.cos(a), r * math.sin(a)) for a, r in zip(angles, radii, strict=True)])
    else:
        outer = box(-size / 2, -size / 2, size / 2, size / 2)
        cut = draw(st.floats(0.3, 0.6)) * size
        bite = box(-cut / 2, 0.0, size, size) if shape == "L" else box(-cut / 2, 0.0, cut / 2, size)
        target = outer.difference(bite)
        target = affinity.rotate(target, draw(st.floats(0.0, 180.0)), origin=(0.0, 0.0))
    obstacles = []
    for _ in range(draw(st.integers(0, 4))):
        cx, cy = draw(st.floats(-size / 2, size / 2)), draw(st.floats(-size / 2, size / 2))
        w, h = draw(st.floats(40.0, 0.2 * size)), draw(st.floats(40.0, 0.2 * size))
        obstacles.append(affinity.rotate(box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2),
                                         draw(st.sampled_from([0.0, 17.0, 45.0])), origin=(cx, cy)))
    offset = (5000.0, 5000.0)
    target = affinity.translate(target, *offset)
    obstacles = [affinity.translate(o, *offset) for o in obstacles]
    return target, tuple(obstacles), draw(st.sampled_from([0.0, 20.0, 50.0]))


def _scenario(target: Polygon, obstacles: tuple[Polygon, ...], margin: float) -> Scenario:
    data: dict[str, Any] = copy.deepcopy(PAPER)
    data["area"] = {"target": [list(p) for p in target.exterior.coords[:-1]],
                    "obstacles": [[list(p) for p in o.exterior.coords[:-1]] for o in obstacles]}
    data["auv"].update(start=[1000.0, 1000.0], end=[1000.0, 1500.0])
    data["usv"]["start"] = [1000.0, 1200.0]
    data["planner"]["obstacle_margin_m"] = margin
    return parse_scenario(data, "generated")


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(_concave_areas(), st.integers(0, 2**16))
def test_generated_concave_areas_are_covered_completely_clear_of_every_margin_and_quickly(
        square: tuple[Scenario, Plan], area: tuple[Polygon, tuple[Polygon, ...], float], seed: int) -> None:
    """``square`` is asked for as the process's first plan (the compiled code loaded once)."""
    target, obstacles, margin = area
    assume(target.is_valid and target.geom_type == "Polygon")
    sc = _scenario(target, obstacles, margin)
    free = free_area(sc.target, sc.obstacles, margin)
    assume(free.area >= 0.3 * sc.target.area and free.geom_type in ("Polygon", "MultiPolygon"))
    assume(not any(o.buffer(margin).contains(Point(1000.0, 1000.0)) for o in obstacles))
    began, cpu = time.perf_counter(), time.thread_time()
    plan = make_plan(sc, seed=seed, d_max=500.0)
    assert time.thread_time() - cpu < PLAN_CPU_BOUND_S
    assert time.perf_counter() - began < PLAN_TIME_BOUND_S
    dark = free.difference(_swept(plan, sc.swath_each_side_m))
    assert dark.area <= DARK_SHARE * free.area, (dark.area, sc.target.wkt, [o.wkt for o in sc.obstacles], margin)
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    for o in sc.obstacles:
        assert route.distance(o) >= margin - 0.1, o.wkt  # shapely's round buffers sag by less than that


_CHANNEL_TARGET = ("POLYGON ((5656.250956133502 5000, 5334.120910386689 5003.341320481959, 5174.581211361994 "
                   "5284.902347866022, 4608.385077490156 5167.854449197247, 4666.424993587959 5019.382009116699, "
                   "4407.82774640255 4978.2510871762715, 5091.099544745079 4491.177317237834, 5656.250956133502 5000))")
_CHANNEL_OBSTACLES = (
    "POLYGON ((5391.563880142286 4906.282461987375, 5391.563880142286 5095.697538012624, 5183.407137950504 "
    "5095.697538012624, 5183.407137950504 4906.282461987375, 5391.563880142286 4906.282461987375))",
    "POLYGON ((5068.321774906215 5041.027503658754, 5040.037503658753 5069.311774906215, 4931.678225093785 "
    "4960.952496341247, 4959.962496341247 4932.668225093785, 5068.321774906215 5041.027503658754))",
    "POLYGON ((5020 4522.633284093581, 5020 4562.633284093581, 4980 4562.633284093581, 4980 4522.633284093581, "
    "5020 4522.633284093581))")


def _channel_scenario() -> Scenario:
    """A generated case of the property test above (seed 8259): keep-outs 50 m wide leave narrow channels."""
    from shapely import wkt

    return _scenario(wkt.loads(_CHANNEL_TARGET), tuple(wkt.loads(w) for w in _CHANNEL_OBSTACLES), 50.0)


def test_drops_a_usv_cannot_turn_at_are_moved_where_it_can(monkeypatch: pytest.MonkeyPatch) -> None:
    """When the USV route finds no room to turn at a drop (squeezed against an obstacle), the walk is
    run again with every drop a turning circle beyond the margin. The route is held to that rule here
    (it refuses any tighter drop), so the plan exists only if the planner moved its drops."""
    from gateway.planning import planner
    from gateway.planning.usv_curves import UsvRouteError, clearance

    sc = _channel_scenario()
    room = sc.obstacle_margin_m + sc.usv_turn_radius_m
    real = planner.plan_usv_route
    refused = []

    def strict_route(start: Any, drops: list[tuple[float, float]], *args: Any) -> Any:
        tight = [d for d in drops if clearance(d, sc.obstacles) < room]
        if tight:
            refused.append(tight)
            raise UsvRouteError(f"no room to smooth the USV's stop at {tight[0]}")
        return real(start, drops, *args)

    monkeypatch.setattr(planner, "plan_usv_route", strict_route)
    plan = make_plan(sc, seed=8259, d_max=500.0)
    assert refused  # the first walk did put drops there
    assert plan.beacons and all(clearance((b.x, b.y), sc.obstacles) >= room for b in plan.beacons)


def test_generated_channel_case_leaves_no_water_dark() -> None:
    """The contour pass turns 49 degrees at a keep-out's corner by the target's slanted edge: the
    wedge outside that corner (930 m2) is swept by the turn, not left dark."""
    sc = _channel_scenario()
    plan = make_plan(sc, seed=8259, d_max=500.0)
    free = free_area(sc.target, sc.obstacles, sc.obstacle_margin_m)
    dark = free.difference(_swept(plan, sc.swath_each_side_m))
    assert dark.area <= DARK_SHARE * free.area


_OUTSIDE_TARGET = ("POLYGON ((5297.6397976534645 5162.6013625346895, 5277.879213651476 5532.305275036292, "
                   "4590.325287029384 5446.247888153075, 4679.161483360526 5095.282765382688, 4511.920627107148 "
                   "4780.6297293782545, 5267.60735217709 4667.079546925695, 5210.796373661882 4739.39820948378, "
                   "5338.859009934103 4878.44930528179, 5348.530254232639 4909.852000107976, 5297.6397976534645 "
                   "5162.6013625346895))")
_OUTSIDE_OBSTACLES = (
    "POLYGON ((5058.6335603814705 4960.944615182521, 5023.548955814742 5075.701185898085, 4908.792385099177 "
    "5040.616581331357, 4943.876989665906 4925.860010615793, 5058.6335603814705 4960.944615182521))",
    "POLYGON ((4591.625502822857 4972.542809896431, 4497.715981361885 5066.452331357404, 4458.720884451503 "
    "5027.457234447022, 4552.630405912475 4933.547712986049, 4591.625502822857 4972.542809896431))",
    "POLYGON ((4978.4108986203955 5038.291366289906, 4862.117460728311 5154.584804181991, 4833.833189480849 "
    "5126.300532934529, 4950.126627372934 5010.007095042444, 4978.4108986203955 5038.291366289906))")


def test_water_beside_a_keep_out_outside_the_target_is_swept() -> None:
    """A generated case of the property test (seed 3356): an obstacle just outside the target's edge
    cuts the outermost lane where it runs outside the target, and its keep-out's edge in the target
    (32 m) is too short for a contour pass. The water the cut lane served beside it (2775 m2, 0.56 %
    of the free water) gets a lane of its own."""
    from shapely import wkt

    sc = _scenario(wkt.loads(_OUTSIDE_TARGET), tuple(wkt.loads(w) for w in _OUTSIDE_OBSTACLES), 20.0)
    assert not sc.target.intersects(sc.obstacles[1])  # the obstacle lies outside, its keep-out reaches in
    plan = make_plan(sc, seed=3356, d_max=500.0)
    free = free_area(sc.target, sc.obstacles, sc.obstacle_margin_m)
    dark = free.difference(_swept(plan, sc.swath_each_side_m))
    assert dark.area <= DARK_SHARE * free.area, dark.area
    assert dark.area < 1.0  # not only under the bound: none
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    for o in sc.obstacles:
        assert route.distance(o) >= sc.obstacle_margin_m - 0.1


def test_patch_lanes_cover_what_the_lanes_leave_dark_and_stay_out_of_keep_outs() -> None:
    """``patch_cells`` by hand: a 400 x 1000 m area swept by lanes along y, 100 m apart (swath 50 m
    each side). A 60 m keep-out cuts the lane at x = 150 between y = 400 and 500, leaving the water
    beside it dark (20 m each side over 100 m) when no contour pass runs there: each side gets a
    patch lane along the sweep, clear of the keep-out, and nothing stays dark."""
    from gateway.planning.lanes import Cell, Lane, patch_cells, swept

    direction = math.pi / 2.0  # from north (x) toward east (y): the lanes run along y
    whole = [Cell((Lane((x, 0.0), (x, 1000.0)),)) for x in (50.0, 150.0, 250.0, 350.0)]
    assert patch_cells(box(0.0, 0.0, 400.0, 1000.0), None, whole, direction, 50.0) == []

    blocked = box(120.0, 400.0, 180.0, 500.0)
    area = box(0.0, 0.0, 400.0, 1000.0).difference(blocked)
    cut = [Cell((Lane((x, 0.0), (x, 1000.0)),)) for x in (50.0, 250.0, 350.0)]
    cut += [Cell((Lane((150.0, 0.0), (150.0, 400.0)),)), Cell((Lane((150.0, 500.0), (150.0, 1000.0)),))]
    lanes = [lane for cell in cut for lane in cell.lanes]
    assert area.difference(swept(lanes, 50.0)).area == pytest.approx(4000.0)
    patches = [lane for cell in patch_cells(area, blocked, cut, direction, 50.0) for lane in cell.lanes]
    assert sorted((round(a[0], 6), round(a[1], 6), round(b[1], 6)) for a, b in
                  ((min(p.start, p.end), max(p.start, p.end)) for p in patches)) == [
        (110.0, 400.0, 500.0), (190.0, 400.0, 500.0)]  # each side's middle, along its length
    for lane in patches:
        assert not LineString([lane.start, lane.end]).intersects(blocked.buffer(-1e-6))
    assert area.difference(swept(lanes + patches, 50.0)).area < 1.0

    # the lane at x = 150 missing from y = 350 to 550 round a small keep-out: the patch's own lane runs
    # through the keep-out, so it is cut there, and the water beside the cut gets a second round
    blocked = box(140.0, 400.0, 160.0, 450.0)
    area = box(0.0, 0.0, 400.0, 1000.0).difference(blocked)
    cut = [Cell((Lane((x, 0.0), (x, 1000.0)),)) for x in (50.0, 250.0, 350.0)]
    cut += [Cell((Lane((150.0, 0.0), (150.0, 350.0)),)), Cell((Lane((150.0, 550.0), (150.0, 1000.0)),))]
    lanes = [lane for cell in cut for lane in cell.lanes]
    patches = [lane for cell in patch_cells(area, blocked, cut, direction, 50.0) for lane in cell.lanes]
    for lane in patches:
        assert not LineString([lane.start, lane.end]).intersects(blocked.buffer(-1e-6))
    assert area.difference(swept(lanes + patches, 50.0)).area < 1.0


def test_swept_chains_join_the_legs_flown_with_the_sonar_on(square: tuple[Scenario, Plan]) -> None:
    """A lane, a contour pass of two legs, a lane right after it: three chains, the transits apart."""
    import dataclasses

    from gateway.planning.plan import Waypoint

    kinds = [("transit", 0, 0), ("lane_start", 1, 0), ("lane_end", 2, 0), ("transit", 3, 0),
             ("lane_start", 4, 0), ("lane", 5, 1), ("lane_end", 6, 2), ("lane_start", 6, 3), ("lane_end", 7, 3),
             ("transit", 8, 3)]
    route = tuple(Waypoint(float(x), float(y), 0.0, 0.0, kind) for kind, x, y in kinds)
    plan = dataclasses.replace(square[1], auv_route=route)
    assert plan.swept_chains() == [[(1.0, 0.0), (2.0, 0.0)], [(4.0, 0.0), (5.0, 1.0), (6.0, 2.0)],
                                   [(6.0, 3.0), (7.0, 3.0)]]
    assert sum(len(c) - 1 for c in plan.swept_chains()) == len(plan.swept_legs())
