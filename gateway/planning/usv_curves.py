"""Smoothing the USV's polyline into curves it can steer: G1 cubic Beziers within a turn radius.

Every corner of a polyline becomes a cubic Bezier tangent to both edges
(the heading is continuous), its cut chosen so that its curvature never
exceeds ``1 / turn_radius``. A stop is crossed exactly, on a short straight
run, however sharp the turn there (even a reversal), by small virtual
triangles whose corners are smoothed the same way, or by Dubins paths
where the legs are too short. Manoeuvres are checked against the
obstacles on the sampled curve. ``usv_route`` builds the route on these.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from gateway.planning.transit import EDGE_TOLERANCE_M, Point2


class UsvRouteError(ValueError):
    pass


# Straight run through each stop, each side, in turn radii.
STOP_RUN_IN = 0.25
# Waypoint spacing along the curves, in turn radii (about 30 degrees of heading each).
WAYPOINT_SPACING = 0.5
# The curvature of each corner is found by sampling; this keeps it safely inside the bound.
CURVATURE_SAFETY = 1.01
# Corners sharper than this are not cut (they become a stop-like manoeuvre instead).
MAX_CORNER_RAD = math.radians(170.0)
# Curves shorter than this (m) are drawn as their chord: below it rounding noise in the control
# points dwarfs the true curvature. The heading may jump there by less than 2 MIN_CURVE_M / radius.
MIN_CURVE_M = 1e-3
# Clearance checks sample the curves this finely (metres).
CHECK_SPACING_M = 0.5
# Loops are Dubins paths of arcs drawn as cubics of at most 45 degrees, whose curvature
# exceeds the arc's by 0.05 %: drawn on a slightly larger circle they stay within the bound.
LOOP_RADIUS_FACTOR = 1.01


@dataclass(frozen=True, slots=True)
class Line:
    p0: Point2
    p1: Point2


@dataclass(frozen=True, slots=True)
class Cubic:
    p0: Point2
    p1: Point2
    p2: Point2
    p3: Point2


Segment = Line | Cubic


# --------------------------------------------------------------------------
# cubic Bezier evaluation


def _control(seg: Segment) -> np.ndarray:
    if isinstance(seg, Line):
        a, b = np.asarray(seg.p0), np.asarray(seg.p1)
        return np.array([a, a + (b - a) / 3.0, a + 2.0 * (b - a) / 3.0, b])
    return np.array([seg.p0, seg.p1, seg.p2, seg.p3], dtype=float)


def _derivatives(ctrl: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point, first and second derivative at ``t`` of cubics ``ctrl`` (..., 4, 2): arrays (..., len(t), 2)."""
    p0, p1, p2, p3 = (ctrl[..., i, None, :] for i in range(4))
    s, u = 1.0 - t[:, None], t[:, None]
    point = s**3 * p0 + 3.0 * s**2 * u * p1 + 3.0 * s * u**2 * p2 + u**3 * p3
    d1 = 3.0 * (s**2 * (p1 - p0) + 2.0 * s * u * (p2 - p1) + u**2 * (p3 - p2))
    d2 = 6.0 * (s * (p2 - 2.0 * p1 + p0) + u * (p3 - 2.0 * p2 + p1))
    return point, d1, d2


