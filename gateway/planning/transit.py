"""Shortest collision-free transits on the visibility graph of the buffered obstacles."""

from __future__ import annotations

import math

import networkx as nx
from shapely.geometry import LineString, Point, Polygon
from shapely.prepared import prep

Point2 = tuple[float, float]


class TransitError(ValueError):
    pass


def shortest_path(start: Point2, goal: Point2, obstacles: tuple[Polygon, ...], margin: float) -> list[Point2]:
    """Shortest path from start to goal that keeps ``margin`` from every obstacle.

    Nodes are the start, the goal and the vertices of the obstacles buffered by
    a little more than ``margin`` (so that paths grazing a vertex stay outside
    the ``margin`` buffer); edges join mutually visible nodes.
    """
    keep_out = [o.buffer(margin) for o in obstacles]
    prepared = [prep(k) for k in keep_out]
    for label, p in (("start", start), ("goal", goal)):
        if any(k.contains(Point(p)) for k in keep_out):
            raise TransitError(f"transit {label} {p} lies within {margin} m of an obstacle")

    def visible(a: Point2, b: Point2) -> bool:
        seg = LineString([a, b])
        return not any(p.intersects(seg) and k.intersection(seg).length > 1e-6
                       for p, k in zip(prepared, keep_out, strict=True))

    if visible(start, goal):
        return [start, goal]
    nodes: list[Point2] = [start, goal]
    for o in obstacles:
        ring = o.buffer(margin * 1.02 + 1.0, quad_segs=2).exterior.coords[:-1]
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
