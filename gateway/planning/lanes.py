"""Boustrophedon coverage lanes over the target area minus the obstacles.

Lanes are parallel lines spaced by the sonar swath (less the overlap) across
the free area (the target less every obstacle's keep-out). Each line's
pieces are stretched along the line until their swath covers the whole strip
of the free area that the line serves (so slanted edges and concave corners
leave no uncovered triangles), and cut back wherever they would enter a
keep-out.

Where a keep-out cuts the lanes, the corners of their swaths next to it stay
dark (a lane must stop where the keep-out starts, and a side-scan sonar sees
sideways only), so every keep-out that reaches into the target also gets a
contour pass: the AUV follows its edge, at the margin, with the sonar on.

The pieces are grouped into cells by a discrete boustrophedon decomposition:
a cell is a run of pieces on consecutive lines, each overlapping the next one
and nothing else, so it can be swept back and forth without leaving the free
area. A cell ends where the free area splits or merges (an obstacle, a bay of
a concave target). The cells are then visited in the order, and each from the
corner, that makes the connecting transits shortest.

The sweep direction is chosen among the directions of the area's convex hull
edges (for a convex area, one of them gives the fewest lanes, by the classic
minimum-altitude argument) as the one giving the fewest lanes, then the
shortest sweep; a fixed direction can be asked for instead.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from shapely import affinity
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import linemerge, unary_union

from gateway.planning.bounds import MAX_CELLS, PlanningError
from gateway.planning.lane_offsets import lane_offsets
from gateway.planning.sweep_order import improve, joins_lower_bound
from gateway.planning.transit import Transits, circumscribed_keep_out, transit_ring

Point2 = tuple[float, float]
Interval = tuple[float, float]

# Dark patches smaller than this (m2) are rounding, not water left unswept.
MIN_DARK_M2 = 1.0
# Dark patches larger than this (m2) after the lanes and contour passes get lanes of their own.
# Smaller ones are slivers in the target's acute corners, where a lane's square end does not
# reach into the corner (the paper's target has two, of 159 and 199 m2 at half the spacing each
# side): a detour to each would cost more route than their area is worth.
MIN_PATCH_M2 = 250.0
PATCH_ROUNDS = 3


@dataclass(frozen=True, slots=True)
class Lane:
    start: Point2
    end: Point2

    @property
    def length(self) -> float:
        return math.dist(self.start, self.end)

    def reversed(self) -> Lane:
        return Lane(self.end, self.start)


@dataclass(frozen=True, slots=True)
class Cell:
    lanes: tuple[Lane, ...]
    contour: bool = False  # a chain round a keep-out, not a zigzag

    def variants(self) -> list[tuple[Lane, ...]]:
        """The ways to sweep the cell: from either end, and a zigzag in either direction."""
        forward = self.lanes
        backward = tuple(lane.reversed() for lane in reversed(forward))
        if self.contour:
            return [forward, backward]
        return [forward, backward, tuple(reversed(forward)), tuple(lane.reversed() for lane in forward)]


@dataclass(frozen=True, slots=True)
class Coverage:
    """The lanes of a sweep, grouped in cells, in visiting order and direction.

    Consecutive lanes of a contour chain share their ends.
    """

    direction: float  # radians from north toward east, in [0, pi)
    spacing: float  # between adjacent lanes: the nominal one, narrowed to fit the area
    cells: tuple[tuple[Lane, ...], ...]

    @property
    def lanes(self) -> list[Lane]:
        return [lane for cell in self.cells for lane in cell]

    @property
    def lane_length(self) -> float:
        return sum(lane.length for lane in self.lanes)


def keep_out(obstacles: tuple[Polygon, ...], margin: float) -> BaseGeometry:
    return unary_union([circumscribed_keep_out(o, margin) for o in obstacles])


def free_area(target: Polygon, obstacles: tuple[Polygon, ...], margin: float) -> BaseGeometry:
    if not obstacles:
        return target
    return target.difference(keep_out(obstacles, margin))


def candidate_directions(area: BaseGeometry) -> list[float]:
    """Edge directions of the area's convex hull, radians in [0, pi)."""
    hull = np.asarray(area.convex_hull.exterior.coords)
    d = np.diff(hull, axis=0)
    angles = np.mod(np.arctan2(d[:, 1], d[:, 0]), math.pi)
    return sorted({round(float(a), 9) % math.pi for a in angles})


