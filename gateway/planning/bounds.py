"""The planner's bounds: how large an input it takes on, so that every search it runs ends.

Each of the planner's searches is bounded by the size of what it is given:
the error walk by the filter steps of the route, the lane sweep by the
lanes across the area times the candidate directions (the target's hull
edges), the cell order by the cube of the cells, the visibility graph by
the square of the obstacles' vertices times the obstacles, the USV route by
the square of its stops. None of those sizes is bounded by a scenario that
passes its field checks (a swath of a millimetre, a speed of a micro-knot,
a calibration threshold below what a fix leaves, which asks for a beacon
at every step, a coastline of a million points), so the planner caps them
here and fails with :class:`PlanningError`, naming the cap, the size the
input asked for and the fields that set it, instead of running for hours.

The caps sit one or two orders of magnitude above the largest plans this
project has met (the paper scenario: 74 lanes, about 20 cells, 32 400
filter steps, 8 to 112 beacons; issue 14's 1 654 km survey: 108 beacons,
about 640 000 steps), and each keeps the search it guards to seconds, not
minutes, at the cap (measured on this project's 2-core machine: the cell
order about 10 s at 200 cells, the paper plan about 11 s with 185 beacons).

The checks that a *file* can fail (polygons, coordinates, counts of
obstacles and points) are the scenario reader's (``scenario.py``), which
names the field; the ones here are about what the planner derives (lanes,
cells, steps, beacons) and are checked by the planner itself, whoever
calls it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shapely.geometry import Polygon

# Geometry: every polygon and point of a scenario lies within this distance of the
# target's centroid (and, given in WGS84, of the scenario's origin: the local frame's reach).
MAP_RADIUS_M = 200_000.0
MAX_OBSTACLES = 50
MAX_POLYGON_POINTS = 1000  # the target's; and all the obstacles' together
MIN_POLYGON_AREA_M2 = 1.0  # a polygon smaller than a square metre is a degenerate one

MAX_LANES = 2000
MAX_CELLS = 200
MAX_FILTER_STEPS = 2_000_000  # 23 days of mission at a 1 s filter step
MAX_BEACONS = 200
MAX_DECOYS = 100
SEED_MAX = 2**63 - 1  # TOML's largest integer: the seed goes on to the simulators' files


class PlanningError(ValueError):
    """A scenario the planner cannot plan within its bounds; the message says which and what to change."""


def lane_bound_problem(target: Polygon, spacing_m: float) -> str | None:
    """Why lanes ``spacing_m`` apart are too many for ``target``, or None.

    The bound is the target's bounding-box diagonal over the spacing: no
    sweep direction gives more lanes than that, so every direction the
    planner tries stays within ``MAX_LANES``.
    """
    minx, miny, maxx, maxy = target.bounds
    span = math.hypot(maxx - minx, maxy - miny)
    lanes = span / spacing_m if spacing_m > 0.0 else math.inf
    if lanes <= MAX_LANES:
        return None
    return (f"gives lanes {spacing_m:.3g} m apart across a target {span:.0f} m wide: up to "
            f"{lanes:.3g} lanes, more than the planner's {MAX_LANES}")


def steps_bound_problem(route_m: float, speed_mps: float, step_s: float) -> str | None:
    """Why a route of ``route_m`` at ``speed_mps`` has too many filter steps, or None."""
    steps = route_m / (speed_mps * step_s)
    if steps <= MAX_FILTER_STEPS:
        return None
    return (f"the AUV route of {route_m / 1000:.1f} km at {speed_mps:.3g} m/s takes {steps:.3g} filter steps of "
            f"{step_s:g} s, more than the planner's {MAX_FILTER_STEPS}: raise auv.speed_kn or "
            "planner.filter_step_s, or plan a smaller area")