def _curvature(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    speed = np.hypot(d1[..., 0], d1[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(speed > 1e-12, cross / speed**3, np.inf)


def _bernstein(t: np.ndarray) -> np.ndarray:
    """Matrix (len(t), 4) that takes a cubic's control points to its points at ``t``."""
    s, u = 1.0 - t, t
    return np.stack([s**3, 3.0 * s**2 * u, 3.0 * s * u**2, u**3], axis=-1)


@functools.lru_cache(maxsize=1024)
def _even_bernstein(n: int) -> np.ndarray:
    """``_bernstein`` at n + 1 even steps from 0 to 1 (lengths, clearance checks and waypoints sample so)."""
    basis = _bernstein(np.linspace(0.0, 1.0, n + 1))
    basis.flags.writeable = False  # shared by every caller
    return basis


def segment_point(seg: Segment, t: np.ndarray) -> np.ndarray:
    """Points (n, 2) at parameters ``t`` in [0, 1]."""
    return np.asarray(_bernstein(np.asarray(t, dtype=float)) @ _control(seg))


def even_points(seg: Segment, n: int) -> np.ndarray:
    """``segment_point`` at ``np.linspace(0, 1, n + 1)``."""
    return np.asarray(_even_bernstein(n) @ _control(seg))


def segment_heading(seg: Segment, t: np.ndarray) -> np.ndarray:
    """Heading (radians, atan2 of the tangent in the route's x, y) at ``t``."""
    _, d1, _ = _derivatives(_control(seg), np.asarray(t, dtype=float))
    return np.asarray(np.arctan2(d1[:, 1], d1[:, 0]))


def segment_curvature(seg: Segment, t: np.ndarray) -> np.ndarray:
    """Signed curvature (1/m, positive turning from x to y) at ``t``."""
    _, d1, d2 = _derivatives(_control(seg), np.asarray(t, dtype=float))
    return _curvature(d1, d2)


def _cubic_lengths(ctrl: np.ndarray) -> np.ndarray:
    """``segment_length`` of cubics ``ctrl`` (C, 4, 2), all at once."""
    step = np.diff(_even_bernstein(256) @ ctrl, axis=1)
    return np.asarray(np.hypot(step[..., 0], step[..., 1]).sum(axis=1))


def segment_length(seg: Segment) -> float:
    if isinstance(seg, Line):
        return math.dist(seg.p0, seg.p1)
    step = np.diff(even_points(seg, 256), axis=0)
    return float(np.hypot(step[:, 0], step[:, 1]).sum())


def even_samples(cubics: Sequence[Cubic], spacing: float) -> list[list[Point2]]:
    """Each cubic's ``even_points`` at ``max(2, ceil(segment_length / spacing))`` steps, ends included.

    All at once, those of the same step count in one product: the same
    numbers as one cubic at a time (the same product per cubic).
    """
    if not cubics:
        return []
    ctrl = np.array([(c.p0, c.p1, c.p2, c.p3) for c in cubics], dtype=float)
    steps = [max(2, math.ceil(length / spacing)) for length in _cubic_lengths(ctrl).tolist()]
    out: list[list[Point2]] = [[] for _ in cubics]
    for n in set(steps):
        which = [i for i, m in enumerate(steps) if m == n]
        for i, pts in zip(which, (_even_bernstein(n) @ ctrl[which]).tolist(), strict=True):
            out[i] = [(x, y) for x, y in pts]
    return out


# --------------------------------------------------------------------------
# corner shapes (all in units of the turn radius; curvature scales as 1/size)

_HANDLES = np.linspace(0.02, 1.0, 25)
_T_FINE = np.linspace(0.0, 1.0, 4097)


def _corner_control(delta: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Symmetric corners of deflection ``delta`` (D,) cut 1 along each edge, handles at ``1 - k`` (D, K):
    control points (D, K, 4, 2)."""
    delta = np.asarray(delta, dtype=np.float64)[:, None, None]
    k = np.asarray(k, dtype=np.float64)[..., None]
    zero, one = np.zeros_like(delta), np.ones_like(delta)
    u_in = np.concatenate([one, zero], axis=-1)
    u_out = np.concatenate([np.cos(delta), np.sin(delta)], axis=-1)
    shape = np.broadcast_shapes(u_out.shape, (*k.shape[:-1], 2))
    return np.stack([np.broadcast_to(-u_in, shape), -(1.0 - k) * u_in, (1.0 - k) * u_out,
                     np.broadcast_to(u_out, shape)], axis=-2)


def _bernstein_derivatives(t: np.ndarray) -> np.ndarray:
    """Matrices (2, len(t), 4) that take a cubic's control points to its first and second derivatives at ``t``."""
    s, u = 1.0 - t, t
    d1 = 3.0 * np.stack([-s**2, s**2 - 2.0 * s * u, 2.0 * s * u - u**2, u**2], axis=-1)
    d2 = 6.0 * np.stack([s, u - 2.0 * s, s - 2.0 * u, u], axis=-1)
    return np.stack([d1, d2])


# corner peaks are sought on every FINE_PER_SPARSE-th of the fine samples, then on the fine ones about them
FINE_PER_SPARSE = 32
_BASIS_FINE = _bernstein_derivatives(_T_FINE)
_BASIS_SPARSE = _BASIS_FINE[:, ::FINE_PER_SPARSE]
_NEAR = np.arange(-FINE_PER_SPARSE, FINE_PER_SPARSE + 1)


def _abs_curvature(basis: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
    """|curvature| (..., T) from derivative matrices ``basis`` (2, ..., T, 4) and control points (..., 4, 2)."""
    d1, d2 = basis @ ctrl
    cross = np.abs(d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])
    speed = np.hypot(d1[..., 0], d1[..., 1])
    return np.asarray(np.divide(cross, speed**3, out=np.full_like(cross, np.inf), where=speed > 1e-12))


def _fine_peaks(ctrl: np.ndarray) -> np.ndarray:
    """Peak |curvature| over ``_T_FINE`` of cubics ``ctrl`` (D, 4, 2), from a fraction of the samples.

    A corner's curvature is smooth, with one peak or two (one each side of
    the middle): the largest of the fine samples lies within a sparse step
    of a local maximum of the sparse ones. (Derivatives by basis matrices,
    not as ``_derivatives`` computes them: the same to a few ulps.)
    """
    sparse = _abs_curvature(_BASIS_SPARSE[:, None], ctrl)
    rises = sparse[:, 1:] >= sparse[:, :-1]
    top = np.ones_like(sparse, dtype=bool)  # no lower neighbour
    top[:, 1:] &= rises
    top[:, :-1] &= ~rises | (sparse[:, :-1] == sparse[:, 1:])
    rows, cols = np.nonzero(top)
    near = np.minimum(np.maximum(cols[:, None] * FINE_PER_SPARSE + _NEAR, 0), len(_T_FINE) - 1)
    peak = np.asarray(sparse.max(axis=1))
    np.maximum.at(peak, rows, _abs_curvature(_BASIS_FINE[:, near], ctrl[rows]).max(axis=1))
    return peak


def _coarse_peaks(ctrl: np.ndarray) -> np.ndarray:
    """Peak |curvature| over the sparse samples (129) of cubics ``ctrl`` (D, K, 4, 2): (D, K)."""
    return np.asarray(_abs_curvature(_BASIS_SPARSE[:, None, None], ctrl).max(axis=-1))


@functools.cache
def _handle_table() -> np.ndarray:
    """The handle ratio that minimises a corner's peak curvature, at every whole degree 0..179.

    All degrees at once (a grid search, then a finer one about the best),
    in a few blocks so the temporaries stay small.
    """
    out = np.zeros(180)
    for first in range(1, 180, 30):
        delta = np.radians(np.arange(first, min(first + 30, 180), dtype=np.float64))
        coarse = _coarse_peaks(_corner_control(delta, np.broadcast_to(_HANDLES, (len(delta), len(_HANDLES)))))
        best = _HANDLES[np.argmin(coarse, axis=1)]
        fine = np.clip(best[:, None] + np.linspace(-0.04, 0.04, 41), 0.005, 1.0)
        curv = _coarse_peaks(_corner_control(delta, fine))
        out[first:first + len(delta)] = fine[np.arange(len(delta)), np.argmin(curv, axis=1)]
    return out


# _corner's results by |deflection|; emptied now and then so that a long run does not grow it for ever
_CORNERS: dict[float, tuple[float, float]] = {}
MAX_CORNERS_KEPT = 1 << 16


def _corners(deltas: Sequence[float]) -> list[tuple[float, float]]:
    """``_corner`` of each of ``deltas``, those not known yet computed together."""
    todo = sorted({a for a in map(abs, deltas) if a and a not in _CORNERS})
    if todo:
        if len(_CORNERS) > MAX_CORNERS_KEPT:
            _CORNERS.clear()
        small = [d for d in todo if d < 1e-12]
        _CORNERS.update((d, (0.0, 0.0)) for d in small)
        todo = todo[len(small):]
    if todo:
        # the table starts at 1 deg (its entry 0 is never computed): a corner that turns by less than
        # half a degree takes 1 deg's handle ratio, which is near that of every small deflection
        k = _handle_table()[[min(max(round(math.degrees(d)), 1), 179) for d in todo]]
        delta, h = np.array(todo), 1.0 - k
        ctrl = np.zeros((len(todo), 4, 2))  # _corner_control's, without its broadcasting
        ctrl[:, 0, 0], ctrl[:, 1, 0] = -1.0, -h
        ctrl[:, 3, 0], ctrl[:, 3, 1] = np.cos(delta), np.sin(delta)
        ctrl[:, 2] = h[:, None] * ctrl[:, 3]
        kappa = _fine_peaks(ctrl)
        _CORNERS.update(zip(todo, zip((kappa * CURVATURE_SAFETY).tolist(), k.tolist(), strict=True), strict=True))
    return [_CORNERS[abs(d)] if d else (0.0, 0.0) for d in deltas]


def _corner(delta: float) -> tuple[float, float]:
    """(cut length, handle ratio) of a corner of deflection ``|delta|`` for a unit turn radius.

    The corner cut ``c`` along each edge has peak curvature ``kappa_1 / c``,
    where ``kappa_1`` is that of the unit cut: ``c = kappa_1`` meets the bound.
    """
    return _corners([delta])[0]


def corner_cut(delta: float, turn_radius: float) -> float:
    """Cut length (m) along each edge of a corner of deflection ``delta`` (rad) within ``turn_radius``."""
    return _corner(delta)[0] * turn_radius


@functools.cache
def _cut_table() -> np.ndarray:
    """Unit corner cut at every whole degree 0..179, for choosing stop shapes quickly."""
    return np.array([0.0, *(cut for cut, _ in _corners(np.radians(np.arange(1, 180, dtype=np.float64)).tolist()))])


_DEGREES = np.arange(180.0)


def _cut_approx(delta: np.ndarray) -> np.ndarray:
    return np.asarray(np.interp(np.degrees(delta), _DEGREES, _cut_table()))


def _stop_half(phi: float, turn_away: float) -> tuple[float, float, float, float]:
    """(e, r, cut at P, cut at W) in turn radii for a stop half turning ``phi`` via ``turn_away`` at P.

    Triangle S (the stop), P (on the leg, e before S), W (r before S on the
    run): its angles are ``turn_away`` at P, ``phi`` at S and the rest at W,
    so its sides follow the law of sines; it is scaled up until W's cut
    leaves the straight run and the cuts at P and W fit on PW.
    """
    (c_p, _), (c_w, _) = _corners([turn_away, phi + turn_away])
    scale = max((c_w + STOP_RUN_IN) / math.sin(turn_away), (c_p + c_w) / math.sin(phi))
    return scale * math.sin(phi + turn_away), scale * math.sin(turn_away), c_p, c_w


TURN_AWAY_STEPS = 400
_STEPS = np.arange(float(TURN_AWAY_STEPS))


def _turn_aways(phis: Sequence[float]) -> list[float]:
    """The turn-away angle at P that keeps a stop half small (its claim on the leg plus its run), per ``phi``.

    For small turns the best angle goes as the square root of ``phi``, hence
    the geometric grid: ``np.geomspace(1e-4, pi - phi - 2 deg, 400)``, each
    step of it as numpy takes it, for all the turns at once.
    """
    phi = np.array(phis, dtype=float)[:, None]
    top = math.pi - phi - math.radians(2.0)
    low, high = np.log10(1e-4), np.log10(top)
    exponent = _STEPS * ((high - low) / (TURN_AWAY_STEPS - 1)) + low
    exponent[:, -1:] = high
    away = np.power(10.0, exponent)
    away[:, :1], away[:, -1:] = 1e-4, top
    c_p, c_w = _cut_approx(away), _cut_approx(phi + away)
    sin_away = np.sin(away)
    scale = np.maximum((c_w + STOP_RUN_IN) / sin_away, (c_p + c_w) / np.array([[math.sin(p)] for p in phis]))
    size = scale * np.sin(phi + away) + c_p + scale * sin_away
    return [float(a) for a in away[np.arange(len(phis)), np.argmin(size, axis=1)]]


def _turn_away(phi: float) -> float:
    return _turn_aways([phi])[0]


def stop_reach(turn_radius: float) -> tuple[float, float]:
    """(claim along each leg, reach from the stop) of a stop where the route reverses, in metres."""
    e, r, c_p, _ = _stop_half(math.pi / 2, _turn_away(math.pi / 2))
    return (e + c_p) * turn_radius, (e + c_p + r) * turn_radius


def leg_margin(margin: float, turn_radius: float) -> float:
    """Margin for the straight legs, so that their smoothed corners keep ``margin``.

    Round an obstacle the legs turn at most 45 degrees at each vertex of the
    transit ring; such a corner leaves its edges by at most half its cut
    times sin 45 degrees, and two such cuts fit on the ring's 45-degree
    chords once the ring's radius is about one turn radius.
    """
    cut = corner_cut(math.pi / 4, turn_radius)
    return max(margin + 0.5 * cut * math.sin(math.pi / 4) + EDGE_TOLERANCE_M, cut / math.tan(math.pi / 8))


def clearance_tolerance(margin: float) -> float:
    """How far inside ``margin`` the route may dip: shapely's polygonal buffers (16 chords a quarter turn)."""
    return EDGE_TOLERANCE_M + margin * (1.0 - math.cos(math.pi / 64)) + 1e-6


# --------------------------------------------------------------------------
# geometry helpers


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v / np.hypot(v[0], v[1]))


def _rot90(v: np.ndarray) -> np.ndarray:
    return np.array([-v[1], v[0]])


def _angle(u: np.ndarray | Point2, v: np.ndarray | Point2) -> float:
    """Signed angle from u to v."""
    return math.atan2(float(u[0] * v[1] - u[1] * v[0]), float(u[0] * v[0] + u[1] * v[1]))


def as_point(v: np.ndarray) -> Point2:
    return (float(v[0]), float(v[1]))


def clearance(p: Point2, obstacles: tuple[Polygon, ...]) -> float:
    return float(_distances(obstacles, p).min()) if obstacles else math.inf


def _distances(obstacles: tuple[Polygon, ...], p: Point2) -> np.ndarray:
    """Each obstacle's distance from ``p`` (in one call: a route measures thousands)."""
    return np.asarray(shapely.distance(_obstacle_array(obstacles), shapely.points(p)))


# --------------------------------------------------------------------------
# smoothing a polyline whose corners carry their cut lengths


def _direction(a: Point2, b: Point2) -> Point2:
    """Unit vector from a to b (NaN where they coincide, as numpy's would be)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = math.hypot(dx, dy)
    return (dx / length, dy / length) if length else (math.nan, math.nan)


def _corner_cubic(v: Point2, u_in: Point2, u_out: Point2, unit_cut: float, k: float,
                  turn_radius: float) -> tuple[Cubic, float]:
    d = unit_cut * turn_radius
    h = (1.0 - k) * d
    return Cubic((v[0] - d * u_in[0], v[1] - d * u_in[1]), (v[0] - h * u_in[0], v[1] - h * u_in[1]),
                 (v[0] + h * u_out[0], v[1] + h * u_out[1]), (v[0] + d * u_out[0], v[1] + d * u_out[1])), d


def smooth(vertices: Sequence[Point2], turn_radius: float,
            bridges: dict[int, tuple[Segment, ...]] | None = None) -> tuple[list[Segment], list[int]]:
    """Lines and corner cubics along ``vertices``; for each vertex, the segment index ending at it (or -1).

    ``bridges[i]`` flies the edge from vertex i to i + 1 by the given
    segments instead (Dubins paths and loops; both ends are then kept
    exactly). A vertex where the polyline goes straight on (stops on their
    run) or that ends a bridge or a line into a bridge is reached exactly;
    cut corners have no segment ending exactly at them.

    In plain floats: the route smooths thousands of short polylines, and
    numpy's cost per call on 2-vectors far exceeds their arithmetic.
    """
    bridges = {} if bridges is None else bridges
    pinned = {i for i in bridges} | {i + 1 for i in bridges}
    n = len(vertices)
    edges = [_direction(a, b) for a, b in itertools.pairwise(vertices)]
    cuts = [0.0] * n
    corners: dict[int, Cubic] = {}
    turns: list[int] = []
    for i in range(1, n - 1):
        if turn_radius > 0.0 and i not in pinned:
            (x0, y0), (x1, y1), (x2, y2) = vertices[i - 1], vertices[i], vertices[i + 1]
            ax, ay, bx, by = x1 - x0, y1 - y0, x2 - x1, y2 - y1
            if abs(math.atan2(ax * by - ay * bx, ax * bx + ay * by)) > 1e-9:
                turns.append(i)
    shapes = _corners([_angle(edges[i - 1], edges[i]) for i in turns])
    for i, (unit_cut, k) in zip(turns, shapes, strict=True):
        corner, cut = _corner_cubic(vertices[i], edges[i - 1], edges[i], unit_cut, k, turn_radius)
        if cut >= MIN_CURVE_M:
            corners[i], cuts[i] = corner, cut
    segments: list[Segment] = []
    ends = [-1] * n
    for i in range(n - 1):
        if i in corners:
            segments.append(corners[i])
        if i in bridges:
            segments.extend(bridges[i])
            ends[i + 1] = len(segments) - 1
            continue
        (ux, uy), (x0, y0), (x1, y1) = edges[i], vertices[i], vertices[i + 1]
        a = (x0 + cuts[i] * ux, y0 + cuts[i] * uy)
        b = (x1 - cuts[i + 1] * ux, y1 - cuts[i + 1] * uy)
        if (b[0] - a[0]) * ux + (b[1] - a[1]) * uy > 1e-9:
            segments.append(Line(a if cuts[i] else vertices[i], b if cuts[i + 1] else vertices[i + 1]))
        elif cuts[i + 1] == 0.0 and segments and isinstance(segments[-1], Cubic):
            # the corner before runs right up to this vertex: end it there exactly
            c = segments[-1]
            segments[-1] = Cubic(c.p0, c.p1, c.p2, vertices[i + 1])
        if cuts[i + 1] == 0.0:
            ends[i + 1] = len(segments) - 1
    return segments, ends


def _keeps_clear(segments: Sequence[Segment], obstacles: tuple[Polygon, ...], floor: float,
                 turn_radius: float) -> bool:
    """Whether every point of ``segments`` is at least ``floor`` from every obstacle (curves sampled)."""
    if not obstacles or not segments:
        return True
    sag = CHECK_SPACING_M**2 / (8.0 * turn_radius) if turn_radius > 0.0 else 0.0
    boxes = _boxes(obstacles)
    # Most manoeuvres are nowhere near an obstacle. A cubic lies in its control points' box (its points
    # are their convex combinations): where no such box comes within ``floor + sag`` and a millimetre
    # (far above the samples' rounding) of an obstacle's, no samples' box below comes near one either.
    hull = np.array([(seg.p0, seg.p1, seg.p2, seg.p3) if isinstance(seg, Cubic) else (seg.p0, seg.p0, seg.p1, seg.p1)
                     for seg in segments])
    far = np.maximum(np.maximum(boxes[None, :, :2] - hull.max(axis=1)[:, None, :],
                                hull.min(axis=1)[:, None, :] - boxes[None, :, 2:]), 0.0)
    if not np.any(np.hypot(far[..., 0], far[..., 1]) < floor + sag + 1e-3):
        return True
    cubics = [seg for seg in segments if isinstance(seg, Cubic)]
    samples: Iterator[np.ndarray] = iter(())
    if cubics:
        ctrl = np.array([(cubic.p0, cubic.p1, cubic.p2, cubic.p3) for cubic in cubics])
        counts = np.maximum(2, np.ceil(_cubic_lengths(ctrl) / CHECK_SPACING_M)).astype(int).tolist()
        samples = iter([_even_bernstein(m) @ points for m, points in zip(counts, ctrl, strict=True)])
    paths = [np.array([seg.p0, seg.p1]) if isinstance(seg, Line) else next(samples) for seg in segments]
    need = np.array([floor if isinstance(seg, Line) else floor + sag for seg in segments])
    starts = np.cumsum([0] + [len(p) for p in paths[:-1]])
    every = np.concatenate(paths)
    lo, hi = np.minimum.reduceat(every, starts), np.maximum.reduceat(every, starts)
    # a box's distance never exceeds its contents': only pairs whose boxes come nearer than
    # ``need`` (and a micrometre, against rounding) are measured exactly
    gap = np.maximum(np.maximum(boxes[None, :, :2] - hi[:, None, :], lo[:, None, :] - boxes[None, :, 2:]), 0.0)
    seg_i, obs_i = np.nonzero(np.hypot(gap[..., 0], gap[..., 1]) < need[:, None] + 1e-6)
    if not len(seg_i):
        return True
    near = np.unique(seg_i)
    lines = np.empty(len(segments), dtype=object)
    lines[near] = shapely.linestrings(np.concatenate([paths[i] for i in near]),
                                      indices=np.repeat(np.arange(len(near)), [len(paths[i]) for i in near]))
    return not np.any(shapely.distance(np.asarray(obstacles, dtype=object)[obs_i], lines[seg_i]) < need[seg_i])


@functools.lru_cache(maxsize=64)
def _obstacle_array(obstacles: tuple[Polygon, ...]) -> np.ndarray:
    return np.asarray(obstacles, dtype=object).reshape(-1)


@functools.lru_cache(maxsize=64)
def _boxes(obstacles: tuple[Polygon, ...]) -> np.ndarray:
    """The obstacles' bounding boxes (n, 4: x0, y0, x1, y1), per obstacle set (a route checks thousands of curves)."""
    return np.asarray(shapely.bounds(np.asarray(obstacles, dtype=object)), dtype=float).reshape(-1, 4)


# --------------------------------------------------------------------------
# Dubins paths (the last resort where the edges are short)

TAU = 2.0 * math.pi


def _dubins_words(alpha: float, beta: float, d: float) -> dict[str, tuple[float, float, float]]:
    """The six Dubins words' (t, p, q) in the normalised frame (unit radius), those that exist.

    Headings ``alpha``, ``beta`` are measured from the start-to-goal line,
    ``d`` is the distance over the radius (Shkel and Lumelsky's formulas).
    """
    sa, sb, ca, cb = math.sin(alpha), math.sin(beta), math.cos(alpha), math.cos(beta)
    cab = math.cos(alpha - beta)
    out: dict[str, tuple[float, float, float]] = {}
    p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sa - sb)
    if p2 >= 0.0:
        t1 = math.atan2(cb - ca, d + sa - sb)
        out["LSL"] = ((t1 - alpha) % TAU, math.sqrt(p2), (beta - t1) % TAU)
    p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sb - sa)
    if p2 >= 0.0:
        t1 = math.atan2(ca - cb, d - sa + sb)
        out["RSR"] = ((alpha - t1) % TAU, math.sqrt(p2), (t1 - beta) % TAU)
    p2 = -2.0 + d * d + 2.0 * cab + 2.0 * d * (sa + sb)
    if p2 >= 0.0:
        p = math.sqrt(p2)
        t0 = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out["LSR"] = ((t0 - alpha) % TAU, p, (t0 - beta) % TAU)
    p2 = -2.0 + d * d + 2.0 * cab - 2.0 * d * (sa + sb)
    if p2 >= 0.0:
        p = math.sqrt(p2)
        t0 = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out["RSL"] = ((alpha - t0) % TAU, p, (beta - t0) % TAU)
    c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sa - sb)) / 8.0
    if abs(c) <= 1.0:
        phi = math.atan2(ca - cb, d - sa + sb)
        p = (TAU - math.acos(c)) % TAU
        t = (alpha - phi + p / 2.0) % TAU
        out["RLR"] = (t, p, (alpha - beta - t + p) % TAU)
    c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sb - sa)) / 8.0
    if abs(c) <= 1.0:
        phi = math.atan2(ca - cb, d + sa - sb)
        p = (TAU - math.acos(c)) % TAU
        t = (-alpha - phi + p / 2.0) % TAU
        out["LRL"] = (t, p, (beta - alpha - t + p) % TAU)
    return out


