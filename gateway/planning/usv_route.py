"""The USV's concealed drop route: every beacon dropped before the AUV needs it.

The USV visits the drop points and some decoy stops, then returns home. An
observer who follows it sees a boat that stops (and turns) at places it
chooses in an order that owes nothing to the lawnmower; the route is built
in four steps.

1. **Stops.** The drop points plus ``decoys`` extra stops (about half the
   drops by default) drawn at random in the drops' bounding box grown a
   bit, each with room for its stop manoeuvre clear of the obstacles and of
   the other stops, and reachable from the start.
2. **Order.** Travel between stops is estimated by the length of the
   shortest obstacle-free path. The deadline order (drops by deadline, then
   the decoys nearest-neighbour) is the reference. A random walk of
   relocation moves (take one stop out, put it back at a random place)
   starts from it; a move is kept only while the order's estimated start
   delay, ``max(0, max_k(arrival_k - deadline_k))``, stays within
   ``slack_s`` of the reference's and its length within ``LENGTH_SLACK``
   of the reference's. Where the deadlines leave room the order is well
   mixed; where they are tight it stays close to the deadline order. The
   random order is then built as a smoothed route, and the deadline order
   too unless the random one delays the AUV by ``slack_s`` at most; if the
   random one needs more than ``slack_s`` of extra delay on the smoothed
   route, the deadline order is used instead, so the returned route never
   costs the AUV more than ``slack_s`` beyond the deadline order's delay
   (``inf`` when only the random order could be smoothed).
3. **Legs.** Consecutive stops are joined by ``shortest_path`` on the
   visibility graph of the obstacles buffered by the leg margin, ``margin``
   grown so that a corner cut keeps ``margin`` and fits the buffer's short
   edges (legs ending at a stop nearer an obstacle than that use the stop's
   own clearance).
4. **Smoothing.** Every corner of the resulting polyline becomes a cubic
   Bezier tangent to both edges (G1: the heading is continuous), its cut
   length along each edge chosen so that its curvature never exceeds
   ``1 / turn_radius`` (the cubic's peak curvature scales as one over its
   size, so the unit shape's peak, found once, gives the cut). A stop is
   crossed on a short straight run (``STOP_RUN_IN`` turn radii each side)
   along a heading ``psi`` (the legs' bisector, else the tangent to the
   nearest obstacle or one leg's direction): each half of the stop is a
   virtual triangle (leave the leg at P turning away, turn back at W onto
   the run) whose corners are smoothed the same way, so the route passes
   exactly through the stop whatever the turn, even a full reversal.
   Where the edges are too short for that, the vertex gets a Dubins loop
   from itself back to itself, or Dubins paths (arcs of ``1.01`` turn
   radii drawn as cubics) from its incoming edge through the stop to its
   outgoing edge, perhaps by a turning point beside it or taking in up to
   ``MAX_SPAN`` neighbouring turns. Candidates are tried in that order;
   the first that fits the edges and keeps ``margin`` from every obstacle
   (checked on the sampled curve) is used. Stops closer together than a
   few turn radii that are also squeezed against an obstacle may find
   none, and so may a stop on one obstacle's margin where another
   obstacle's margin comes within a turning circle of it (where the two
   margins meet no USV can turn): ``UsvRouteError`` says where.

``points`` samples the smoothed route for MAVLink waypoints: the ends of
every straight and about every ``WAYPOINT_SPACING`` turn radii along the
curves, each stop exactly (``drop_after`` is the first pass where a loop
brings the USV back through it). Arrival times are the length of that
polyline (the route as flown waypoint to waypoint) at the USV's speed;
the curves themselves are a little longer.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numba
import numpy as np
from shapely.geometry import Polygon

from gateway.planning.transit import Point2, TransitError, Transits
from gateway.planning.usv_curves import (
    WAYPOINT_SPACING,
    Cubic,
    Segment,
    UsvRouteError,
    as_point,
    clearance,
    clearance_tolerance,
    even_samples,
    leg_margin,
    smooth,
    smooth_legs,
    stop_reach,
)

# A random order may cost the AUV this much more start delay than the deadline order.
DELAY_SLACK_S = 60.0
# ... and the USV this much more route (straight-leg estimate), as a fraction.
LENGTH_SLACK = 0.25
MOVES_PER_STOP = 40
DECOY_FRACTION = 0.5
DECOY_TRIES = 200
@dataclass(frozen=True, slots=True)
class UsvRoute:
    points: tuple[Point2, ...]  # waypoints from the USV's start back to it
    drop_after: tuple[int, ...]  # drop_after[k]: index into points where beacon k is released
    arrival_s: tuple[float, ...]  # USV arrival at each beacon, seconds from the USV's start
    order: tuple[int, ...]  # beacons in visiting order
    decoys: tuple[Point2, ...]  # decoy stops, in visiting order
    decoy_after: tuple[int, ...]  # decoy_after[j]: index into points of decoys[j]
    segments: tuple[Segment, ...]  # the smoothed route, lines and cubic Beziers end to end
    length_m: float  # length of the points' polyline
    delay_s: float  # AUV start delay this route needs: max(0, max_k(arrival_s[k] - deadline_k))
    # the same for the deadline-ordered route with the same decoys; None where it was not built: the
    # random order's delay was within the slack of any
    deadline_order_delay_s: float | None


@functools.lru_cache(maxsize=32)
def _transits(obstacles: tuple[Polygon, ...], margin: float) -> Transits:
    """The visibility graph, built once per obstacles and margin: a plan routes the USV several times
    among the same obstacles, and each route uses a few margins (legs, stops' own clearances, decoys)."""
    return Transits(obstacles, margin)


# --------------------------------------------------------------------------
# order


@numba.njit(cache=True)
def _estimate(seq: np.ndarray, dist: np.ndarray, deadlines: np.ndarray, speed: float) -> tuple[float, float]:
    """(start delay, length) of visiting stops ``seq`` (ids into dist, 0 is home) and returning home."""
    here, travelled, delay = 0, 0.0, 0.0
    for stop in seq:
        travelled += dist[here, stop]
        late = travelled / speed - deadlines[stop - 1]
        if late > delay:
            delay = late
        here = stop
    return delay, travelled + dist[here, 0]


@numba.njit(cache=True)
def _walk(base: np.ndarray, moves: np.ndarray, dist: np.ndarray, deadlines: np.ndarray, speed: float,
          max_delay: float, max_length: float) -> np.ndarray:
    """The relocations ``moves`` (i, j: take out the stop at i, put it back at j) from ``base``, each kept
    only while the order stays within ``max_delay`` and ``max_length`` (and ``1e-9``)."""
    seq, cand = base.copy(), base.copy()
    for m in range(len(moves)):
        i, j = moves[m, 0], moves[m, 1]
        if i == j:
            continue
        cand[:] = seq
        moved = seq[i]
        if i < j:
            cand[i:j] = seq[i + 1:j + 1]
        else:
            cand[j + 1:i + 1] = seq[j:i]
        cand[j] = moved
        delay, length = _estimate(cand, dist, deadlines, speed)
        if delay <= max_delay + 1e-9 and length <= max_length + 1e-9:
            seq[:] = cand
    return seq


def _deadline_order(n_drops: int, n_stops: int, deadlines: np.ndarray, dist: np.ndarray) -> list[int]:
    """Drops by deadline, then the decoys nearest-neighbour from the last drop (they delay nothing there)."""
    seq = [k + 1 for k in sorted(range(n_drops), key=lambda k: (deadlines[k], k))]
    rest = set(range(n_drops + 1, n_stops + 1))
    here = seq[-1] if seq else 0
    while rest:
        here = min(rest, key=lambda j: (dist[here, j], j))
        seq.append(here)
        rest.remove(here)
    return seq


def _random_order(base: list[int], dist: np.ndarray, deadlines: np.ndarray, speed: float,
                  rng: np.random.Generator, slack_s: float) -> list[int]:
    """A random walk of relocations from ``base`` that stays within the delay and length slacks.

    The moves are drawn first (they never depended on the walk), then walked
    compiled: the walk estimates thousands of orders of up to a few hundred stops.
    """
    if len(base) < 2:
        return list(base)
    order = np.asarray(base, dtype=np.int64)
    dist, due = np.ascontiguousarray(dist, dtype=np.float64), np.ascontiguousarray(deadlines, dtype=np.float64)
    base_delay, base_length = _estimate(order, dist, due, speed)
    # in one call: the same numbers, the generator's state after them the same too, as one call per move gave
    moves = rng.integers(len(base), size=(MOVES_PER_STOP * len(base), 2), dtype=np.int64)
    return [int(s) for s in _walk(order, moves, dist, due, speed, base_delay + slack_s,
                                  base_length * (1.0 + LENGTH_SLACK))]


# --------------------------------------------------------------------------
# decoys


def _place_decoys(count: int, start: Point2, drops: list[Point2], obstacles: tuple[Polygon, ...],
                  margin: float, clearance_needed: float, spacing: float,
                  rng: np.random.Generator) -> list[Point2]:
    """Up to ``count`` random stops in the grown bounding box of start and drops, clear and reachable."""
    transits = _transits(obstacles, margin)
    pts = np.asarray([start, *drops], dtype=float)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    grow = max(0.1 * float(np.hypot(*(hi - lo))), spacing)
    lo, hi = lo - grow, hi + grow
    placed: list[Point2] = []
    taken = [start, *drops]
    for _ in range(count):
        for _ in range(DECOY_TRIES):
            p = as_point(rng.uniform(lo, hi))
            if any(math.dist(p, q) < spacing for q in taken) or clearance(p, obstacles) < clearance_needed:
                continue
            if obstacles:
                try:
                    transits.path(start, p)
                except TransitError:
                    continue
            placed.append(p)
            taken.append(p)
            break
    return placed


# --------------------------------------------------------------------------
# the route


@dataclass(frozen=True, slots=True)
class _Built:
    points: list[Point2]
    segments: list[Segment]
    stop_index: list[int]  # per stop id - 1, index into points
    arrival_s: list[float]  # per stop id - 1


def _build(start: Point2, stops: list[Point2], seq: list[int], obstacles: tuple[Polygon, ...], margin: float,
           speed: float, turn_radius: float, clearance: list[float],
           legs: dict[tuple[int, int], list[Point2]]) -> _Built:
    """Legs, smoothing and waypoints for the stop ids ``seq`` (1-based; 0 is home)."""
    position = [start, *stops]
    wide = leg_margin(margin, turn_radius)
    vertices: list[Point2] = [start]
    is_stop = [False]
    edge_margins: list[float] = []
    stop_vertex: dict[int, int] = {}
    for a, b in itertools.pairwise([0, *seq, 0]):
        m = min(wide, clearance[a], clearance[b])
        if (a, b) not in legs:
            legs[(a, b)] = (_transits(obstacles, m).path(position[a], position[b])
                            if math.dist(position[a], position[b]) > 1e-9 else [position[a], position[b]])
        for p in legs[(a, b)][1:]:
            if math.dist(p, vertices[-1]) > 1e-9:
                vertices.append(p)
                is_stop.append(False)
                edge_margins.append(m)
        if b:
            stop_vertex[b] = len(vertices) - 1
            is_stop[-1] = True
    is_stop[0] = is_stop[-1] = False  # the ends are never smoothed
    expanded, where, bridges = smooth_legs(vertices, is_stop, edge_margins, obstacles, margin, turn_radius)
    segments, ends = smooth(expanded, turn_radius, bridges)
    points: list[Point2] = [start]
    seg_end: list[int] = []
    samples = iter(even_samples([seg for seg in segments if isinstance(seg, Cubic)], WAYPOINT_SPACING * turn_radius))
    for seg in segments:
        if isinstance(seg, Cubic):
            points.extend(next(samples)[1:-1])
            points.append(seg.p3)
        else:
            points.append(seg.p1)
        seg_end.append(len(points) - 1)
    distance = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.asarray(points), axis=0).T))])
    stop_index = [0] * len(stops)
    for sid, vi in stop_vertex.items():
        e = ends[where[vi]]
        stop_index[sid - 1] = seg_end[e] if e >= 0 else 0
    return _Built(points, segments, stop_index, [float(distance[i]) / speed for i in stop_index])


