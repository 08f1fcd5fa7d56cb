"""Shortest collision-free transits on the visibility graph of the buffered obstacles."""

from __future__ import annotations

import copy
import math

import numpy as np
import numpy.typing as npt
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path as all_pairs_shortest_paths
from shapely.geometry import LineString, Polygon

Point2 = tuple[float, float]


EDGE_TOLERANCE_M = 0.01
# Segments per quarter turn of the polygons that stand for round buffers.
KEEP_OUT_QUAD_SEGS = 16
RING_QUAD_SEGS = 2
# The finer ring tried where the coarse one finds no path: the coarse ring's corners stand up to
# 1.45 margins off the obstacle, so in a channel narrower than that between two keep-outs they
# fall inside the other one and nothing in the channel sees a node.
FINE_RING_QUAD_SEGS = 8
VISIBILITY_QUAD_SEGS = 64
# The coarse polygon round each keep-out that visibility tests first.
PREFILTER_QUAD_SEGS = 4


def _chord_factor(quad_segs: int) -> float:
    """How much to grow a buffer's radius so its chords stay outside the true circle.

    GEOS splits a corner's arc into ``round(angle / (pi / 2 / quad_segs))``
    equal steps, so one step spans up to 1.5 times the nominal angle, and its
    chord dips ``1 - cos(step / 2)`` of the radius inside the circle.
    """
    return 1.0 / math.cos(1.5 * (math.pi / 2.0 / quad_segs) / 2.0)


def circumscribed_keep_out(obstacle: Polygon, margin: float) -> Polygon:
    """The obstacle's ``margin`` buffer as a polygon that contains the true rounded buffer.

    Every point of the polygon's boundary is at least ``margin`` (and a
    centimetre) from the obstacle: lanes clipped to it keep the margin.
    """
    return obstacle.buffer(margin * _chord_factor(KEEP_OUT_QUAD_SEGS) + EDGE_TOLERANCE_M,
                           quad_segs=KEEP_OUT_QUAD_SEGS)


def transit_ring(obstacle: Polygon, margin: float, quad_segs: int = RING_QUAD_SEGS) -> Polygon:
    """A coarse polygon round the obstacle whose edges keep ``margin`` from it.

    Its vertices are the visibility graph's nodes, its edges the contour passes.
    """
    return obstacle.buffer(margin * _chord_factor(quad_segs) + EDGE_TOLERANCE_M, quad_segs=quad_segs)


class TransitError(ValueError):
    pass


def shortest_path(start: Point2, goal: Point2, obstacles: tuple[Polygon, ...], margin: float) -> list[Point2]:
    """Shortest path from start to goal that keeps ``margin`` from every obstacle (one query:
    for many among the same obstacles, build ``Transits`` once)."""
    return Transits(obstacles, margin).path(start, goal)