def _arc(x: float, y: float, heading: float, turn: float, rho: float) -> tuple[list[Segment], float, float, float]:
    """An arc turning ``turn`` (signed, left positive) as cubics of at most 45 degrees; and its end pose."""
    pieces = max(1, math.ceil(abs(turn) / (math.pi / 4) - 1e-9))
    step = turn / pieces
    handle = 4.0 / 3.0 * math.tan(abs(step) / 4.0) * rho
    side = 1.0 if turn > 0.0 else -1.0
    cx, cy = x - side * rho * math.sin(heading), y + side * rho * math.cos(heading)
    out: list[Segment] = []
    for _ in range(pieces):
        end = heading + step
        ex, ey = cx + side * rho * math.sin(end), cy - side * rho * math.cos(end)
        out.append(Cubic((x, y), (x + handle * math.cos(heading), y + handle * math.sin(heading)),
                         (ex - handle * math.cos(end), ey - handle * math.sin(end)), (ex, ey)))
        x, y, heading = ex, ey, end
    return out, x, y, heading


def _dubins(p: Point2, h0: float, q: Point2, h1: float, turn_radius: float) -> list[tuple[Segment, ...]]:
    """Dubins paths from ``p`` heading ``h0`` to ``q`` heading ``h1`` (one per word that exists), shortest first."""
    rho = turn_radius * LOOP_RADIUS_FACTOR
    dx, dy = q[0] - p[0], q[1] - p[1]
    theta = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-12 else 0.0
    paths: list[tuple[float, tuple[Segment, ...]]] = []
    for word, params in _dubins_words((h0 - theta) % TAU, (h1 - theta) % TAU, math.hypot(dx, dy) / rho).items():
        x, y, heading = p[0], p[1], h0
        segments: list[Segment] = []
        for letter, amount in zip(word, params, strict=True):
            if amount < 1e-9:
                continue
            if letter != "S" and amount * rho < MIN_CURVE_M:  # too short to draw as a curve
                _, ex, ey, heading = _arc(x, y, heading, amount if letter == "L" else -amount, rho)
                segments.append(Line((x, y), (ex, ey)))
                x, y = ex, ey
            elif letter == "S":
                end = (x + amount * rho * math.cos(heading), y + amount * rho * math.sin(heading))
                segments.append(Line((x, y), end))
                x, y = end
            else:
                arc, x, y, heading = _arc(x, y, heading, amount if letter == "L" else -amount, rho)
                segments.extend(arc)
        if not segments:
            continue
        last = segments[-1]  # end exactly on the goal
        segments[-1] = Line(last.p0, q) if isinstance(last, Line) else Cubic(last.p0, last.p1, last.p2, q)
        paths.append((sum(params), tuple(segments)))
    return [segs for _, segs in sorted(paths, key=lambda item: item[0])]


