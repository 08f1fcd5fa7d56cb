"""The lane builder's own rules, each on an area whose right answer is known by hand (issue 16).

Where the lanes go along a sweep direction, how far each piece reaches along its
line, which pieces make a cell, which contour chains are kept and flown, in what
order the cells are visited, and how turns are counted: each test says what a user
would see go wrong if the rule broke.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable

import pytest
from shapely import affinity
from shapely.geometry import LineString, MultiPolygon, Polygon, box

from gateway.planning.bounds import PlanningError
from gateway.planning.lanes import (
    MIN_PATCH_M2,
    Cell,
    Lane,
    cells_at,
    contour_cells,
    count_turns,
    free_area,
    keep_out,
    needed_contours,
    order_cells,
    patch_cells,
    plan_lanes,
    swept,
)
from gateway.planning.transit import transit_ring

EXACT_M = 1e-6  # rotation round-off is about 1e-9 m here
FAR = (-500.0, -500.0)  # start and end out of the way, where the test is not about the order


def _in_frame(p: tuple[float, float], direction: float) -> tuple[float, float]:
    """``p`` in the frame where lanes along ``direction`` run along +x."""
    c, s = math.cos(direction), math.sin(direction)
    return (p[0] * c + p[1] * s, -p[0] * s + p[1] * c)


def _spans(lanes: Iterable[Lane], direction: float = 0.0) -> list[tuple[float, float, float]]:
    """(y, x_lo, x_hi) of every lane in the sweep's frame, sorted."""
    out = []
    for lane in lanes:
        (x0, y0), (x1, y1) = _in_frame(lane.start, direction), _in_frame(lane.end, direction)
        assert y1 == pytest.approx(y0, abs=EXACT_M)  # along the sweep direction
        out.append((y0, min(x0, x1), max(x0, x1)))
    return sorted(out)


# --------------------------------------------------------------------------
# where the lanes go


@pytest.mark.parametrize("asked_deg", [30.0, 210.0, -150.0])  # one direction, given three ways
def test_an_asked_direction_is_the_one_swept(asked_deg: float) -> None:
    """A fixed direction is honoured modulo a half turn (a lane's two ways are one direction)."""
    target = affinity.rotate(box(0.0, 0.0, 3000.0, 1000.0), 30.0, origin=(0.0, 0.0))
    coverage = plan_lanes(target, (), 100.0, 0.0, FAR, FAR, direction=math.radians(asked_deg))
    assert coverage.direction == pytest.approx(math.radians(30.0))
    assert len(_spans(coverage.lanes, math.radians(30.0))) == 10  # all along 30 deg, 1000 m / 100 m


def test_lanes_of_a_slanted_sweep_lie_on_the_target_where_a_straight_one_would() -> None:
    """A 3000 x 1000 m box turned by 30 deg and swept along its long side: in the box's own frame the
    lanes are at 50, 150, ... 950 m (each swath's edge on the next one's, the outer ones on the box's
    long edges) and run from one short edge to the other. Rotating the area about one point and the
    lanes back about another would shift every lane (by 0.5 m for 1 m between the points)."""
    direction = math.radians(30.0)
    target = affinity.rotate(box(0.0, 0.0, 3000.0, 1000.0), 30.0, origin=(0.0, 0.0))
    coverage = plan_lanes(target, (), 100.0, 0.0, FAR, FAR, direction=direction)
    spans = _spans(coverage.lanes, direction)
    assert len(spans) == 10
    for k, (y, lo, hi) in enumerate(spans):
        assert y == pytest.approx(50.0 + 100.0 * k, abs=EXACT_M)
        assert (lo, hi) == pytest.approx((0.0, 3000.0), abs=EXACT_M)


@pytest.mark.parametrize("widens", ["up", "down"])
def test_each_lane_reaches_exactly_across_the_strip_it_serves(widens: str) -> None:
    """A right triangle with a slanted side, swept along its base: the lane at y serves the strip
    [y - 50, y + 50] (half way to its neighbours) and must run over that strip's whole width, so the
    slanted side leaves no dark triangle (shorter: dark water), and no farther (longer: route spent
    outside the target). The width of the triangle at height h is h (widening up) or 1000 - h."""
    corners = [(0.0, 0.0), (1000.0, 1000.0), (0.0, 1000.0)] if widens == "up" else \
        [(0.0, 0.0), (1000.0, 0.0), (0.0, 1000.0)]
    coverage = plan_lanes(Polygon(corners), (), 100.0, 0.0, FAR, FAR, direction=0.0)
    spans = _spans(coverage.lanes)
    assert [y for y, _, _ in spans] == pytest.approx([50.0 + 100.0 * k for k in range(10)], abs=EXACT_M)
    for y, lo, hi in spans:
        widest = y + 50.0 if widens == "up" else 1000.0 - (y - 50.0)  # the strip's wide end
        assert (lo, hi) == pytest.approx((0.0, min(widest, 1000.0)), abs=EXACT_M), y


