"""Boustrophedon coverage lanes over the target area minus the obstacles.

Lanes are parallel lines spaced by the sonar swath (less the overlap), clipped
to the free area; where an obstacle splits a line, each piece is its own lane,
so no lane crosses an obstacle. The sweep direction is chosen among the
directions of the area's edges as the one giving the fewest lanes (fewest
turns), which for a convex area is the optimum of the classic
minimum-altitude argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely import affinity
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from gateway.nav.models import FloatArray
from gateway.planning.transit import circumscribed_keep_out


@dataclass(frozen=True, slots=True)
class Lane:
    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def length(self) -> float:
        return math.dist(self.start, self.end)


def free_area(target: Polygon, obstacles: tuple[Polygon, ...], margin: float) -> BaseGeometry:
    if not obstacles:
        return target
    return target.difference(unary_union([circumscribed_keep_out(o, margin) for o in obstacles]))


def candidate_directions(area: Polygon) -> list[float]:
    """Edge directions of the area's convex hull, radians in [0, pi)."""
    hull = np.asarray(area.convex_hull.exterior.coords)
    d = np.diff(hull, axis=0)
    angles = np.mod(np.arctan2(d[:, 1], d[:, 0]), math.pi)
    return sorted({round(float(a), 9) for a in angles})


def lanes_at(area: BaseGeometry, direction: float, spacing: float) -> list[Lane]:
    """Lanes along ``direction`` (radians from north, toward east), in sweep order."""
    # Rotate so lanes run along local x (north), sweep across y.
    deg = math.degrees(direction)
    rotated = affinity.rotate(area, -deg, origin=(0.0, 0.0), use_radians=False)
    minx, miny, maxx, maxy = rotated.bounds
    width = maxy - miny
    n = max(math.ceil(width / spacing - 1e-9), 1)
    offsets = miny + (np.arange(n) + 0.5) * (width / n)  # centred, never wider than spacing
    lanes: list[Lane] = []
    for k, y in enumerate(offsets):
        line = LineString([(minx - 1.0, y), (maxx + 1.0, y)])
        pieces = rotated.intersection(line)
        segs = _segments(pieces)
        segs.sort(key=lambda s: s[0][0])
        if k % 2 == 1:
            segs = [(b, a) for a, b in reversed(segs)]
        for a, b in segs:
            lanes.append(Lane(_unrotate(a, direction), _unrotate(b, direction)))
    return lanes


def _segments(geom: BaseGeometry) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    if geom.is_empty:
        return []
    lines = geom.geoms if isinstance(geom, MultiLineString) else (
        [g for g in getattr(geom, "geoms", [geom]) if isinstance(g, LineString)])
    out = []
    for line in lines:
        if isinstance(line, LineString) and line.length > 1.0:
            (x0, y0), (x1, y1) = line.coords[0], line.coords[-1]
            if x1 < x0:
                (x0, y0), (x1, y1) = (x1, y1), (x0, y0)
            out.append(((x0, y0), (x1, y1)))
    return out


def _unrotate(p: tuple[float, float], direction: float) -> tuple[float, float]:
    c, s = math.cos(direction), math.sin(direction)
    # undo the rotation by -direction applied in lanes_at
    return (p[0] * c - p[1] * s, p[0] * s + p[1] * c)


def plan_lanes(target: Polygon, obstacles: tuple[Polygon, ...], spacing: float,
               margin: float, direction: float | None = None) -> tuple[float, list[Lane]]:
    """Choose the sweep direction (fewest lanes, then shortest) and return it with the lanes."""
    area = free_area(target, obstacles, margin)
    directions = [direction] if direction is not None else candidate_directions(target)
    best: tuple[int, float, float, list[Lane]] | None = None
    for d in directions:
        lanes = lanes_at(area, d, spacing)
        key = (len(lanes), sum(lane.length for lane in lanes))
        if best is None or key < best[:2]:
            best = (key[0], key[1], d, lanes)
    assert best is not None
    return best[2], best[3]


def lanes_polyline(lanes: list[Lane]) -> FloatArray:
    return np.array([p for lane in lanes for p in (lane.start, lane.end)], dtype=np.float64)