@dataclass(frozen=True, slots=True)
class _Manoeuvre:
    vertices: tuple[Point2, ...]  # replaces the vertex (a stop stays in it, exactly)
    claim_in: float  # length of the incoming edge it uses, from the vertex back
    claim_out: float  # length of the outgoing edge it uses
    bridges: tuple[tuple[int, tuple[Segment, ...]], ...] = ()  # edges (by index in vertices) flown as given


def _stop_manoeuvre(s: Point2, u_in: np.ndarray, u_out: np.ndarray, psi: np.ndarray,
                    turn_radius: float) -> _Manoeuvre | None:
    """Cross the stop ``s`` heading ``psi``: incoming half P, W then S, outgoing half S, W', P'."""
    sv = np.asarray(s, dtype=float)
    phi_in, phi_out = abs(_angle(u_in, psi)), abs(_angle(psi, u_out))
    if max(phi_in, phi_out) > math.radians(170.0):
        return None
    before: list[Point2] = []
    after: list[Point2] = []
    claim_in = claim_out = 0.0
    turns = [phi for phi in (phi_in, phi_out) if phi > 1e-9]
    away = iter(_turn_aways(turns) if turns else [])
    if phi_in > 1e-9:
        e, r, c_p, _ = _stop_half(phi_in, next(away))
        before = [as_point(sv - e * turn_radius * u_in), as_point(sv - r * turn_radius * psi)]
        claim_in = (e + c_p) * turn_radius
    if phi_out > 1e-9:
        e, r, c_p, _ = _stop_half(phi_out, next(away))
        after = [as_point(sv + r * turn_radius * psi), as_point(sv + e * turn_radius * u_out)]
        claim_out = (e + c_p) * turn_radius
    return _Manoeuvre((*before, s, *after), claim_in, claim_out)