def _intervals(geom: BaseGeometry, min_length: float = 1.0) -> list[Interval]:
    """The x extents of the line pieces of ``geom`` (in the rotated frame), sorted."""
    if geom.is_empty:
        return []
    parts = geom.geoms if isinstance(geom, MultiLineString) else getattr(geom, "geoms", [geom])
    out = []
    for part in parts:
        if isinstance(part, LineString) and part.length > min_length:
            xs = [c[0] for c in part.coords]
            out.append((min(xs), max(xs)))
    return sorted(out)


def _line_pieces(area: BaseGeometry, blocked: BaseGeometry | None, ys: npt.ArrayLike, below: npt.ArrayLike,
                 above: npt.ArrayLike, x_span: Interval) -> list[list[Interval]]:
    """Per line ``ys[k]`` (along x), the pieces that sweep the strip of the free area it serves
    (``below[k]`` and ``above[k]`` either side of it).

    Every connected part of a strip (the free area up to half way to the
    neighbouring lines) gets the line over its whole along-line extent, so
    slanted edges, tips and concave corners are swept too; the pieces stop
    at keep-outs and may run briefly outside the target, never into an
    obstacle. The strips are cut from the area, and their parts' lines
    tested against the keep-outs, in shapely's vectorised calls: a call per
    line was most of the sweep's cost.
    """
    ys = np.asarray(ys, dtype=np.float64)
    strips = shapely.box(x_span[0] - 1.0, ys - np.asarray(below), x_span[1] + 1.0, ys + np.asarray(above))
    parts, row = shapely.get_parts(shapely.intersection(area, strips), return_index=True)
    solid = (shapely.get_type_id(parts) == shapely.GeometryType.POLYGON) & (shapely.area(parts) > 1.0)
    parts, row = parts[solid], row[solid]
    bounds = shapely.bounds(parts)
    y = ys[row]
    ends = np.stack([np.column_stack([bounds[:, 0], y]), np.column_stack([bounds[:, 2], y])], axis=1)
    lines = shapely.linestrings(ends)
    cut = np.zeros(len(parts), dtype=bool) if blocked is None else shapely.intersects(blocked, lines)
    out: list[list[Interval]] = [[] for _ in ys]
    for k, r in enumerate(row.tolist()):
        if cut[k]:
            out[r].extend(_intervals(shapely.difference(lines[k], blocked)))
        else:
            out[r].append((float(bounds[k, 0]), float(bounds[k, 2])))
    return [_merged(pieces) for pieces in out]


def _merged(pieces: list[Interval]) -> list[Interval]:
    """``pieces`` longer than a metre, those that overlap along the line (neighbouring parts of a
    strip may) joined, in order."""
    merged: list[Interval] = []
    for lo, hi in sorted(i for i in pieces if i[1] - i[0] > 1.0):
        if merged and lo <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], hi))
        else:
            merged.append((lo, hi))
    return merged


def _overlaps(a: Interval, b: Interval) -> bool:
    return a[0] < b[1] and b[0] < a[1]


def _decompose(rows: list[list[Interval]]) -> list[list[tuple[int, Interval]]]:
    """Group pieces of consecutive lines into cells (runs with one-to-one overlaps)."""
    cells: list[list[tuple[int, Interval]]] = []
    open_cells: list[int] = []  # indices into cells, of the cells ending on the previous line
    for k, row in enumerate(rows):
        prev = [cells[c][-1][1] for c in open_cells]
        next_open: list[int] = []
        for piece in row:
            above = [i for i, p in enumerate(prev) if _overlaps(p, piece)]
            if len(above) == 1 and sum(_overlaps(prev[above[0]], q) for q in row) == 1:
                c = open_cells[above[0]]
                cells[c].append((k, piece))
            else:
                cells.append([(k, piece)])
                c = len(cells) - 1
            next_open.append(c)
        open_cells = next_open
    return cells