def test_patches_above_one_square_metre_get_a_lane_and_smaller_ones_are_rounding() -> None:
    """A strip's parts of MIN_DARK_M2 (1 m2) or less are rounding and get no lane piece of their own
    (the same bound needed_contours uses for dark water); a 1.5 m2 patch is water and must get one,
    else it stays dark. The patches are 0.25 m deep so the areas are exact in binary."""
    rounding = box(1100.0, 99.75, 1104.0, 100.0)  # 1.0 m2
    water = box(1200.0, 99.75, 1206.0, 100.0)  # 1.5 m2
    assert (rounding.area, water.area) == (1.0, 1.5)
    area = MultiPolygon([box(0.0, 0.0, 1000.0, 100.0), rounding, water])
    _, cells = cells_at(area, None, 0.0, 100.0)
    assert _spans([lane for cell in cells for lane in cell.lanes]) == [(50.0, 0.0, 1000.0), (50.0, 1200.0, 1206.0)]


def test_pieces_of_a_metre_or_less_along_the_line_get_no_lane() -> None:
    """A strip part 1 m along the line (2 m2 of it) is not worth a lane of its own (a turn and a transit
    for a one-metre leg); one 1.25 m along is."""
    area = MultiPolygon([box(0.0, 0.0, 1000.0, 100.0), box(1200.0, 98.0, 1201.0, 100.0),
                         box(1300.0, 98.0, 1301.25, 100.0)])
    _, cells = cells_at(area, None, 0.0, 100.0)
    assert _spans([lane for cell in cells for lane in cell.lanes]) == [(50.0, 0.0, 1000.0), (50.0, 1300.0, 1301.25)]


# --------------------------------------------------------------------------
# cells


def _check_cells(cells: list[Cell]) -> None:
    """Each cell is a run of pieces on consecutive lines (lanes along x), one per line, each overlapping
    the next one (by a length, not a point) and no other piece of either line, swept as a zigzag (each
    lane the other way from the one before); and no cell stops where its last piece and the next line's
    piece overlap only each other (it would cost a transit)."""
    rows = sorted({round(lane.start[1], 6) for cell in cells for lane in cell.lanes})
    pieces: dict[int, list[tuple[float, float]]] = {k: [] for k in range(len(rows))}
    members = []
    for cell in cells:
        run = [(rows.index(round(y, 6)), (lo, hi)) for y, lo, hi in
               [(lane.start[1], min(lane.start[0], lane.end[0]), max(lane.start[0], lane.end[0]))
                for lane in cell.lanes]]
        for k, piece in run:
            pieces[k].append(piece)
        members.append(run)

    def overlaps(a: tuple[float, float], b: tuple[float, float]) -> bool:
        return a[0] < b[1] and b[0] < a[1]

    def only_each_other(k: int, a: tuple[float, float], b: tuple[float, float]) -> bool:
        return [q for q in pieces[k + 1] if overlaps(a, q)] == [b] and [q for q in pieces[k] if overlaps(b, q)] == [a]

    for cell in cells:
        for lane, following in itertools.pairwise(cell.lanes):
            assert (lane.end[0] - lane.start[0]) * (following.end[0] - following.start[0]) < 0.0, cell
    for run in members:
        for (k, a), (k_next, b) in itertools.pairwise(run):
            assert k_next == k + 1, run
            assert only_each_other(k, a, b), run
    ends = {run[-1] for run in members}
    for run in members:
        k, first = run[0]
        if k > 0:
            assert not any(only_each_other(k - 1, a, first) for a in pieces[k - 1] if (k - 1, a) in ends), run


def test_an_obstacle_splits_the_cells_where_the_lanes_fork_and_join() -> None:
    """A 1000 m box with an obstacle in the middle: one cell below it, one each side of it, one above
    (a cell that kept both side pieces of a line would send the AUV through the keep-out between them)."""
    blocked = keep_out((box(400.0, 350.0, 600.0, 650.0),), 20.0)
    area = box(0.0, 0.0, 1000.0, 1000.0).difference(blocked)
    _, cells = cells_at(area, blocked, 0.0, 100.0)
    _check_cells(cells)
    assert len(cells) == 4