class Transits:
    """The visibility graph of the buffered obstacles, for shortest obstacle-free paths.

    Nodes are the vertices of a polygon circumscribing each obstacle's
    ``margin`` buffer (its edges are tangent to the rounded buffer, so a path
    along them never cuts into it); edges join mutually visible nodes. A path
    adds its two ends to the graph; points on the buffer's edge (where
    clipped lanes end) are valid ends. Nodes inside another obstacle's keep-out
    are left out. Where the graph finds no path, a graph on finer rings
    (``FINE_RING_QUAD_SEGS``, built on first need) is asked before giving up.
    """

    def __init__(self, obstacles: tuple[Polygon, ...], margin: float, ring_quad_segs: int = RING_QUAD_SEGS) -> None:
        self.obstacles, self.margin = obstacles, margin
        self._obstacle_array = np.asarray(obstacles, dtype=object).reshape(-1)  # for distances in bulk
        self._ring_quad_segs = ring_quad_segs
        self._finer_graph: Transits | None = None
        # Visibility is tested against a fine polygon inscribed in the buffer
        # shrunk by a centimetre, so that a path may run along the buffer's edge
        # (its chords dip less than 0.02 % of the margin) but never into it.
        # (with no margin, half a centimetre: a path along an obstacle's edge never touches it)
        self._keep_out = [o.buffer(max(margin - EDGE_TOLERANCE_M, 0.5 * EDGE_TOLERANCE_M),
                                   quad_segs=VISIBILITY_QUAD_SEGS) for o in obstacles]
        # A segment may touch a keep-out or run along its edge, not cross its inside: it is
        # tested against the keep-out shrunk by a micrometre (prepared: tested in bulk).
        self._inside = [k.buffer(-1e-6) for k in self._keep_out]
        for k in self._inside:
            shapely.prepare(k)
        self._bounds = [k.bounds for k in self._inside]
        # Polygons of few edges (tested some ten times faster) round each keep-out and in it, GEOS
        # confirming that they are (else there are none): a coarse one whose edges keep a centimetre
        # more than the keep-out's radius from the obstacle, and the obstacle itself. A segment that
        # misses the outer one misses the keep-out; one that meets the inner one meets it.
        radius = max(margin - EDGE_TOLERANCE_M, 0.5 * EDGE_TOLERANCE_M)
        self._brackets: list[tuple[Polygon, Polygon] | None] = []
        for o, k in zip(obstacles, self._inside, strict=True):
            outer, inner = transit_ring(o, radius, PREFILTER_QUAD_SEGS), copy.copy(o)  # prepared: not the caller's
            shapely.prepare(outer)
            shapely.prepare(inner)
            ok = shapely.contains_properly(outer, k) and shapely.contains_properly(k, inner)
            self._brackets.append((outer, inner) if ok else None)
        ring_nodes = [(float(x), float(y)) for o in obstacles
                      for x, y in transit_ring(o, margin, ring_quad_segs).exterior.coords[:-1]]
        points = shapely.points(np.asarray(ring_nodes).reshape(-1, 2))
        usable = np.ones(len(ring_nodes), dtype=bool)
        for k in self._inside:
            usable &= ~shapely.intersects(k, points)
        self.nodes: list[Point2] = [p for p, ok in zip(ring_nodes, usable.tolist(), strict=True) if ok]
        self._node_dist: npt.NDArray[np.float64] | None = None
        self._node_pred: npt.NDArray[np.int32] | None = None
        # the visibility graph's edges between the nodes: (i, j, length), i < j
        self.edges: list[tuple[int, int, float]] = []
        if self.nodes:
            nodes = np.asarray(self.nodes)
            ii, jj = np.triu_indices(len(nodes), 1)
            seen = self.visible_many(nodes[ii], nodes[jj])
            self.edges = [(i, j, math.dist(self.nodes[i], self.nodes[j]))
                          for i, j in zip(ii[seen].tolist(), jj[seen].tolist(), strict=True)]

    def visible(self, a: Point2, b: Point2) -> bool:
        lo_x, hi_x, lo_y, hi_y = min(a[0], b[0]), max(a[0], b[0]), min(a[1], b[1]), max(a[1], b[1])
        seg: LineString | None = None
        for k, (x0, y0, x1, y1) in zip(self._inside, self._bounds, strict=True):
            if lo_x <= x1 and hi_x >= x0 and lo_y <= y1 and hi_y >= y0:
                seg = LineString([a, b]) if seg is None else seg
                if k.intersects(seg):
                    return False
        return True

    def visible_many(self, a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """``visible`` for the segments ``a[i]`` to ``b[i]``, all at once (shapely's vectorised predicates).

        Against each keep-out, only the segments whose box meets its box,
        that meet the coarse polygon round it and miss the obstacle in it are
        tested exactly: the others' answers are known.
        """
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        clear = np.ones(len(a), dtype=bool)
        for k, bracket in zip(self._inside, self._brackets, strict=True):
            x0, y0, x1, y1 = k.bounds
            near = np.flatnonzero((lo[:, 0] <= x1) & (hi[:, 0] >= x0) & (lo[:, 1] <= y1) & (hi[:, 1] >= y0))
            if near.size:  # only segments whose box meets the keep-out's are tested exactly
                lines = shapely.linestrings(np.stack([a[near], b[near]], axis=1))
                if bracket is not None:  # ... of those, only the ones between the polygons round it and in it
                    outer, inner = bracket
                    meets = shapely.intersects(outer, lines)
                    near, lines = near[meets], lines[meets]
                    crosses = shapely.intersects(inner, lines)
                    clear[near[crosses]] = False
                    near, lines = near[~crosses], lines[~crosses]
                clear[near] &= ~shapely.intersects(k, lines)  # the prepared one first: GEOS uses it
        return clear

    def _finer(self) -> Transits | None:
        """The graph on finer rings (None if this is it)."""
        if self._ring_quad_segs >= FINE_RING_QUAD_SEGS or not self.obstacles:
            return None
        if self._finer_graph is None:
            self._finer_graph = Transits(self.obstacles, self.margin, FINE_RING_QUAD_SEGS)
        return self._finer_graph

    def _node_distances(self) -> npt.NDArray[np.float64]:
        """All-pairs shortest path lengths between the graph's nodes (computed once)."""
        return self._node_paths()[0]

    def _node_paths(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int32]]:
        """All-pairs shortest path lengths and predecessors between the graph's nodes (once)."""
        if self._node_dist is None or self._node_pred is None:
            n = len(self.nodes)
            weights = np.zeros((n, n))
            for i, j, w in self.edges:
                weights[i, j] = weights[j, i] = w
            dist, pred = all_pairs_shortest_paths(csr_matrix(weights), method="D", directed=False,
                                                  return_predecessors=True)
            self._node_dist, self._node_pred = np.asarray(dist, dtype=np.float64), np.asarray(pred, dtype=np.int32)
        return self._node_dist, self._node_pred

    def distances(self, points: list[Point2]) -> npt.NDArray[np.float64]:
        """Shortest obstacle-free path lengths between all ``points`` (inf where none).

        A path between two points is the straight segment where it is clear,
        else it leaves the first point for a graph node it sees, follows the
        graph and reaches the second from a node it sees: two min-plus
        products over the node distances, no search per point.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        m = len(pts)
        ii, jj = np.triu_indices(m, 1)
        direct = np.full((m, m), np.inf)
        np.fill_diagonal(direct, 0.0)
        if len(ii):
            seen = self.visible_many(pts[ii], pts[jj])
            length = np.hypot(*(pts[ii] - pts[jj]).T)
            # coincident points see each other whatever the obstacles
            ok = seen | (length < 1e-9)
            direct[ii[ok], jj[ok]] = direct[jj[ok], ii[ok]] = length[ok]
        if not self.nodes or m == 0:
            return direct
        nodes = np.asarray(self.nodes)
        pi, ni = np.divmod(np.arange(m * len(nodes)), len(nodes))
        to_node = np.full((m, len(nodes)), np.inf)
        seen = self.visible_many(pts[pi], nodes[ni])
        to_node[pi[seen], ni[seen]] = np.hypot(*(pts[pi[seen]] - nodes[ni[seen]]).T)
        node_dist = self._node_distances()
        via = np.min(to_node[:, :, None] + node_dist[None], axis=1)  # point -> any node, along the graph
        # ... then from a node to the other point: asked only where the segment is blocked (a path
        # through nodes is no shorter than the straight segment where that is clear)
        bi, bj = np.nonzero(np.isinf(direct))
        out = direct.copy()
        out[bi, bj] = np.min(via[bi] + to_node[bj], axis=1)
        finer = self._finer() if not np.isfinite(out).all() else None
        if finer is not None:
            out = np.minimum(out, finer.distances(points))
        return np.asarray(out, dtype=np.float64)

    def path(self, start: Point2, goal: Point2) -> list[Point2]:
        for label, p in (("start", start), ("goal", goal)):
            if np.any(shapely.distance(self._obstacle_array, shapely.points(p)) < self.margin - EDGE_TOLERANCE_M):
                raise TransitError(f"transit {label} {p} lies within {self.margin} m of an obstacle")
        if self.visible(start, goal):
            return [start, goal]
        if not self.nodes:
            return self._finer_path(start, goal)
        nodes = np.asarray(self.nodes)
        ends = np.array([start, goal], dtype=np.float64)
        seen = self.visible_many(np.repeat(ends, len(nodes), axis=0), np.tile(nodes, (2, 1))).reshape(2, -1)
        reach = np.where(seen, np.hypot(*(ends[:, None, :] - nodes[None, :, :]).transpose(2, 0, 1)), np.inf)
        dist, pred = self._node_paths()
        total = reach[0][:, None] + dist + reach[1][None, :]
        a, b = np.unravel_index(int(np.argmin(total)), total.shape)
        if not np.isfinite(total[a, b]):
            return self._finer_path(start, goal)
        chain = [int(b)]
        while chain[-1] != a:
            chain.append(int(pred[a, chain[-1]]))
        return [start, *(self.nodes[i] for i in reversed(chain)), goal]

    def _finer_path(self, start: Point2, goal: Point2) -> list[Point2]:
        finer = self._finer()
        if finer is None:
            raise TransitError(f"no obstacle-free transit from {start} to {goal}")
        return finer.path(start, goal)