def _delay(built: _Built, deadlines: Sequence[float]) -> float:
    return max([0.0] + [built.arrival_s[k] - d for k, d in enumerate(deadlines)])


def _choose_order(base: list[int], shuffled: list[int], build: Callable[[list[int]], _Built],
                  deadlines: Sequence[float], slack_s: float) -> tuple[list[int], _Built, float | None]:
    """The random order's route where its delay is within ``slack_s`` of the deadline order's (or the
    deadline order's cannot be built), else the deadline order's; and the deadline order's delay
    (None where it was not built). Smoothing a route was half of a large plan's USV route, so the
    deadline order is built only when it is needed: a random order delaying the AUV by no more
    than the slack is within it of any."""
    if shuffled == base:
        built = build(base)
        return base, built, _delay(built, deadlines)
    try:
        candidate: _Built | None = build(shuffled)
    except UsvRouteError:
        candidate = None  # the deadline order may not squeeze through the same place
    candidate_delay = math.inf if candidate is None else _delay(candidate, deadlines)
    if candidate is not None and candidate_delay <= slack_s:
        return shuffled, candidate, None
    try:
        reference = build(base)
    except UsvRouteError:
        if candidate is None:
            raise
        return shuffled, candidate, math.inf
    reference_delay = _delay(reference, deadlines)
    if candidate is not None and candidate_delay <= reference_delay + slack_s:
        return shuffled, candidate, reference_delay
    return base, reference, reference_delay


