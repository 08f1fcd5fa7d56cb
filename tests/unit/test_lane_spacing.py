"""Lane spacing bounded from both sides (issue 16).

Lanes farther apart than one swath less the overlap leave water dark; lanes
nearer than that cost route for nothing (an extra lane on the quick box is
0.8 km more). So on areas whose width is a whole number of spacings the gaps
must equal the spacing, and the count must be the fewest that cover.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely import affinity
from shapely.geometry import Polygon, box

from gateway.planning.lanes import Lane, plan_lanes
from gateway.planning.scenario import load_scenario

TOLERANCE_M = 1e-3  # rotation round-off is about 1e-6 m


def _offsets(lanes: list[Lane]) -> np.ndarray:
    """The lanes' distinct offsets across the sweep direction, sorted."""
    (a, b) = lanes[0].start, lanes[0].end
    along = np.subtract(b, a) / math.dist(a, b)
    normal = np.array([-along[1], along[0]])
    for lane in lanes:  # all parallel
        d = np.subtract(lane.end, lane.start) / lane.length
        assert abs(float(d @ normal)) < 1e-9
    offsets = sorted(float(np.dot(lane.start, normal)) for lane in lanes)
    distinct = [offsets[0]]
    for y in offsets[1:]:
        if y - distinct[-1] > TOLERANCE_M:
            distinct.append(y)
    return np.asarray(distinct)


def test_quick_lanes_are_one_swath_less_the_overlap_apart() -> None:
    sc = load_scenario("quick")
    assert sc.lane_spacing_m == pytest.approx(2.0 * sc.swath_each_side_m * (1.0 - sc.lane_overlap))
    coverage = plan_lanes(sc.target, sc.obstacles, sc.lane_spacing_m, sc.obstacle_margin_m, sc.start, sc.end)
    offsets = _offsets(coverage.lanes)
    width = 600.0  # the box is 800 x 600 m: lanes along its long side
    assert len(offsets) == math.ceil(width / sc.lane_spacing_m) == 5
    np.testing.assert_allclose(np.diff(offsets), sc.lane_spacing_m, atol=TOLERANCE_M)  # neither wider nor narrower
    assert coverage.spacing == pytest.approx(sc.lane_spacing_m, abs=TOLERANCE_M)
    # the outer lanes' swaths end on the edges
    assert offsets[-1] - offsets[0] + sc.lane_spacing_m == pytest.approx(width, abs=TOLERANCE_M)


@pytest.mark.parametrize(("width", "spacing", "angle_deg"), [
    (1000.0, 100.0, 0.0), (1350.0, 135.0, 30.0), (1030.0, 100.0, -70.0), (990.0, 120.0, 45.0)])
def test_lane_gaps_never_exceed_the_spacing_and_the_count_is_the_fewest(
        width: float, spacing: float, angle_deg: float) -> None:
    target: Polygon = affinity.rotate(box(0.0, 0.0, 3000.0, width), angle_deg, origin=(0.0, 0.0))
    coverage = plan_lanes(target, (), spacing, 0.0, (-100.0, -100.0), (-100.0, -100.0))
    offsets = _offsets(coverage.lanes)
    gaps = np.diff(offsets)
    assert len(offsets) == math.ceil(width / spacing - 1e-9)  # no extra lane
    assert gaps.max() <= spacing + TOLERANCE_M  # no gap wider than a swath less the overlap
    whole = width / spacing
    if abs(whole - round(whole)) < 1e-9:  # a whole number of spacings: every gap is one
        np.testing.assert_allclose(gaps, spacing, atol=TOLERANCE_M)