def test_pieces_that_meet_at_a_point_are_not_one_cell() -> None:
    """Two boxes touching at one corner (x = 1000, y = 100): the lane below ends where the lane above
    starts, but no water joins them, so zigzagging from one to the other would leave the area."""
    area = MultiPolygon([box(1000.0, 0.0, 2000.0, 100.0), box(0.0, 100.0, 1000.0, 200.0)])
    _, cells = cells_at(area, None, 0.0, 100.0)
    _check_cells(cells)
    assert sorted(_spans(cell.lanes) for cell in cells) == [[(50.0, 1000.0, 2000.0)], [(150.0, 0.0, 1000.0)]]


def test_a_bay_of_a_concave_target_makes_its_own_cells() -> None:
    """A U: the base is one cell, each arm another."""
    target = box(0.0, 0.0, 1000.0, 1000.0).difference(box(300.0, 400.0, 700.0, 1000.0))
    _, cells = cells_at(target, None, 0.0, 100.0)
    _check_cells(cells)
    assert len(cells) == 3


# --------------------------------------------------------------------------
# contour chains


TARGET = box(0.0, 0.0, 1000.0, 1000.0)


def test_a_keep_out_that_barely_reaches_into_the_target_gets_no_contour_chain() -> None:
    """An obstacle just outside the target's edge whose ring reaches 8.5 m in over 20 m of the edge: the
    chain inside is 46 m long, less than the 50 m asked, not worth a pass of its own; a 100 m wide one is."""
    short = box(1005.0, 400.0, 1100.0, 420.0)
    long = box(1005.0, 400.0, 1100.0, 500.0)
    assert contour_cells(TARGET, (short,), 10.0, 50.0) == []
    (chain,) = contour_cells(TARGET, (long,), 10.0, 50.0)
    assert sum(lane.length for lane in chain.lanes) == pytest.approx(transit_ring(long, 10.0).exterior
                                                                      .intersection(TARGET).length)


def test_a_contour_chain_exactly_as_long_as_asked_is_kept() -> None:
    """min_length is the shortest chain kept, not a bound the chain must beat."""
    short = box(1005.0, 400.0, 1100.0, 420.0)
    inside = transit_ring(short, 10.0).exterior.intersection(TARGET)
    assert isinstance(inside, LineString)  # one piece: its length is the chain's, to the bit
    (chain,) = contour_cells(TARGET, (short,), 10.0, inside.length)
    assert chain.contour
    assert sum(lane.length for lane in chain.lanes) == pytest.approx(inside.length)
    assert contour_cells(TARGET, (short,), 10.0, math.nextafter(inside.length, math.inf)) == []


def test_a_contour_chain_stays_out_of_the_neighbouring_keep_out() -> None:
    """Two obstacles 20 m apart with a 20 m margin: their keep-outs overlap, and each one's chain must
    stop where it meets the other's keep-out, never run through that obstacle's margin."""
    a, b = box(400.0, 400.0, 500.0, 500.0), box(520.0, 400.0, 620.0, 500.0)
    chains = contour_cells(TARGET, (a, b), 20.0, 50.0)
    assert len(chains) == 2
    for chain in chains:
        for lane in chain.lanes:
            seg = LineString([lane.start, lane.end])
            assert seg.distance(a) >= 20.0 - 0.1 and seg.distance(b) >= 20.0 - 0.1, lane


def test_a_contour_pass_shorter_than_a_spacing_is_flown_where_the_lanes_leave_water_dark() -> None:
    """An obstacle on the target's west edge whose 10 m margin reaches 9 m into it: the lanes at 450 m
    are cut short by it and leave 404 m2 dark round it. The keep-out's edge in the target is 75 m long,
    more than half a spacing (the shortest chain worth a pass) though less than one: the plan flies it,
    and only the wedges outside its corners stay dark."""
    obstacle = box(-50.0, 430.0, -1.0, 470.0)
    coverage = plan_lanes(TARGET, (obstacle,), 100.0, 10.0, FAR, FAR, direction=0.0)
    along = [lane for lane in coverage.lanes if abs(lane.end[1] - lane.start[1]) < EXACT_M]
    contour = [lane for lane in coverage.lanes if abs(lane.end[1] - lane.start[1]) >= EXACT_M]
    assert len(along) == 10 and contour
    assert 50.0 < transit_ring(obstacle, 10.0).exterior.intersection(TARGET).length < 100.0
    free = free_area(TARGET, (obstacle,), 10.0)
    dark_without = free.difference(swept(along, 50.0)).area
    assert dark_without > 400.0
    assert free.difference(swept(coverage.lanes, 50.0)).area < 0.5 * dark_without


