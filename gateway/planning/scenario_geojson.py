"""Scenario geometry given as GeoJSON in WGS84 (RFC 7946: ``[lon, lat]``).

A FeatureCollection whose features say what they are in
``properties.role``: one ``target`` polygon, any number of ``obstacle``
polygons or multipolygons, and optionally the points ``auv_start``,
``auv_end`` and ``usv_start``. Coordinates go to the scenario's local frame
(pyproj, azimuthal equidistant about ``[origin]``). Every problem names the
feature by its index and, when it has one, its ``properties.name``.

Positions more than ``MAP_RADIUS_M`` from the origin are refused (the local
frame is a tangent-plane model of a survey area, not of an ocean); one that
would lie near the origin with its two numbers swapped is reported as
``[lat, lon]`` by mistake, the commonest slip with GeoJSON. Every feature
must also lie within that radius of the target's own centroid.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from shapely.geometry import Polygon

from gateway.planning.bounds import MAP_RADIUS_M, MIN_POLYGON_AREA_M2
from protocols.geodesy import LocalFrame

Point2 = tuple[float, float]
POINT_ROLES = ("auv_start", "auv_end", "usv_start")
Fail = Callable[[str], Exception]


@dataclass
class GeoJsonGeometry:
    target: Polygon
    obstacles: list[Polygon] = field(default_factory=list)
    points: dict[str, Point2] = field(default_factory=dict)


def geometry_from_geojson(doc: Any, frame: LocalFrame, fail: Fail) -> GeoJsonGeometry:
    """Target, obstacles and points of a FeatureCollection, in local metres."""
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise fail("must be a GeoJSON FeatureCollection")
    features = doc.get("features")
    if not isinstance(features, list):
        raise fail("has no 'features' list")
    targets: list[Polygon] = []
    obstacles: list[Polygon] = []
    points: dict[str, Point2] = {}
    placed: list[tuple[Fail, Sequence[Point2]]] = []  # every feature's positions, checked against the target
    for i, feature in enumerate(features):
        props = feature.get("properties") if isinstance(feature, dict) else None
        label = f"feature {i}" + (f" ({props['name']!r})" if isinstance(props, dict) and "name" in props else "")

        def bad(problem: str, label: str = label) -> Exception:
            return fail(f"{label} {problem}")

        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise bad("is not a GeoJSON Feature")
        role = props.get("role") if isinstance(props, dict) else None
        geom = feature.get("geometry")
        if not isinstance(geom, dict):
            raise bad("has no geometry")
        kind, coords = geom.get("type"), geom.get("coordinates")
        if role in ("target", "obstacle"):
            if kind == "Polygon":
                polys = [_polygon(coords, frame, bad)]
            elif kind == "MultiPolygon" and role == "obstacle" and isinstance(coords, list):
                polys = [_polygon(c, frame, bad) for c in coords]
            else:
                raise bad(f"with role {role!r} must be a Polygon{' or MultiPolygon' * (role == 'obstacle')}, "
                          f"got {kind!r}")
            (targets if role == "target" else obstacles).extend(polys)
            placed.extend((bad, list(p.exterior.coords)) for p in polys)
        elif role in POINT_ROLES:
            if kind != "Point":
                raise bad(f"with role {role!r} must be a Point, got {kind!r}")
            if role in points:
                raise bad(f"repeats role {role!r}")
            points[role] = _position(coords, frame, bad)
            placed.append((bad, [points[role]]))
        else:
            raise bad(f"has properties.role {role!r}; expected one of target, obstacle, {', '.join(POINT_ROLES)}")
    if len(targets) != 1:
        raise fail(f"must hold exactly one feature with role 'target', found {len(targets)}")
    centroid = targets[0].centroid
    for feature_fail, coords in placed:
        problem = far_problem(coords, (centroid.x, centroid.y))
        if problem:
            raise feature_fail(problem)
    return GeoJsonGeometry(targets[0], obstacles, points)


def far_problem(coords: Sequence[Point2], centroid: Point2) -> str | None:
    """Why a geometry lies too far from the target's centroid (a mistyped coordinate), or None."""
    far = max(coords, key=lambda p: math.dist(p, centroid))
    distance = math.dist(far, centroid)
    if distance <= MAP_RADIUS_M:
        return None
    return (f"has a point ({far[0]:.0f}, {far[1]:.0f}) m that lies {distance / 1000:.1f} km from the target's "
            f"centroid, more than {MAP_RADIUS_M / 1000:.0f} km (a mistyped coordinate?)")


def checked_polygon(ring: Sequence[Point2], bad: Fail) -> Polygon:
    """The polygon of ``ring`` (in metres), or ``bad`` when it is degenerate: fewer than 3 distinct
    points, self-intersecting, or less than ``MIN_POLYGON_AREA_M2`` in area."""
    distinct = {(round(x, 6), round(y, 6)) for x, y in ring}
    if len(distinct) < 3:
        raise bad(f"is not a polygon: {len(distinct)} distinct point(s), a polygon needs at least 3")
    poly = Polygon(ring)
    # a flat polygon is invalid to shapely too: tell it from a self-intersecting one by its hull
    degenerate = f"is degenerate: its area is {poly.area:.3g} m2, less than {MIN_POLYGON_AREA_M2:g} m2"
    if poly.convex_hull.area < MIN_POLYGON_AREA_M2:
        raise bad(f"{degenerate} (are its points on one line?)")
    if not poly.is_valid:
        raise bad("is not a valid simple polygon (self-intersecting)")
    if poly.area < MIN_POLYGON_AREA_M2:
        raise bad(degenerate)
    return poly


def _position(value: Any, frame: LocalFrame, bad: Fail) -> Point2:
    if (not isinstance(value, list) or len(value) not in (2, 3)
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise bad(f"has a position {value!r}; expected [lon, lat]")
    lon, lat = float(value[0]), float(value[1])
    if not (-180.0 <= lon <= 180.0 and -90.0 < lat < 90.0):  # also false for NaN
        raise bad(f"has a position [{lon}, {lat}] outside [-180, 180] x (-90, 90) (GeoJSON is [lon, lat])")
    x, y = frame.to_local(lat, lon)
    distance = math.hypot(x, y)
    if not distance <= MAP_RADIUS_M:  # not <=: an unprojectable point comes back as inf or NaN
        origin = f"the scenario's origin ({frame.lat0}, {frame.lon0})"
        if -90.0 < lon < 90.0:
            sx, sy = frame.to_local(lon, lat)
            swapped = math.hypot(sx, sy)
            if swapped <= MAP_RADIUS_M:
                raise bad(f"has a position [{lon}, {lat}] that looks like [lat, lon]: as GeoJSON's [lon, lat] it "
                          f"lies {distance / 1000:.0f} km from {origin}, swapped {swapped / 1000:.1f} km")
        raise bad(f"has a position [{lon}, {lat}] {distance / 1000:.0f} km from {origin}, more than "
                  f"{MAP_RADIUS_M / 1000:.0f} km (GeoJSON is [lon, lat]; is the origin right?)")
    return x, y


def _polygon(value: Any, frame: LocalFrame, bad: Fail) -> Polygon:
    if not isinstance(value, list) or not value or not isinstance(value[0], list):
        raise bad("has polygon coordinates that are not a list of rings")
    if len(value) > 1:
        raise bad("has a polygon with holes; give each hole as an obstacle instead")
    ring = [_position(p, frame, bad) for p in value[0]]
    if len(ring) >= 2 and ring[0] == ring[-1]:
        ring = ring[:-1]
    return checked_polygon(ring, bad)