def _headings(s: Point2, u_in: np.ndarray, u_out: np.ndarray, obstacles: tuple[Polygon, ...]) -> list[np.ndarray]:
    """Candidate headings through a stop, preferred first."""
    bisector = u_in + u_out
    out: list[np.ndarray] = []
    if np.hypot(*bisector) > 1e-6:
        out.append(_unit(bisector))
    else:
        out.extend([_rot90(u_in), -_rot90(u_in)])
    if obstacles:
        stop = Point(s)
        nearest = obstacles[int(np.argmin(_distances(obstacles, s)))].exterior  # the first of the nearest
        q = nearest.interpolate(nearest.project(stop))  # the stop is outside, so on the boundary
        normal = np.array([s[0] - q.x, s[1] - q.y])
        if np.hypot(*normal) > 1e-9:
            tangent = _rot90(_unit(normal))
            out.extend(sorted([tangent, -tangent], key=lambda t: -float(t @ (u_in + u_out))))
    out.extend([u_in, u_out, _rot90(u_in), -_rot90(u_in)])
    return out


def _heading(u: np.ndarray) -> float:
    return math.atan2(float(u[1]), float(u[0]))


@dataclass(frozen=True, slots=True)
class _Edge:
    """Where a manoeuvre joins the polyline: along ``u`` from (or back to) ``base``, at most ``room`` of it."""
    base: Point2
    u: np.ndarray
    room: float


