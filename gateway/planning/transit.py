"""Shortest collision-free transits on the visibility graph of the buffered obstacles."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString, Point, Polygon
from shapely.prepared import prep

Point2 = tuple[float, float]


EDGE_TOLERANCE_M = 0.01
# Segments per quarter turn of the polygons that stand for round buffers.
KEEP_OUT_QUAD_SEGS = 16
RING_QUAD_SEGS = 2
VISIBILITY_QUAD_SEGS = 64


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


def transit_ring(obstacle: Polygon, margin: float) -> Polygon:
    """A coarse polygon round the obstacle whose edges keep ``margin`` from it.

    Its vertices are the visibility graph's nodes, its edges the contour passes.
    """
    return obstacle.buffer(margin * _chord_factor(RING_QUAD_SEGS) + EDGE_TOLERANCE_M, quad_segs=RING_QUAD_SEGS)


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
    clipped lanes end) are valid ends.
    """

    def __init__(self, obstacles: tuple[Polygon, ...], margin: float) -> None:
        self.obstacles, self.margin = obstacles, margin
        # Visibility is tested against a fine polygon inscribed in the buffer
        # shrunk by a centimetre, so that a path may run along the buffer's edge
        # (its chords dip less than 0.02 % of the margin) but never into it.
        self._keep_out = [o.buffer(max(margin - EDGE_TOLERANCE_M, 0.0), quad_segs=VISIBILITY_QUAD_SEGS)
                          for o in obstacles]
        self._prepared = [prep(k) for k in self._keep_out]
        self.nodes: list[Point2] = [(float(x), float(y)) for o in obstacles
                                    for x, y in transit_ring(o, margin).exterior.coords[:-1]]
        self.graph = nx.Graph()
        self.graph.add_nodes_from(range(len(self.nodes)))
        for i, a in enumerate(self.nodes):
            for j in range(i + 1, len(self.nodes)):
                if self.visible(a, self.nodes[j]):
                    self.graph.add_edge(i, j, weight=math.dist(a, self.nodes[j]))

    def visible(self, a: Point2, b: Point2) -> bool:
        seg = LineString([a, b])
        return not any(p.intersects(seg) and k.intersection(seg).length > 1e-9
                       for p, k in zip(self._prepared, self._keep_out, strict=True))

    def distances(self, points: list[Point2]) -> npt.NDArray[np.float64]:
        """Shortest obstacle-free path lengths between all ``points`` (inf where none)."""
        graph = self.graph.copy()
        ends = [("point", i) for i in range(len(points))]
        for (_, i), p in zip(ends, points, strict=True):
            graph.add_node(("point", i))
            for j, node in enumerate(self.nodes):
                if self.visible(p, node):
                    graph.add_edge(("point", i), j, weight=math.dist(p, node))
            for k in range(i):
                if math.dist(p, points[k]) < 1e-9 or self.visible(p, points[k]):
                    graph.add_edge(("point", i), ("point", k), weight=math.dist(p, points[k]))
        dist = np.full((len(points), len(points)), math.inf)
        for i, end in enumerate(ends):
            lengths = nx.single_source_dijkstra_path_length(graph, end, weight="weight")
            for j, other in enumerate(ends):
                dist[i, j] = lengths.get(other, math.inf)
        return dist

    def path(self, start: Point2, goal: Point2) -> list[Point2]:
        for label, p in (("start", start), ("goal", goal)):
            if any(o.distance(Point(p)) < self.margin - EDGE_TOLERANCE_M for o in self.obstacles):
                raise TransitError(f"transit {label} {p} lies within {self.margin} m of an obstacle")
        if self.visible(start, goal):
            return [start, goal]
        graph = self.graph.copy()
        ends = {"start": start, "goal": goal}
        for name, p in ends.items():
            graph.add_node(name)
            for i, node in enumerate(self.nodes):
                if self.visible(p, node):
                    graph.add_edge(name, i, weight=math.dist(p, node))
        try:
            idx = nx.shortest_path(graph, "start", "goal", weight="weight")
        except nx.NetworkXNoPath:
            raise TransitError(f"no obstacle-free transit from {start} to {goal}") from None
        return [ends[i] if isinstance(i, str) else self.nodes[i] for i in idx]
