"""Concealment score: what an observer of the surface reconstructs of the AUV's lanes.

The fixture is a lawnmower of 6 lanes, 1000 m long and 100 m apart (x north,
y east), swept northward, southward, ...; the expected shares are counted by
hand from the geometry (the samples sit every 5 m, never on a boundary).
"""

from __future__ import annotations

import numpy as np
import pytest

from gateway.nav.models import FloatArray
from gateway.planning.concealment import (
    concealment_score,
    fit_lawnmower,
    naive_concealment,
    naive_usv_route,
)
from gateway.planning.transit import Point2

SPACING = 100.0
LENGTH = 1000.0
START: Point2 = (500.0, -1000.0)  # the USV's start, 1 km west: its legs to and from the lanes cross them steeply

# beacons along each lane, metres from the lane's start, in track order (irregular, so no other
# heading lines them up)
ALONG = ((130, 480, 870), (90, 400, 910), (160, 520, 840), (120, 610, 880), (70, 350, 930), (140, 450, 860))


def lanes() -> list[tuple[Point2, Point2]]:
    out: list[tuple[Point2, Point2]] = []
    for k in range(6):
        y = 50.0 + SPACING * k
        out.append(((0.0, y), (LENGTH, y)) if k % 2 == 0 else ((LENGTH, y), (0.0, y)))
    return out


def on_track_beacons() -> FloatArray:
    points: list[FloatArray] = []
    for (start, end), along in zip(lanes(), ALONG, strict=True):
        a, b = np.array(start), np.array(end)
        points.extend(a + t / LENGTH * (b - a) for t in along)
    return np.array(points)


def auv_track() -> FloatArray:
    return np.array([p for lane in lanes() for p in lane])


def test_naive_plan_is_reconstructed_along_the_legs_and_by_the_lawnmower() -> None:
    result = naive_concealment(lanes(), on_track_beacons(), START, SPACING)
    # Legs between beacons on one lane lie on it: each lane is reconstructed from its first
    # beacon to its last, plus a tolerance (25 m) at either end; the legs between lanes, from
    # the start and back cross the lanes at 55 degrees or more and count for nothing.
    route_share = sum(along[-1] - along[0] + 50 for along in ALONG) / 6000
    assert result.by_reconstruction["usv_route"] == pytest.approx(route_share)  # 0.8133
    assert result.by_reconstruction["stop_sequence"] == pytest.approx(route_share)
    # The lawnmower through the beacons has all six lanes, each spanning the beacons' extent
    # along track (x from 70 to 930), plus the tolerance: 910 m of every 1000 m lane.
    assert result.by_reconstruction["lawnmower"] == pytest.approx(0.91)
    assert result.score == pytest.approx(0.91)
    assert result.lawnmower_heading_deg == pytest.approx(0.0, abs=1e-6)


def test_lawnmower_fit_finds_the_lanes_without_seeing_them() -> None:
    fit = fit_lawnmower(on_track_beacons(), SPACING)
    assert fit is not None
    assert fit.inliers == 18
    assert fit.offset % SPACING == pytest.approx(50.0)
    ys = sorted(float(y) for y in fit.segments[:, 0, 1])
    assert ys == pytest.approx([50.0, 150.0, 250.0, 350.0, 450.0, 550.0])
    assert fit.segments[:, :, 0].min() == pytest.approx(70.0)
    assert fit.segments[:, :, 0].max() == pytest.approx(930.0)


def test_shuffling_the_visits_does_not_hide_beacons_on_the_track() -> None:
    rng = np.random.default_rng(3)
    stops = on_track_beacons()[rng.permutation(18)]
    result = concealment_score(lanes(), stops, naive_usv_route(stops, START), SPACING)
    assert result.by_reconstruction["usv_route"] < 0.5
    assert result.by_reconstruction["lawnmower"] == pytest.approx(0.91)


def test_decoys_do_not_dilute_beacons_on_the_track() -> None:
    rng = np.random.default_rng(4)
    decoys = np.column_stack([rng.uniform(0, LENGTH, 60), rng.uniform(0, 600, 60)])
    stops = np.vstack([on_track_beacons(), decoys])[rng.permutation(78)]
    result = concealment_score(lanes(), stops, naive_usv_route(stops, START), SPACING)
    assert result.by_reconstruction["lawnmower"] >= 0.91


def test_beacons_moved_by_whole_lanes_still_draw_the_lawnmower() -> None:
    rng = np.random.default_rng(5)
    moved = on_track_beacons() + np.column_stack([rng.uniform(-60, 60, 18), SPACING * rng.integers(-2, 3, 18)])
    stops = moved[rng.permutation(18)]
    result = concealment_score(lanes(), stops, naive_usv_route(stops, START), SPACING)
    assert result.lawnmower_heading_deg is not None
    assert min(result.lawnmower_heading_deg, 180 - result.lawnmower_heading_deg) < 0.5
    assert result.by_reconstruction["lawnmower"] >= 0.85  # all lanes, over the beacons' extent along track