def _unrotate(p: Point2, direction: float) -> Point2:
    c, s = math.cos(direction), math.sin(direction)
    # undo the rotation by -direction applied to the area
    return (p[0] * c - p[1] * s, p[0] * s + p[1] * c)


def cells_at(area: BaseGeometry, blocked: BaseGeometry | None, direction: float,
             spacing: float) -> tuple[float, list[Cell]]:
    """The widest lane spacing used and the cells of a sweep along ``direction``, lanes in zigzag order."""
    deg = math.degrees(direction)
    rotated = affinity.rotate(area, -deg, origin=(0.0, 0.0))
    rot_blocked = None if blocked is None else affinity.rotate(blocked, -deg, origin=(0.0, 0.0))
    if rot_blocked is not None:
        shapely.prepare(rot_blocked)  # each line's piece is tested against it
    minx, _, maxx, _ = rotated.bounds
    offsets = np.asarray(lane_offsets(rotated, spacing))
    gaps = np.diff(offsets)
    below = np.concatenate([[0.5 * spacing], 0.5 * gaps])
    above = np.concatenate([0.5 * gaps, [0.5 * spacing]])
    rows = _line_pieces(rotated, rot_blocked, offsets, below, above, (minx, maxx))
    cells = []
    for members in _decompose(rows):
        lanes = []
        for j, (k, (lo, hi)) in enumerate(members):
            y = float(offsets[k])
            a, b = ((lo, y), (hi, y)) if j % 2 == 0 else ((hi, y), (lo, y))
            lanes.append(Lane(_unrotate(a, direction), _unrotate(b, direction)))
        cells.append(Cell(tuple(lanes)))
    return (float(gaps.max()) if gaps.size else spacing), cells


def contour_cells(target: Polygon, obstacles: tuple[Polygon, ...], margin: float,
                  min_length: float) -> list[Cell]:
    """Chains along the edge of every keep-out, where it lies in the target."""
    cells = []
    rings = [transit_ring(o, margin) for o in obstacles]
    for i, ring in enumerate(rings):
        others = [circumscribed_keep_out(o, margin) for j, o in enumerate(obstacles) if j != i]
        edge = ring.exterior.intersection(target)
        if others:
            edge = edge.difference(unary_union(others))
        merged = linemerge(edge) if not isinstance(edge, LineString) and not edge.is_empty else edge
        for piece in getattr(merged, "geoms", [merged]):
            if isinstance(piece, LineString) and piece.length >= min_length:
                pts = [(float(x), float(y)) for x, y in piece.coords]
                cells.append(Cell(tuple(Lane(a, b) for a, b in itertools.pairwise(pts)
                                        if math.dist(a, b) > 1e-6), contour=True))
    return cells


def order_cells(cells: list[Cell], start: Point2, end: Point2) -> tuple[tuple[Lane, ...], ...]:
    """Visit order and entry corner of every cell, keeping the straight-line joins short.

    Greedy nearest entry, tried from every first cell and corner; the tour
    with the shortest joins (start to first lane, cell to cell, last lane to
    end) wins. Cells are few, so this is cheap.
    """
    variants = [c.variants() for c in cells]
    best: tuple[float, list[tuple[Lane, ...]]] | None = None
    for first in range(len(cells)):
        for first_variant in variants[first]:
            tour = [first_variant]
            todo = set(range(len(cells))) - {first}
            cost = math.dist(start, first_variant[0].start)
            while todo:
                here = tour[-1][-1].end
                gap, c, i = min((math.dist(here, v[0].start), c, i)
                                for c in sorted(todo) for i, v in enumerate(variants[c]))
                v = variants[c][i]
                cost += gap
                tour.append(v)
                todo.remove(c)
            cost += math.dist(tour[-1][-1].end, end)
            if best is None or cost < best[0] - 1e-9:
                best = (cost, tour)
    return tuple(best[1]) if best else ()


