"""Scenario geometry given as GeoJSON in WGS84 (RFC 7946: ``[lon, lat]``).

A FeatureCollection whose features say what they are in
``properties.role``: one ``target`` polygon, any number of ``obstacle``
polygons or multipolygons, and optionally the points ``auv_start``,
``auv_end`` and ``usv_start``. Coordinates go to the scenario's local frame
(pyproj, azimuthal equidistant about ``[origin]``). Every problem names the
feature by its index and, when it has one, its ``properties.name``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from shapely.geometry import Polygon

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
        elif role in POINT_ROLES:
            if kind != "Point":
                raise bad(f"with role {role!r} must be a Point, got {kind!r}")
            if role in points:
                raise bad(f"repeats role {role!r}")
            points[role] = _position(coords, frame, bad)
        else:
            raise bad(f"has properties.role {role!r}; expected one of target, obstacle, {', '.join(POINT_ROLES)}")
    if len(targets) != 1:
        raise fail(f"must hold exactly one feature with role 'target', found {len(targets)}")
    return GeoJsonGeometry(targets[0], obstacles, points)


def _position(value: Any, frame: LocalFrame, bad: Fail) -> Point2:
    if (not isinstance(value, list) or len(value) not in (2, 3)
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise bad(f"has a position {value!r}; expected [lon, lat]")
    lon, lat = float(value[0]), float(value[1])
    if not (-180.0 <= lon <= 180.0 and -90.0 < lat < 90.0):
        raise bad(f"has a position [{lon}, {lat}] outside [-180, 180] x (-90, 90) (GeoJSON is [lon, lat])")
    return frame.to_local(lat, lon)


def _polygon(value: Any, frame: LocalFrame, bad: Fail) -> Polygon:
    if not isinstance(value, list) or not value or not isinstance(value[0], list):
        raise bad("has polygon coordinates that are not a list of rings")
    if len(value) > 1:
        raise bad("has a polygon with holes; give each hole as an obstacle instead")
    ring = [_position(p, frame, bad) for p in value[0]]
    if len(ring) >= 2 and ring[0] == ring[-1]:
        ring = ring[:-1]
    poly = Polygon(ring)
    if len(ring) < 3 or not poly.is_valid or poly.area <= 0.0:
        raise bad("is not a valid simple polygon (fewer than 3 points, self-intersecting or zero area)")
    return poly