def test_scattered_beacons_visited_at_random_score_much_lower() -> None:
    scores = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        stops = np.column_stack([rng.uniform(0, LENGTH, 18), rng.uniform(0, 600, 18)])
        scores.append(naive_concealment(lanes(), stops, START, SPACING).score)
    # only legs within 15 degrees of the lanes count, and then about half their length
    assert max(scores) < 0.6
    assert float(np.mean(scores)) < 0.3


def test_a_few_stops_on_one_lane_draw_no_lawnmower() -> None:
    # any two or three points line up on some lattice: the observer cannot tell
    stops = on_track_beacons()[:3]
    assert fit_lawnmower(stops, SPACING) is None
    result = concealment_score(lanes(), stops, stops, SPACING)
    assert result.lawnmower_heading_deg is None
    assert result.by_reconstruction["lawnmower"] == 0.0
    # the legs themselves still give lane 0 away from 130 - 25 to 870 + 25 m
    assert result.score == pytest.approx(790 / 6000)


def test_reconstruction_across_the_lanes_scores_zero() -> None:
    # a lawnmower of east-west legs 100 m apart: within 25 m of every lane once per leg
    # and closer than a swath everywhere, but never in the AUV's direction
    vertices = []
    for k in range(10):
        x = 50.0 + SPACING * k
        vertices.extend([(x, 0.0), (x, 630.0)] if k % 2 == 0 else [(x, 630.0), (x, 0.0)])
    route = np.array(vertices)
    result = concealment_score(lanes(), route, route, SPACING)
    assert result.lawnmower_heading_deg == pytest.approx(90.0, abs=0.5)
    assert result.score == 0.0


def test_parallel_reconstruction_half_a_spacing_off_scores_zero() -> None:
    route = auv_track() + np.array([0.0, SPACING / 2])
    assert concealment_score(lanes(), np.zeros((0, 2)), route, SPACING).score == 0.0


def test_usv_route_on_the_auv_track_scores_one() -> None:
    result = concealment_score(lanes(), np.zeros((0, 2)), auv_track(), SPACING)
    assert result.by_reconstruction["usv_route"] == pytest.approx(1.0)
    assert result.score == pytest.approx(1.0)


def test_score_is_the_largest_share_within_bounds_and_deterministic() -> None:
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        n = int(rng.integers(0, 40))
        stops = np.column_stack([rng.uniform(-200, 1200, n), rng.uniform(-200, 800, n)])
        route = np.vstack([np.array([START]), stops, np.array([START])])
        first = concealment_score(lanes(), stops, route, SPACING)
        again = concealment_score(lanes(), stops.copy(), route.copy(), SPACING)
        assert first == again
        assert 0.0 <= first.score <= 1.0
        assert first.score == max(first.by_reconstruction.values())
        assert set(first.by_reconstruction) == {"usv_route", "stop_sequence", "lawnmower"}


def test_naive_route_is_start_calibration_points_start() -> None:
    points = on_track_beacons()[:2]
    route = naive_usv_route(points, START)
    np.testing.assert_array_equal(route, [START, points[0], points[1], START])
    expected = concealment_score(lanes(), points, route, SPACING)
    assert naive_concealment(lanes(), points, START, SPACING) == expected


def test_bad_inputs_say_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="lane_spacing"):
        concealment_score(lanes(), np.zeros((0, 2)), auv_track(), 0.0)
    with pytest.raises(ValueError, match="stops must be an"):
        concealment_score(lanes(), np.zeros((3, 3)), auv_track(), SPACING)
    with pytest.raises(ValueError, match="no length"):
        concealment_score([((0.0, 0.0), (0.0, 0.0))], np.zeros((0, 2)), auv_track(), SPACING)



def test_the_binomial_tail_is_scipy_stats_own() -> None:
    """``_log_binomial_tail`` (scipy.special's incomplete beta) against ``scipy.stats.binom.logsf``, which
    the score used before: the same numbers for every count the lattice search can see, far into the tail."""
    from scipy.stats import binom

    from gateway.planning.concealment import _log_binomial_tail

    for n in (2, 3, 17, 120, 800):
        k = np.arange(1, n + 1, dtype=np.float64)
        for p in (1 / 64, 0.125, 0.25, 0.5):
            with np.errstate(divide="ignore"):
                expected = binom.logsf(k - 1, n, p)
            got = _log_binomial_tail(k, n, p)
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0.0)  # -inf where the tail underflows, both
            assert got[0] == pytest.approx(np.log1p(-(1 - p) ** n), rel=1e-12)  # at least one: 1 - (1 - p)^n