def plan_lanes(target: Polygon, obstacles: tuple[Polygon, ...], spacing: float, margin: float,
               start: Point2, end: Point2, direction: float | None = None,
               swath: float | None = None) -> Coverage:
    """The sweep: fewest lanes (then shortest) among the candidate directions, or ``direction``;
    contour passes where the lanes leave the free area unswept (``swath`` each side, by default
    half the spacing); every piece in the order that makes the joins shortest."""
    blocked = keep_out(obstacles, margin) if obstacles else None
    area = target if blocked is None else target.difference(blocked)
    if area.is_empty:  # its bounds would be NaN
        raise PlanningError(f"the obstacles grown by their {margin:g} m margin cover the whole target")
    directions = [direction % math.pi] if direction is not None else candidate_directions(target)
    best: tuple[int, float, float, float, list[Cell]] | None = None
    for d in directions:
        step, cells = cells_at(area, blocked, d, spacing)
        lanes = [lane for cell in cells for lane in cell.lanes]
        key = (len(lanes), sum(lane.length for lane in lanes))
        if best is None or key < best[:2]:
            best = (key[0], key[1], d, step, cells)
    assert best is not None
    cells = best[4]
    reach = 0.5 * spacing if swath is None else swath
    contours = needed_contours(contour_cells(target, obstacles, margin, 0.5 * spacing), cells, area, reach)
    patches = patch_cells(area, blocked, cells + contours, best[2], reach)
    pieces = cells + contours + patches
    if len(pieces) > MAX_CELLS:  # the order's search grows as the cube of the cells
        raise PlanningError(f"the free area splits into {len(pieces)} cells, more than the "
                            f"planner's {MAX_CELLS}: simplify the target's outline or the obstacles")
    initial = order_cells(pieces, start, end)
    return Coverage(best[2], best[3], shortest_order(initial, obstacles, margin, start, end))


def swept(lanes: list[Lane], swath: float) -> BaseGeometry:
    """What the sonar sees from ``lanes``: ``swath`` each side, square at the ends."""
    return unary_union([LineString([lane.start, lane.end]).buffer(swath, cap_style="flat") for lane in lanes])


def needed_contours(contours: list[Cell], cells: list[Cell], area: BaseGeometry, swath: float) -> list[Cell]:
    """The stretches of the contour chains whose swath reaches free water the lanes leave dark."""
    if not contours:
        return []
    dark = area.difference(swept([lane for cell in cells for lane in cell.lanes], swath))
    dark = unary_union([p for p in getattr(dark, "geoms", [dark]) if p.area > MIN_DARK_M2])
    if dark.is_empty:
        return []
    out = []
    for chain in contours:
        run: list[Lane] = []
        for lane in chain.lanes:
            if LineString([lane.start, lane.end]).buffer(swath, cap_style="flat").intersection(dark).area \
                    > MIN_DARK_M2:
                run.append(lane)
                continue
            if run:
                out.append(Cell(tuple(run), contour=True))
            run = []
        if run:
            out.append(Cell(tuple(run), contour=True))
    return out