def _candidates(vertex: Point2, is_stop: bool, entry: _Edge, exit: _Edge, obstacles: tuple[Polygon, ...],
                floor: float, turn_radius: float) -> Iterator[_Manoeuvre | None]:
    """Manoeuvres for a vertex, preferred first.

    A corner cut (not at stops); a crossing on a straight run for each
    candidate heading; a Dubins loop from the vertex back to it (which needs
    no edge at all); Dubins paths from the incoming edge through the vertex
    to the outgoing edge, for each heading, using most or half of the room,
    directly or by way of a turning point beside the crossing (each path
    the shortest that keeps clear). Where the edges are not the vertex's own
    (the manoeuvre spans neighbouring turns) only the Dubins paths apply.
    """
    u_in, u_out, room_in, room_out = entry.u, exit.u, entry.room, exit.room
    span = entry.base != vertex or exit.base != vertex
    if turn_radius == 0.0:
        yield _Manoeuvre((vertex,), 0.0, 0.0)
        return
    if not span:
        delta = abs(_angle(u_in, u_out))
        if not is_stop and delta <= MAX_CORNER_RAD:
            cut = corner_cut(delta, turn_radius)
            yield _Manoeuvre((vertex,), cut, cut)
    # only once the corner cut is refused: most turns take it, and finding the nearest obstacle costs more
    headings = _headings(vertex, u_in, u_out, obstacles)
    if not span:
        for psi in headings:
            yield _stop_manoeuvre(vertex, u_in, u_out, psi, turn_radius)
        for loop in _dubins(vertex, _heading(u_in), vertex, _heading(u_out), turn_radius):
            yield _Manoeuvre((vertex, vertex), 0.0, 0.0, ((0, loop),))

    Pose = tuple[Point2, float]
    found: dict[tuple[Pose, Pose], tuple[Segment, ...] | None] = {}

    def dubins(p: Pose, q: Pose) -> tuple[Segment, ...] | None:
        """The shortest clear Dubins path from pose p to pose q, if any."""
        if (p, q) not in found:
            paths = _dubins(p[0], p[1], q[0], q[1], turn_radius)
            found[(p, q)] = next((d for d in paths if _keeps_clear(d, obstacles, floor, turn_radius)), None)
        return found[(p, q)]

    v = np.asarray(vertex, dtype=float)
    rho = turn_radius * LOOP_RADIUS_FACTOR
    # turning points beside the crossing (ahead, aside, in turn radii; whether heading back): on
    # its line to leave or reach it straight, or to one side to turn round where the route doubles back
    vias = [(x, 0.0, False) for x in (1.0, 2.0, 3.0)] + [(x, y, True) for x in (1.0, 2.0, 3.0) for y in (2.0, -2.0)]
    for fraction in (0.9, 0.45):  # never all of it, so that no edge is left of zero length
        claim_in, claim_out = fraction * room_in, fraction * room_out
        a: Pose = (as_point(np.asarray(entry.base) - claim_in * u_in), _heading(u_in))
        b: Pose = (as_point(np.asarray(exit.base) + claim_out * u_out), _heading(u_out))
        for psi in headings:
            cross: Pose = (vertex, _heading(psi))
            into = _chain(dubins, [a, cross], [[a, (as_point(v - x * rho * psi + y * rho * _rot90(psi)),
                                                    _heading(-psi if back else psi)), cross] for x, y, back in vias])
            away = _chain(dubins, [cross, b], [[cross, (as_point(v + x * rho * psi + y * rho * _rot90(psi)),
                                                       _heading(-psi if back else psi)), b] for x, y, back in vias])
            if into and away:
                poses = [*into[0][:-1], *away[0]]
                yield _Manoeuvre(tuple(q[0] for q in poses), claim_in, claim_out,
                                 tuple(enumerate([*into[1], *away[1]])))


