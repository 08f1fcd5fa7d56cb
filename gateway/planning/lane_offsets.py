"""Where the lanes go across the area: as few as cover it, with swath edges on its edges.

In the frame where the lanes run along x, a lane at ``y`` sweeps
``[y - s/2, y + s/2]`` of its neighbourhood (``s`` the nominal spacing, one
swath less the overlap), so lanes at most ``s`` apart cover the area between
them. Evenly spaced lanes leave slivers, though: where an edge of the area
runs along the lanes (the target's own edges, the sides of a keep-out), the
lane nearest to it either stops short of it (a strip between its swath and
the edge stays dark) or is cut by the keep-out along its whole length (its
swath beside the keep-out goes with it). Those strips then need a contour
pass, at the price of a second visit.

So every edge along the lanes asks for a lane in a window beside it, on the
free side, no farther than half a spacing (``[e - s/2, e)`` below an edge
with free water below, ``(e, e + s/2]`` above one with free water above),
whose swath then ends exactly on the edge. Placing lanes greedily from the
bottom, each a full spacing above the last unless a window ending sooner
needs one, stabs every window with the fewest lanes (the classic interval
stabbing argument), and no two lanes end up more than ``s`` apart. The last
lane is then pulled down to half a spacing inside the top edge.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Point
from shapely.geometry.base import BaseGeometry

# An edge is along the lanes when it turns from them by less than this (rad).
ALONG_TOLERANCE_RAD = 1e-6
# Edges shorter than this (m) ask for no lane of their own (rounded corners of buffers).
MIN_EDGE_M = 5.0
# How far inside an edge a lane stays (m), so that it never runs on it.
EDGE_CLEARANCE_M = 0.05
Window = tuple[float, float]


def edge_windows(area: BaseGeometry, spacing: float) -> list[Window]:
    """The windows asking for a lane beside every edge of ``area`` (lanes along x) that runs along x."""
    half = 0.5 * spacing
    windows: list[Window] = []
    polygons = getattr(area, "geoms", [area])
    for poly in polygons:
        for ring in [poly.exterior, *poly.interiors]:
            xy = np.asarray(ring.coords)
            d = np.diff(xy, axis=0)
            length = np.hypot(d[:, 0], d[:, 1])
            along = (length >= MIN_EDGE_M) & (np.abs(d[:, 1]) <= ALONG_TOLERANCE_RAD * length)
            for i in np.flatnonzero(along):
                y = 0.5 * (xy[i, 1] + xy[i + 1, 1])
                mid_x = 0.5 * (xy[i, 0] + xy[i + 1, 0])
                probe = min(0.5, 0.25 * half)
                if poly.contains(Point(mid_x, y - probe)):  # free water below the edge
                    windows.append((y - half, y - EDGE_CLEARANCE_M))
                elif poly.contains(Point(mid_x, y + probe)):  # free water above it
                    windows.append((y + EDGE_CLEARANCE_M, y + half))
    return windows


def lane_offsets(area: BaseGeometry, spacing: float) -> list[float]:
    """The lanes' y in the frame where they run along x: fewest lanes, swath edges on the area's edges."""
    _, miny, _, maxy = shapely.bounds(area)
    half = 0.5 * spacing
    if maxy - miny <= spacing:  # one lane sweeps it all
        return [0.5 * (miny + maxy)]
    windows = sorted([*edge_windows(area, spacing), (miny, miny + half), (maxy - half, maxy)],
                     key=lambda w: w[1])
    lanes: list[float] = []
    pending = list(windows)
    while pending:
        reach = lanes[-1] + spacing if lanes else miny + half
        # the window ending first among those the next lane could still reach from below
        due = min((w for w in pending if w[0] <= reach), key=lambda w: w[1], default=None)
        y = min(reach, due[1]) if due is not None else reach
        lanes.append(y)
        pending = [w for w in pending if not (w[0] - 1e-9 <= y <= w[1] + 1e-9) and w[1] > y]
        if lanes[-1] >= maxy - half - 1e-9 and not pending:
            break
    # pull the last lane down onto half a spacing inside the top, if every window keeps a lane
    top = maxy - half
    if len(lanes) >= 2 and lanes[-1] > top > lanes[-2]:
        moved = [*lanes[:-1], top]
        if all(any(a - 1e-9 <= y <= b + 1e-9 for y in moved) for a, b in windows):
            lanes = moved
    return lanes