def test_only_contour_legs_that_see_more_than_a_square_metre_of_dark_water_are_flown() -> None:
    """A 100 x 10 m area whose lane stops 2 m short of its east end: 20 m2 stay dark. A contour leg at
    x = 103 with a 5 m swath sees x 98..108 of the water over its length: 0.5 m long it sees 1 m2 of the
    dark (rounding, MIN_DARK_M2), 0.75 m long 1.5 m2 (worth the leg)."""
    area = box(0.0, 0.0, 100.0, 10.0)
    cells = [Cell((Lane((0.0, 5.0), (98.0, 5.0)),))]
    rounding = Cell((Lane((103.0, 0.0), (103.0, 0.5)),), contour=True)
    water = Cell((Lane((103.0, 0.0), (103.0, 0.75)),), contour=True)
    assert needed_contours([rounding], cells, area, 5.0) == []
    assert needed_contours([water], cells, area, 5.0) == [water]


# --------------------------------------------------------------------------
# the order


def test_cells_are_visited_in_the_order_that_makes_the_joins_shortest() -> None:
    """Three lanes in a row, given out of order, from 100 m west of the first to 100 m east of the last:
    the tour sweeps them west to east, 100 m joins each (a tour starting at the middle one costs 1.4 km)."""
    a, b, c = Lane((0.0, 0.0), (200.0, 0.0)), Lane((300.0, 0.0), (500.0, 0.0)), Lane((600.0, 0.0), (800.0, 0.0))
    tour = order_cells([Cell((b,)), Cell((a,)), Cell((c,))], (-100.0, 0.0), (900.0, 0.0))
    assert tour == ((a,), (b,), (c,))


def test_a_zigzag_cell_is_entered_at_whichever_corner_is_nearest() -> None:
    """A 1000 x 200 m box: one cell of two lanes. From its south-east corner to its north-east one the
    zigzag runs west first and back east (no join at all); a contour chain could only be flown from
    either end, which here costs 2 km of joins."""
    _, cells = cells_at(box(0.0, 0.0, 1000.0, 200.0), None, 0.0, 100.0)
    assert [cell.contour for cell in cells] == [False]
    tour = order_cells(cells, (1000.0, 50.0), (1000.0, 150.0))
    assert tour == ((Lane((1000.0, 50.0), (0.0, 50.0)), Lane((0.0, 150.0), (1000.0, 150.0))),)


def test_a_free_area_of_as_many_cells_as_the_bound_is_planned(monkeypatch: pytest.MonkeyPatch) -> None:
    """A U-shaped target makes three cells (its base and two arms; no obstacle, so no contour): a bound of
    three plans it, a bound of two refuses it."""
    target = box(0.0, 0.0, 1000.0, 1000.0).difference(box(300.0, 400.0, 700.0, 1000.0))
    monkeypatch.setattr("gateway.planning.lanes.MAX_CELLS", 3)
    assert plan_lanes(target, (), 100.0, 0.0, FAR, FAR, direction=0.0).lanes
    monkeypatch.setattr("gateway.planning.lanes.MAX_CELLS", 2)
    with pytest.raises(PlanningError, match="splits into 3 cells, more than the planner's 2"):
        plan_lanes(target, (), 100.0, 0.0, FAR, FAR, direction=0.0)


# --------------------------------------------------------------------------
# turns


@pytest.mark.parametrize(("route", "turns"), [
    ([(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0), (0.0, 0.0)], 3),  # round a square
    ([(10.0, 10.0), (20.0, 20.0), (30.0, 30.0), (45.0, 45.0)], 0),  # straight, off the origin
    ([(0.0, 0.0), (-100.0, 1.0), (-200.0, 0.0)], 0),  # due west, 1.15 deg either side of +-180 deg
    ([(0.0, 0.0), (-100.0, 0.0), (-200.0, 100.0 * math.tan(math.radians(6.0)))], 1),  # a 6 deg turn
    ([(0.0, 0.0), (100.0, 0.0), (200.0, 100.0 * math.tan(math.radians(4.0)))], 0),  # under the 5 deg
    ([(0.0, 0.0), (100.0, 0.0)], 0),
])
def test_turns_are_heading_changes_beyond_five_degrees(route: list[tuple[float, float]], turns: int) -> None:
    assert count_turns(route) == turns


# --------------------------------------------------------------------------
# patch lanes and the pieces' merge