def _chain(dubins: Callable[[tuple[Point2, float], tuple[Point2, float]], tuple[Segment, ...] | None],
           direct: list[tuple[Point2, float]], detours: list[list[tuple[Point2, float]]]
           ) -> tuple[list[tuple[Point2, float]], list[tuple[Segment, ...]]] | None:
    """The first of ``direct`` and then ``detours`` (lists of poses) joined by clear Dubins paths."""
    for poses in [direct, *detours]:
        paths: list[tuple[Segment, ...]] = []
        for p, q in itertools.pairwise(poses):
            path = dubins(p, q)
            if path is None:
                break
            paths.append(path)
        else:
            return poses, paths
    return None


# Manoeuvres may take in this many turns on either side of a vertex whose own edges are too short.
MAX_SPAN = 2


def smooth_legs(vertices: list[Point2], is_stop: list[bool], edge_margins: list[float],
                 obstacles: tuple[Polygon, ...], margin: float, turn_radius: float
                 ) -> tuple[list[Point2], list[int], dict[int, tuple[Segment, ...]]]:
    """Replace each interior vertex by the first manoeuvre that fits its edges and keeps clear.

    Vertices are taken in route order; each may use what its predecessor left
    of the incoming edge and half of the outgoing one (all of it before the
    route's end). Where nothing fits, a Dubins manoeuvre may take in up to
    ``MAX_SPAN`` turns (never stops) before and after the vertex, joining
    the polyline on farther edges. Returns the expanded polyline, per input
    vertex its index in it, and the bridged edges by index.
    """
    n = len(vertices)
    out: list[Point2] = [vertices[0]]
    bridges: dict[int, tuple[Segment, ...]] = {}
    where = [0]
    # per vertex placed on its own: len(out) before it and what its predecessor used of its incoming edge
    placed: dict[int, tuple[int, float]] = {}
    left_over = 0.0  # what the previous manoeuvre used of the current incoming edge
    tol = clearance_tolerance(margin)
    pts = [np.asarray(p, dtype=float) for p in vertices]
    spans = sorted(itertools.product(range(MAX_SPAN + 1), repeat=2), key=lambda bf: (bf[0] + bf[1], bf[0]))
    i = 1
    while i < n - 1:
        chosen: tuple[_Manoeuvre, int, int] | None = None
        for back, ahead in spans:
            k, j = i - back, i + ahead  # the manoeuvre joins edge k-1 -> k and leaves on edge j -> j+1
            if k < 1 or j > n - 2 or any(is_stop[m] for m in [*range(k, i), *range(i + 1, j + 1)]):
                continue
            if back and any(m not in placed for m in range(k, i)):
                continue
            before = placed[k][1] if back else left_over
            entry = _Edge(vertices[k], _unit(pts[k] - pts[k - 1]), math.dist(vertices[k - 1], vertices[k]) - before)
            length = math.dist(vertices[j], vertices[j + 1])
            exit = _Edge(vertices[j], _unit(pts[j + 1] - pts[j]), length if j + 1 == n - 1 else length / 2.0)
            floor = min([margin, *edge_margins[k - 1:j + 1]]) - tol
            for cand in _candidates(vertices[i], is_stop[i], entry, exit, obstacles, floor, turn_radius):
                if cand is None or cand.claim_in > entry.room + 1e-9 or cand.claim_out > exit.room + 1e-9:
                    continue
                # the manoeuvre with what it uses of its edges (Dubins paths start and end there already)
                first = as_point(pts[k] - cand.claim_in * entry.u) if cand.claim_in else vertices[k - 1]
                last = as_point(pts[j] + cand.claim_out * exit.u) if cand.claim_out else vertices[j + 1]
                head = [first] if math.dist(first, cand.vertices[0]) > 1e-9 else []
                tail = [last] if math.dist(last, cand.vertices[-1]) > 1e-9 else []
                segments, _ = smooth([*head, *cand.vertices, *tail], turn_radius,
                                      {m + len(head): path for m, path in cand.bridges})
                if _keeps_clear(segments, obstacles, floor, turn_radius):
                    chosen = (cand, k, j)
                    break
            if chosen:
                break
        if chosen is None:
            v = vertices[i]
            kind = "stop" if is_stop[i] else "turn"
            raise UsvRouteError(
                f"no room to smooth the USV's {kind} at ({v[0]:.1f}, {v[1]:.1f}) with a turn radius of "
                f"{turn_radius} m keeping {margin} m from the obstacles (edges of "
                f"{math.dist(vertices[i - 1], v):.1f} m and {math.dist(v, vertices[i + 1]):.1f} m); move the point "
                "away from the obstacles or other stops, or lower the turn radius")
        cand, k, j = chosen
        if k < i:  # undo the turns it takes in
            del out[placed[k][0]:]
            del where[k:]
            bridges = {m: path for m, path in bridges.items() if m < len(out)}
        if k == i == j:  # a later manoeuvre may take this one in
            placed[i] = (len(out), left_over)
        bridges.update((len(out) + m, path) for m, path in cand.bridges)
        here = len(out) + cand.vertices.index(vertices[i]) if is_stop[i] else len(out)
        where.extend([here] * (j - k + 1))
        out.extend(cand.vertices)
        left_over = cand.claim_out
        i = j + 1
    if n > 1:
        where.append(len(out))
        out.append(vertices[-1])
    return out, where, bridges
