"""Side-scan sonar coverage counts on a grid over the target, painted from true tracks.

Footprint model
---------------
At every pose the sonar's ping line runs across track, ``swath_each_side``
metres to port and to starboard, perpendicular to the heading. During a step
(pose ``k`` to pose ``k + 1``) the line sweeps the ground between its two
positions. A cell is seen by a step when its **centre** lies between the two
ping lines (half-open: on the start line counts, on the end line belongs to
the next step) and both lines pass the centre's row or column within the
swath. On a straight step this is the rectangle "within swath laterally and
within the segment along track"; on a turn, consecutive footprints share their
ping line, so nothing falls between them on the outside of the turn and
nothing is seen twice on the inside. (Along a curve the swath's edge differs
from a distance buffer of the track by well under a metre; a centre exactly on
a ping line where the scan axis changes, see below, may fall to either side.)

Counting passes
---------------
The count of a cell is the number of times the ping line sweeps its centre
**forwards** (in the direction of the heading) minus the times it sweeps it
backwards, clamped at zero: a winding number. A lane therefore counts once
however many steps it takes, a second lane over the same ground counts
again, a heading wobble that swings the edge of the swath back over a cell
and forwards again still counts once, and a U-turn tighter than the swath
made with the sonar on counts the cells within (swath - radius) of the turn's
centre once, not once per lane: the far end of the ping line sweeps them
backwards during the turn, so lane, turn and lane are one continuous visit.
Steps with the sonar off sweep nothing, so lanes with the sonar off on the
turns count once each.

Why this shape of computation
-----------------------------
The real use is 500 runs of ~30 000 steps. The footprint of one step is thin
(2.6 m along track against 10 m cells), so instead of testing cells the line
crossings are kept as a difference array per grid row (or column, whichever
the ping line crosses more steeply): a step adds +1 where the line enters a
row's cells and -1 where it leaves. Successive steps of a pass share their
boundary, so their +1 and -1 cancel and only the ends of a pass, the edges
of the swath moving across a row, and changes of scan axis emit anything; one
cumulative sum at the end turns the differences into counts. The work per
step is a few dozen vectorised operations over all runs at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon

from gateway.nav.models import FloatArray

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]
CountArray = npt.NDArray[np.int16]

# Ping lines painted at once (runs times steps): large enough that numpy's per-call cost fades, small
# enough that a chunk's work arrays stay in tens of megabytes. One run (the planner's nominal track)
# paints in chunks of many steps, 500 runs in chunks of about two thousand.
CHUNK_LINES = 1 << 20
MIN_CHUNK_STEPS, MAX_CHUNK_STEPS = 256, 32768
# An index no grid reaches: marks an empty range of scanlines [EMPTY, EMPTY - 1].
_EMPTY = 1 << 40


@dataclass(frozen=True)
class Grid:
    """Square cells over the target's bounding box.

    Row ``i`` has its centres at north ``x0 + i * cell``, column ``j`` at east
    ``y0 + j * cell`` (map order: rows go north, columns go east, so
    ``imshow(counts[r], origin="lower")`` draws north up). ``inside`` marks the
    cells whose centre lies inside the target.
    """

    x0: float
    y0: float
    cell: float
    inside: BoolArray

    @property
    def n_x(self) -> int:
        return int(self.inside.shape[0])

    @property
    def n_y(self) -> int:
        return int(self.inside.shape[1])

    def centres(self) -> tuple[FloatArray, FloatArray]:
        """North and east of every cell centre, each (n_x, n_y)."""
        x = self.x0 + self.cell * np.arange(self.n_x)
        y = self.y0 + self.cell * np.arange(self.n_y)
        gx, gy = np.meshgrid(x, y, indexing="ij")
        return gx, gy


def target_grid(target: Polygon | Sequence[tuple[float, float]], cell_size: float = 10.0) -> Grid:
    """A grid of ``cell_size`` cells over the target polygon (vertices as (north, east) metres)."""
    if not cell_size > 0.0:
        raise ValueError(f"cell_size must be positive metres, got {cell_size}")
    if not isinstance(target, Polygon) and len(target) < 3:  # shapely would say "a linearring requires 4"
        raise ValueError(f"the target polygon has no area: it has {len(target)} vertices, give at least three "
                         "that enclose ground")
    polygon = target if isinstance(target, Polygon) else Polygon(target)
    if polygon.is_empty or polygon.area <= 0.0:
        raise ValueError("the target polygon has no area: give at least three vertices that enclose ground")
    min_x, min_y, max_x, max_y = polygon.bounds
    n_x = max(1, int(np.ceil((max_x - min_x) / cell_size)))
    n_y = max(1, int(np.ceil((max_y - min_y) / cell_size)))
    x0, y0 = min_x + 0.5 * cell_size, min_y + 0.5 * cell_size
    return Grid(x0, y0, cell_size, _inside_centres(polygon, x0, y0, cell_size, n_x, n_y))


def _inside_centres(polygon: Polygon, x0: float, y0: float, cell: float, n_x: int, n_y: int) -> BoolArray:
    """Which cell centres lie inside ``polygon`` (on its boundary: outside), as ``shapely.contains_xy`` says.

    Testing every centre costs a point-in-polygon query each (millions over a large target), so
    each grid row is filled between its crossings with the polygon's rings instead (even-odd, an
    edge meeting the row at ``[min, max)`` of its north: a vertex on a row counts once), and only
    the centres where that could disagree with the exact test are put to it: those within a cell
    of a crossing, and the rows through a vertex (an edge may lie along them).
    """
    xy = [np.asarray(ring.coords) for ring in (polygon.exterior, *polygon.interiors)]
    a = np.concatenate([ring[:-1] for ring in xy])
    b = np.concatenate([ring[1:] for ring in xy])
    lo, hi = np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0])
    rows_x = x0 + cell * np.arange(n_x)
    first = np.searchsorted(rows_x, lo, side="left")  # rows with lo <= x < hi
    count = np.searchsorted(rows_x, hi, side="left") - first
    edge = np.repeat(np.arange(len(a)), count)
    row = np.arange(len(edge)) + np.repeat(first - (np.cumsum(count) - count), count)
    ea, eb = a[edge], b[edge]
    y = ea[:, 1] + (rows_x[row] - ea[:, 0]) * (eb[:, 1] - ea[:, 1]) / (eb[:, 0] - ea[:, 0])
    order = np.lexsort((y, row))
    row, y = row[order], y[order]
    # sorted along each row, crossings pair up into the row's runs inside: (0, 1), (2, 3), ...
    enter, leave = y[0::2], y[1::2]
    run_row = row[0::2]
    j0 = np.clip(np.ceil((enter - y0) / cell), 0, n_y).astype(np.int64)
    j1 = np.clip(np.floor((leave - y0) / cell) + 1, 0, n_y).astype(np.int64)
    diff = np.zeros((n_x, n_y + 1), dtype=np.int32)
    np.add.at(diff, (run_row, j0), 1)
    np.add.at(diff, (run_row, j1), -1)
    inside = np.cumsum(diff, axis=1)[:, :n_y] > 0
    # the centres the fill may place wrongly: beside a crossing, or on a row through a vertex
    doubt = np.zeros((n_x, n_y + 2), dtype=bool)
    near = np.floor((y - y0) / cell).astype(np.int64)
    for shift in (0, 1):
        doubt[row, np.clip(near + shift, -1, n_y) + 1] = True
    doubt[np.minimum(np.searchsorted(rows_x, a[:, 0]), n_x - 1), :] = True
    ri, rj = np.nonzero(doubt[:, 1:-1])
    inside[ri, rj] = shapely.contains_xy(polygon, rows_x[ri], y0 + cell * rj)
    return inside


def coverage_counts(grid: Grid, tracks: FloatArray, swath_each_side: float,
                    sonar_on: BoolArray | None = None, chunk_steps: int | None = None) -> CountArray:
    """Passes of the sonar over every cell, per run: int16, (R, n_x, n_y).

    ``tracks`` is (R, n, 2) of true north, east per pose, or (R, n, 3) with the
    true heading (radians clockwise from north) as the third column; without
    it the heading is the direction of travel. ``sonar_on`` is (n,) or (R, n)
    per pose; a step sweeps only when the sonar is on at both its ends (so a
    lane's last pose ends the sweep), default all on. Counts every cell of the
    grid, inside the target or not (``grid.inside`` selects the target).
    """
    tracks = np.asarray(tracks, dtype=np.float64)
    if tracks.ndim != 3 or tracks.shape[2] not in (2, 3):
        raise ValueError(f"tracks must be (runs, steps, 2 or 3) of north, east[, heading], got shape {tracks.shape}")
    if not swath_each_side > 0.0:
        raise ValueError(f"swath_each_side must be positive metres, got {swath_each_side}")
    runs, n = tracks.shape[:2]
    on = np.ones((1, n), dtype=bool) if sonar_on is None else np.asarray(sonar_on, dtype=bool)
    if on.ndim == 1:
        on = on[None, :]
    if on.ndim != 2 or on.shape[1] != n or on.shape[0] not in (1, runs):
        raise ValueError(f"sonar_on must be ({n},) or ({runs}, {n}) per pose, got shape {on.shape}")
    heading = tracks[:, :, 2] if tracks.shape[2] == 3 else _travel_heading(tracks)
    if chunk_steps is None:  # a chunk's work arrays hold about CHUNK_LINES ping lines, whatever the runs
        chunk_steps = min(max(CHUNK_LINES // runs, MIN_CHUNK_STEPS), MAX_CHUNK_STEPS)
    if chunk_steps < 1:
        raise ValueError(f"chunk_steps must be at least 1, got {chunk_steps}")
    # One difference array per scan axis: along each row (a scanline running
    # east, crossed steeply by a ping line pointing mostly north) and along each column.
    rows = np.zeros((runs, grid.n_x, grid.n_y + 1), dtype=np.int16)
    cols = np.zeros((runs, grid.n_y, grid.n_x + 1), dtype=np.int16)
    for k0 in range(0, n, chunk_steps):
        _paint_chunk(grid, tracks, heading, on, swath_each_side, k0, min(n, k0 + chunk_steps), rows, cols)
    np.cumsum(rows, axis=2, dtype=np.int16, out=rows)
    np.cumsum(cols, axis=2, dtype=np.int16, out=cols)
    counts = rows[:, :, : grid.n_y] + cols[:, :, : grid.n_x].transpose(0, 2, 1)
    # Only a vehicle sweeping backwards over ground it never swept forwards goes negative.
    np.maximum(counts, 0, out=counts)
    return counts


def _travel_heading(tracks: FloatArray) -> FloatArray:
    """Heading along the chord through each pose's neighbours; held over stops."""
    xy = tracks[:, :, :2]
    n = xy.shape[1]
    if n < 2:
        return np.zeros(xy.shape[:2])
    chord = np.empty_like(xy)
    chord[:, 1:-1] = xy[:, 2:] - xy[:, :-2]
    chord[:, 0] = xy[:, 1] - xy[:, 0]
    chord[:, -1] = xy[:, -1] - xy[:, -2]
    moving = np.hypot(chord[..., 0], chord[..., 1]) > 1e-9
    if moving.all():
        return np.asarray(np.arctan2(chord[..., 1], chord[..., 0]))
    # A stopped vehicle keeps its last heading (the first one before it moves):
    # a heading jumping to atan2(0, 0) would swing the ping line round a fan.
    index = np.arange(n)
    last = np.maximum.accumulate(np.where(moving, index, -1), axis=1)
    first = np.minimum.accumulate(np.where(moving, index, n)[:, ::-1], axis=1)[:, ::-1]
    source = np.where(last >= 0, last, np.minimum(first, n - 1))
    chord = np.take_along_axis(chord, source[:, :, None], axis=1)
    return np.asarray(np.arctan2(chord[..., 1], chord[..., 0]))


def _paint_chunk(grid: Grid, tracks: FloatArray, heading: FloatArray, on: BoolArray, swath: float,
                 k0: int, k1: int, rows: CountArray, cols: CountArray) -> None:
    """Emit the boundary differences of ping lines ``k0..k1-1`` (steps before and after each)."""
    n = tracks.shape[1]
    # Lines k0-1 .. k1: the steps on either side of every emitting line.
    lines = np.arange(k0 - 1, k1 + 1)
    at = np.clip(lines, 0, n - 1)
    px, py, th = tracks[:, at, 0], tracks[:, at, 1], heading[:, at]
    # Across-track unit vector (starboard) of each line: heading turned 90 degrees clockwise.
    mx, my = -np.sin(th), np.cos(th)
    sonar = on[:, at]
    step_valid = (lines[:-1] >= 0) & (lines[1:] <= n - 1)
    step_on = sonar[:, :-1] & sonar[:, 1:] & step_valid[None, :]
    # A step scans the axis its mean ping line crosses more steeply; its sign
    # is +1 when travelling towards increasing index along the scanlines.
    smx, smy = mx[:, :-1] + mx[:, 1:], my[:, :-1] + my[:, 1:]
    step_axis = np.where(np.abs(smx) >= np.abs(smy), 0, 1)
    step_sign = np.where(step_axis == 0, np.where(smx <= 0.0, 1, -1), np.where(smy >= 0.0, 1, -1)).astype(np.int64)
    # Scanlines each line passes within the swath, per axis (inclusive index ranges).
    reach = (_line_reach(px, mx, grid.x0, grid.cell, swath, grid.n_x),
             _line_reach(py, my, grid.y0, grid.cell, swath, grid.n_y))
    for axis, diff in ((0, rows), (1, cols)):
        lo_line, hi_line = reach[axis]
        # A step is active on a scanline that both its lines reach.
        mine = step_on & (step_axis == axis)
        lo = np.where(mine, np.maximum(lo_line[:, :-1], lo_line[:, 1:]), _EMPTY)
        hi = np.where(mine, np.minimum(hi_line[:, :-1], hi_line[:, 1:]), _EMPTY - 1)
        sign = np.where(mine, step_sign, 0)
        # Most lines sit inside a pass (or outside all passes) where nothing changes: skip them.
        old_lo, old_hi, old_sign = lo[:, :-1], hi[:, :-1], sign[:, :-1]
        new_lo, new_hi, new_sign = lo[:, 1:], hi[:, 1:], sign[:, 1:]
        r, k = np.nonzero((old_lo != new_lo) | (old_hi != new_hi) | (old_sign != new_sign))
        if r.size:
            _emit(grid, axis, r, k + 1, px, py, mx, my, old_lo[r, k], old_hi[r, k], old_sign[r, k],
                  new_lo[r, k], new_hi[r, k], new_sign[r, k], diff)


def _line_reach(p: FloatArray, m: FloatArray, c0: float, cell: float, swath: float,
                count: int) -> tuple[IntArray, IntArray]:
    """Index range of scanlines (centres ``c0 + i cell``) the line crosses within the swath."""
    half = swath * np.abs(m)
    lo = np.maximum(np.ceil((p - half - c0) / cell), 0).astype(np.int64)
    hi = np.minimum(np.floor((p + half - c0) / cell), count - 1).astype(np.int64)
    # A line lying along the scanlines crosses none of them (and would divide by zero).
    return lo, np.where(np.abs(m) > 1e-9, hi, lo - 1)


def _emit(grid: Grid, axis: int, r: IntArray, k: IntArray,
          px: FloatArray, py: FloatArray, mx: FloatArray, my: FloatArray,
          old_lo: IntArray, old_hi: IntArray, old_sign: IntArray,
          new_lo: IntArray, new_hi: IntArray, new_sign: IntArray, diff: CountArray) -> None:
    """At line ``k`` of run ``r``: +sign of the step starting there, -sign of the step ending there.

    Where both steps cover a scanline with the same sign the two cancel, so
    only the symmetric difference of their scanline ranges is emitted.
    """
    same = (new_lo <= new_hi) & (old_lo <= old_hi) & (new_sign == old_sign)
    # The other step's range, as seen by each side's cancellation (empty when they don't cancel).
    o_lo, o_hi = np.where(same, old_lo, _EMPTY), np.where(same, old_hi, _EMPTY - 1)
    n_lo, n_hi = np.where(same, new_lo, _EMPTY), np.where(same, new_hi, _EMPTY - 1)
    pieces = (
        (new_lo, np.minimum(new_hi, o_lo - 1), new_sign, new_sign),
        (np.maximum(new_lo, o_hi + 1), new_hi, new_sign, new_sign),
        (old_lo, np.minimum(old_hi, n_lo - 1), old_sign, -old_sign),
        (np.maximum(old_lo, n_hi + 1), old_hi, old_sign, -old_sign),
    )
    for lo, hi, step, value in pieces:
        lengths = np.maximum(hi - lo + 1, 0)
        total = int(lengths.sum())
        if total == 0:
            continue
        starts = np.cumsum(lengths) - lengths
        scan = np.repeat(lo, lengths) + (np.arange(total) - np.repeat(starts, lengths))
        _add_crossings(grid, axis, np.repeat(r, lengths), np.repeat(k, lengths), scan,
                       np.repeat(step, lengths), np.repeat(value, lengths), px, py, mx, my, diff)


def _add_crossings(grid: Grid, axis: int, r: IntArray, k: IntArray, scan: IntArray, step: IntArray,
                   value: IntArray, px: FloatArray, py: FloatArray, mx: FloatArray, my: FloatArray,
                   diff: CountArray) -> None:
    """Add ``value`` at the cell boundary where line ``k`` of run ``r`` crosses scanline ``scan``.

    ``step`` is the sign of the step the value belongs to: a centre exactly on
    the line goes to the step leaving it, whichever way along the scanline
    that step travels.
    """
    if axis == 0:
        # Scanline at north x: the line reaches it lam metres across track, at east u.
        lam = (grid.x0 + scan * grid.cell - px[r, k]) / mx[r, k]
        u = py[r, k] + lam * my[r, k]
        u0, count = grid.y0, grid.n_y
    else:
        lam = (grid.y0 + scan * grid.cell - py[r, k]) / my[r, k]
        u = px[r, k] + lam * mx[r, k]
        u0, count = grid.x0, grid.n_x
    # First cell whose centre is at or beyond the crossing (travelling up the
    # index), or beyond it (travelling down); clipping keeps intervals that leave the grid.
    v = (u - u0) / grid.cell
    boundary = np.clip(np.where(step > 0, np.ceil(v), np.floor(v) + 1.0), 0, count).astype(np.int64)
    flat = (r * diff.shape[1] + scan) * diff.shape[2] + boundary
    np.add.at(diff.reshape(-1), flat, value.astype(np.int16))
