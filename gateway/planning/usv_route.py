"""The USV's drop route: every beacon dropped before the AUV needs it.

First version: the drop points are visited in order of deadline along
obstacle-free shortest paths; the AUV's start is delayed just enough that
every deadline (AUV arrival minus a margin) is met at the USV's speed.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from shapely.geometry import Polygon

from gateway.planning.transit import Point2, shortest_path


@dataclass(frozen=True, slots=True)
class UsvRoute:
    points: tuple[Point2, ...]  # waypoints from the USV's start
    drop_after: tuple[int, ...]  # drop_after[k]: index into points where beacon k is released
    arrival_s: tuple[float, ...]  # USV arrival at each beacon, seconds from the USV's start
    order: tuple[int, ...]  # beacons in visiting order


def plan_usv_route(start: Point2, drops: list[Point2], deadlines_s: list[float],
                   obstacles: tuple[Polygon, ...], margin: float, speed: float) -> UsvRoute:
    order = sorted(range(len(drops)), key=lambda k: deadlines_s[k])
    points: list[Point2] = [start]
    drop_after = [0] * len(drops)
    arrival = [0.0] * len(drops)
    t = 0.0
    for k in order:
        leg = shortest_path(points[-1], drops[k], obstacles, margin)
        t += sum(math.dist(a, b) for a, b in itertools.pairwise(leg)) / speed
        points.extend(leg[1:])
        drop_after[k] = len(points) - 1
        arrival[k] = t
    home = shortest_path(points[-1], start, obstacles, margin) if drops else [start]
    points.extend(home[1:])
    return UsvRoute(tuple(points), tuple(drop_after), tuple(arrival), tuple(order))