def patch_cells(area: BaseGeometry, blocked: BaseGeometry | None, cells: list[Cell], direction: float,
                swath: float) -> list[Cell]:
    """Short lanes over the water that the lanes and contour passes still leave dark.

    A lane that runs briefly outside the target can be cut there by the keep-out of an obstacle
    outside it, and the water it served beside that keep-out, inside the target, stays dark (no
    contour pass reaches it: the keep-out's edge lies outside the target). Each dark patch larger
    than ``MIN_PATCH_M2`` gets lanes along the sweep direction across its extent, as many as its
    width across needs, cut back wherever they would enter a keep-out; where that cut leaves water
    beside the keep-out dark again, another round patches that (``PATCH_ROUNDS`` at most).
    """
    deg = math.degrees(direction)
    rot_blocked = None if blocked is None else affinity.rotate(blocked, -deg, origin=(0.0, 0.0))
    # a contour chain is flown with the sonar on through its turns: its swath turns with it
    seen = unary_union([swept(list(cell.lanes), swath) if not cell.contour else
                        LineString([cell.lanes[0].start, *(lane.end for lane in cell.lanes)]).buffer(
                            swath, cap_style="flat", join_style="round") for cell in cells])
    out: list[Cell] = []
    for _ in range(PATCH_ROUNDS):
        dark = area.difference(seen)
        lanes: list[Lane] = []
        for patch in getattr(dark, "geoms", [dark]):
            if patch.area <= MIN_PATCH_M2:
                continue
            x0, y0, x1, y1 = affinity.rotate(patch, -deg, origin=(0.0, 0.0)).bounds
            n = max(1, math.ceil((y1 - y0) / (2.0 * swath)))
            for k in range(n):
                y = y0 + (k + 0.5) * (y1 - y0) / n
                line = LineString([(x0, y), (x1, y)])
                pieces = _intervals(line.difference(rot_blocked)) if rot_blocked is not None else [(x0, x1)]
                lanes.extend(Lane(_unrotate((lo, y), direction), _unrotate((hi, y), direction)) for lo, hi in pieces)
        if not lanes:
            break
        out.extend(Cell((lane,)) for lane in lanes)
        seen = seen.union(swept(lanes, swath))
    return out


def shortest_order(cells: tuple[tuple[Lane, ...], ...], obstacles: tuple[Polygon, ...], margin: float,
                   start: Point2, end: Point2) -> tuple[tuple[Lane, ...], ...]:
    """Every piece (lane piece or contour chain) in the order and from the end that make the
    obstacle-free joins shortest (``sweep_order``), from the cells' order."""
    pieces: list[tuple[Lane, ...]] = []
    for cell in cells:
        chained = [i for i in range(1, len(cell)) if cell[i - 1].end == cell[i].start]
        if chained:  # a contour chain: one piece
            pieces.append(cell)
        else:
            pieces.extend((lane,) for lane in cell)
    points = [start, end] + [p for piece in pieces for p in (piece[0].start, piece[-1].end)]
    dist = Transits(obstacles, margin).distances(points)
    order = improve([(i, False) for i in range(len(pieces))], dist)
    return tuple(_oriented(pieces[i], rev) for i, rev in order)


def route_lower_bound(chains: list[list[Point2]], obstacles: tuple[Polygon, ...], margin: float,
                      start: Point2, end: Point2) -> float:
    """The shortest route any order of these swept chains could make (metres): their own length
    and what no order can join them in less (``sweep_order.joins_lower_bound``), over the same
    obstacle-free distances ``shortest_order`` orders them by."""
    points = [start, end] + [p for chain in chains for p in (chain[0], chain[-1])]
    swept_m = sum(math.dist(a, b) for chain in chains for a, b in itertools.pairwise(chain))
    return swept_m + joins_lower_bound(Transits(obstacles, margin).distances(points))


def _oriented(piece: tuple[Lane, ...], reverse: bool) -> tuple[Lane, ...]:
    return tuple(lane.reversed() for lane in reversed(piece)) if reverse else piece


def count_turns(route: list[Point2], min_turn_rad: float = math.radians(5.0)) -> int:
    """Vertices of a route where the heading changes by more than ``min_turn_rad``."""
    turns = 0
    for a, b, c in zip(route, route[1:], route[2:], strict=False):
        h1 = math.atan2(b[1] - a[1], b[0] - a[0])
        h2 = math.atan2(c[1] - b[1], c[0] - b[0])
        if abs(math.remainder(h2 - h1, 2.0 * math.pi)) > min_turn_rad:
            turns += 1
    return turns