def test_a_lane_is_a_value() -> None:
    """Equal lanes are one lane (a set of them, a dict keyed by them) and cannot be changed in place."""
    import dataclasses

    a, b = Lane((0.0, 0.0), (10.0, 0.0)), Lane((0.0, 0.0), (10.0, 0.0))
    assert len({a, b}) == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.start = (1.0, 1.0)  # type: ignore[misc]


def test_a_cell_is_a_value() -> None:
    """Equal cells are one cell and cannot be changed in place (cells are grouped and compared)."""
    import dataclasses

    lane = Lane((0.0, 0.0), (10.0, 0.0))
    a, b = Cell((lane,)), Cell((lane,))
    assert len({a, b}) == 1 and Cell((lane,), contour=True) != a
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.contour = True  # type: ignore[misc]


def test_a_line_through_overlapping_parts_of_its_strip_gets_one_piece_over_both() -> None:
    """Two parts of a strip whose extents along the line overlap (0-100 m and 50-150 m), or meet end to
    end (0-100 m and 100-150 m), are swept by one piece from the first's start to the second's end, not
    one that starts where the first ends; each line of several gets its own strip's pieces."""
    from gateway.planning.lanes import _line_pieces

    area = MultiPolygon([box(0.0, 0.0, 100.0, 10.0), box(50.0, 20.0, 150.0, 30.0)])
    assert _line_pieces(area, None, [15.0], [15.0], [15.0], (0.0, 150.0)) == [[(0.0, 150.0)]]
    meeting = MultiPolygon([box(0.0, 0.0, 100.0, 10.0), box(100.0, 20.0, 150.0, 30.0)])
    assert _line_pieces(meeting, None, [15.0], [15.0], [15.0], (0.0, 150.0)) == [[(0.0, 150.0)]]
    # three lines, 10 m apart, each serving 5 m either side: the middle one's strip holds neither box
    assert _line_pieces(meeting, None, [5.0, 15.0, 25.0], [5.0] * 3, [5.0] * 3, (0.0, 150.0)) == [
        [(0.0, 100.0)], [], [(100.0, 150.0)]]


def test_pieces_of_consecutive_lines_that_only_meet_end_to_end_start_separate_cells() -> None:
    """A cell's pieces overlap along the line: two that share only an end point do not (the AUV could
    not turn from one to the other inside the free area)."""
    from gateway.planning.lanes import _decompose

    assert len(_decompose([[(0.0, 10.0)], [(10.0, 20.0)]])) == 2
    assert len(_decompose([[(0.0, 10.0)], [(9.0, 20.0)]])) == 1


def test_a_dark_patch_wider_than_a_swath_gets_as_many_patch_lanes_as_its_width_needs() -> None:
    """Lanes along x, 100 m apart (swath 50 m each side); the two middle ones stop at x = 200 and resume
    at 600, leaving 400 x 200 m dark. Two patch lanes, one in each half of its width, along its length."""
    area = box(0.0, 0.0, 1000.0, 400.0)
    cells = [Cell((Lane((0.0, y), (1000.0, y)),)) for y in (50.0, 350.0)]
    cells += [Cell((Lane((x0, y), (x1, y)),)) for y in (150.0, 250.0) for x0, x1 in ((0.0, 200.0), (600.0, 1000.0))]
    patches = [lane for cell in patch_cells(area, None, cells, 0.0, 50.0) for lane in cell.lanes]
    assert [tuple(round(v, 6) for v in span) for span in _spans(patches)] == [(150.0, 200.0, 600.0),
                                                                           (250.0, 200.0, 600.0)]


def test_only_dark_patches_above_the_bound_get_a_patch_lane() -> None:
    """A dark patch of MIN_PATCH_M2 (250 m2) or less is an acute corner's sliver, left; one of 255 m2
    gets a lane along its middle. The patches are 10 m deep, away from the swept box."""
    sliver, patch = box(3000.0, 0.0, 3025.0, 10.0), box(2000.0, 0.0, 2025.5, 10.0)
    assert (sliver.area, patch.area) == (MIN_PATCH_M2, 255.0)
    area = MultiPolygon([box(0.0, 0.0, 1000.0, 100.0), sliver, patch])
    cells = [Cell((Lane((0.0, 50.0), (1000.0, 50.0)),))]
    patches = [lane for cell in patch_cells(area, None, cells, 0.0, 50.0) for lane in cell.lanes]
    assert [tuple(round(v, 6) for v in span) for span in _spans(patches)] == [(5.0, 2000.0, 2025.5)]