def plan_usv_route(start: Point2, drops: list[Point2], deadlines_s: list[float],
                   obstacles: tuple[Polygon, ...], margin: float, speed: float,
                   turn_radius: float, rng: np.random.Generator, decoys: int | None = None,
                   slack_s: float = DELAY_SLACK_S) -> UsvRoute:
    """The USV's route from ``start`` through every drop point (and decoys) back to ``start``.

    ``deadlines_s[k]`` is when beacon k must be in the water, in the AUV's
    clock; the AUV's start is to be delayed by the returned ``delay_s``.
    ``decoys`` defaults to about half the drops (at least one when there is
    a drop). The route keeps ``margin`` from every obstacle (less
    ``clearance_tolerance``) and its curvature within ``1 / turn_radius``.
    """
    if len(deadlines_s) != len(drops):
        raise UsvRouteError(f"{len(drops)} drop points but {len(deadlines_s)} deadlines")
    if speed <= 0.0 or turn_radius < 0.0 or margin < 0.0:
        raise UsvRouteError(f"USV speed {speed} must be > 0, turn radius {turn_radius} and margin {margin} >= 0")
    floor = margin - clearance_tolerance(margin)
    for label, p in [("start", start), *((f"drop {k}", d) for k, d in enumerate(drops))]:
        if clearance(p, obstacles) < floor:
            raise UsvRouteError(f"USV {label} {p} lies within {margin} m of an obstacle")
    n_decoys = (math.ceil(DECOY_FRACTION * len(drops)) if drops else 0) if decoys is None else decoys
    claim, reach = stop_reach(turn_radius)
    # room for a reversal at the decoy, and for a reversal at either end of a leg to it
    decoy_points = _place_decoys(n_decoys, start, drops, obstacles, min(margin, clearance(start, obstacles)),
                                 leg_margin(margin, turn_radius) + reach, 2.0 * claim + turn_radius, rng)
    stops = [*drops, *decoy_points]
    deadlines = np.array([*deadlines_s, *([math.inf] * len(decoy_points))])
    dist = _transits(obstacles, max(floor, 0.0)).distances([start, *stops])
    if not np.isfinite(dist[0]).all():
        raise TransitError(f"no obstacle-free USV transit from {start} to every drop point")
    clearances = [clearance(p, obstacles) for p in [start, *stops]]
    legs: dict[tuple[int, int], list[Point2]] = {}

    def build(seq: list[int]) -> _Built:
        return _build(start, stops, seq, obstacles, margin, speed, turn_radius, clearances, legs)

    base = _deadline_order(len(drops), len(stops), deadlines, dist)
    shuffled = _random_order(base, dist, deadlines, speed, rng, slack_s)
    visit, built, reference_delay = _choose_order(base, shuffled, build, deadlines_s, slack_s)
    decoy_ids = [s for s in visit if s > len(drops)]
    points = np.asarray(built.points)
    return UsvRoute(
        points=tuple(built.points),
        drop_after=tuple(built.stop_index[:len(drops)]),
        arrival_s=tuple(built.arrival_s[:len(drops)]),
        order=tuple(s - 1 for s in visit if s <= len(drops)),
        decoys=tuple(stops[s - 1] for s in decoy_ids),
        decoy_after=tuple(built.stop_index[s - 1] for s in decoy_ids),
        segments=tuple(built.segments),
        length_m=float(np.hypot(*np.diff(points, axis=0).T).sum()),
        delay_s=_delay(built, deadlines_s),
        deadline_order_delay_s=reference_delay,
    )
