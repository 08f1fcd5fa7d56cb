"""Shortest collision-free transits on the visibility graph of the buffered obstacles."""

from __future__ import annotations

import math

import networkx as nx
from shapely.geometry import LineString, Point, Polygon
from shapely.prepared import prep

Point2 = tuple[float, float]


EDGE_TOLERANCE_M = 0.01


def circumscribed_keep_out(obstacle: Polygon, margin: float) -> Polygon:
    """The obstacle's ``margin`` buffer as a polygon that contains the true rounded buffer.

    shapely's buffer puts its vertices on the circle (16 per quarter turn), so
    its chords cut up to ``1 - cos(pi/64)`` of the radius inside; growing the
    radius by ``1 / cos(pi/64)`` (and a centimetre) keeps every point of the
    polygon at least ``margin`` away from the obstacle.
    """
    return obstacle.buffer(margin / math.cos(math.pi / 64) + EDGE_TOLERANCE_M)


class TransitError(ValueError):
    pass


def shortest_path(start: Point2, goal: Point2, obstacles: tuple[Polygon, ...], margin: float) -> list[Point2]:
    """Shortest path from start to goal that keeps ``margin`` from every obstacle.

    Nodes are the start, the goal and the vertices of a polygon circumscribing
    each obstacle's ``margin`` buffer (its edges are tangent to the rounded
    buffer, so a path along them never cuts into it); edges join mutually
    visible nodes. Points on the buffer's edge (where clipped lanes end) are
    valid ends.
    """
    # Visibility is tested against the buffer shrunk by a centimetre, so that
    # a path may run along the buffer's edge but never into it.
    keep_out = [o.buffer(max(margin - EDGE_TOLERANCE_M, 0.0)) for o in obstacles]
    prepared = [prep(k) for k in keep_out]
    for label, p in (("start", start), ("goal", goal)):
        if any(o.distance(Point(p)) < margin - EDGE_TOLERANCE_M for o in obstacles):
            raise TransitError(f"transit {label} {p} lies within {margin} m of an obstacle")

    def visible(a: Point2, b: Point2) -> bool:
        seg = LineString([a, b])
        return not any(p.intersects(seg) and k.intersection(seg).length > 1e-9
                       for p, k in zip(prepared, keep_out, strict=True))

    if visible(start, goal):
        return [start, goal]
    nodes: list[Point2] = [start, goal]
    for o in obstacles:
        # quad_segs=2 turns corners in 45-degree steps: a chord then dips by
        # 1 - cos(22.5 deg) of the radius, so grow the radius by 1 / cos(22.5 deg).
        ring = o.buffer(margin / math.cos(math.pi / 8) + EDGE_TOLERANCE_M, quad_segs=2).exterior.coords[:-1]
        nodes.extend((float(x), float(y)) for x, y in ring)
    graph = nx.Graph()
    for i, a in enumerate(nodes):
        for j in range(i + 1, len(nodes)):
            b = nodes[j]
            if visible(a, b):
                graph.add_edge(i, j, weight=math.dist(a, b))
    try:
        idx = nx.shortest_path(graph, 0, 1, weight="weight")
    except (nx.NetworkXNoPath, nx.NodeNotFound):
        raise TransitError(f"no obstacle-free transit from {start} to {goal}") from None
    return [nodes[i] for i in idx]
