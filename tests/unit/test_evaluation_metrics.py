"""Coverage painting and the Monte Carlo metrics against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from gateway.evaluation.coverage import Grid, coverage_counts, target_grid
from gateway.evaluation.metrics import (
    calibration_success,
    coverage_histogram,
    covered_once_fraction,
    endpoint_errors,
    max_coverage,
    mean_coverage,
    p_coverage,
    rmse,
    rmse_over_time,
    spread,
)
from gateway.nav.models import FloatArray

# 100 m square, 10 m cells: centres at 5, 15, ..., 95 on both axes.
SQUARE = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]


def lane(start: tuple[float, float], end: tuple[float, float], spacing: float = 1.3) -> FloatArray:
    """Poses every ``spacing`` metres from start to end, heading along the lane (north, east, heading)."""
    (x0, y0), (x1, y1) = start, end
    steps = int(np.ceil(np.hypot(x1 - x0, y1 - y0) / spacing))
    f = np.linspace(0.0, 1.0, steps + 1)
    heading = np.arctan2(y1 - y0, x1 - x0)
    return np.column_stack([x0 + f * (x1 - x0), y0 + f * (y1 - y0), np.full(f.size, heading)])


def columns_only(grid: Grid, cols: list[int], value: int = 1) -> FloatArray:
    expected = np.zeros((grid.n_x, grid.n_y))
    expected[:, cols] = value
    return expected


def test_grid_marks_the_cells_whose_centre_is_in_the_target() -> None:
    square = target_grid(SQUARE, 10.0)
    assert (square.n_x, square.n_y, square.x0, square.y0) == (10, 10, 5.0, 5.0)
    assert square.inside.all()
    # Triangle x + y < 100: centres (5 + 10i, 5 + 10j) inside iff i + j < 9, 45 cells.
    triangle = target_grid([(0.0, 0.0), (100.0, 0.0), (0.0, 100.0)], 10.0)
    i, j = np.indices((10, 10))
    np.testing.assert_array_equal(triangle.inside, i + j < 9)
    with pytest.raises(ValueError, match="cell_size"):
        target_grid(SQUARE, 0.0)
    assert target_grid(SQUARE).cell == 10.0  # the evaluation's grid unless asked otherwise
    with pytest.raises(ValueError, match="swath_each_side"):  # a sonar that sees nothing is no sonar
        coverage_counts(square, lane((0.0, 50.0), (100.0, 50.0))[None], 0.0)


def test_grid_fill_agrees_with_the_exact_test_at_every_centre() -> None:
    """The row fill against shapely's point test: stars with vertices on the centres' rows and columns
    (integer metres, 2 m cells), holes, edges along the rows, slanted edges through centres."""
    rng = np.random.default_rng(4)
    polygons = [shapely.box(0.0, 0.0, 100.0, 100.0).difference(shapely.box(21.0, 31.0, 61.0, 71.0)),
                shapely.Polygon([(0.0, 0.0), (41.0, 0.0), (41.0, 1.0), (81.0, 1.0), (20.0, 60.0)])]
    while len(polygons) < 60:
        n = int(rng.integers(3, 12))
        angle = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
        radius = rng.uniform(30.0, 300.0, n)
        star = shapely.Polygon(np.column_stack([radius * np.cos(angle), radius * np.sin(angle)]).round())
        if star.is_valid and star.area > 0.0:
            polygons.append(star.difference(shapely.box(-21.0, -21.0, 21.0, 21.0)) if len(polygons) % 3 else star)
    cases = [(polygon, cell) for polygon in polygons for cell in (2.0, 7.0, 10.0)]
    # triangles on a lattice of the cells: edges through centres, where a rounded crossing lands
    # a hair to either side of the centre it passes through
    while len(cases) < 400:
        cell = float(rng.choice([0.7, 3.3]))
        triangle = shapely.Polygon(rng.integers(-30, 30, size=(3, 2)) * cell)
        if triangle.is_valid and triangle.area > 0.0:
            cases.append((triangle, cell))
    for polygon, cell in cases:
        grid = target_grid(polygon, cell)
        gx, gy = grid.centres()
        np.testing.assert_array_equal(grid.inside, shapely.contains_xy(polygon, gx, gy), polygon.wkt)


def test_straight_track_covers_exactly_its_strip_once() -> None:
    grid = target_grid(SQUARE, 10.0)
    # Swath 20 m either side of east 52: east 32..72 holds the centres 35, 45, 55, 65 (columns 3..6).
    north = lane((-20.0, 52.0), (120.0, 52.0))
    south = lane((120.0, 52.0), (-20.0, 52.0))
    fine = lane((-20.0, 52.0), (120.0, 52.0), spacing=0.1)
    for track in (north, south, fine, north[:, :2]):
        counts = coverage_counts(grid, track[None], 20.0)
        assert counts.shape == (1, 10, 10)
        np.testing.assert_array_equal(counts[0], columns_only(grid, [3, 4, 5, 6]))
    # Eastbound at north 33: north 13..53 holds rows 1..4.
    east = coverage_counts(grid, lane((33.0, -20.0), (33.0, 120.0))[None], 20.0)[0]
    expected = np.zeros((10, 10))
    expected[1:5, :] = 1
    np.testing.assert_array_equal(east, expected)


def test_lane_ending_inside_the_grid_stops_at_its_last_pose() -> None:
    grid = target_grid(SQUARE, 10.0)
    # North from 12 to 48: the ping line sweeps the centres at 15, 25, 35, 45 (rows 1..4).
    counts = coverage_counts(grid, lane((12.0, 52.0), (48.0, 52.0))[None], 20.0)[0]
    expected = np.zeros((10, 10))
    expected[1:5, 3:7] = 1
    np.testing.assert_array_equal(counts, expected)


def test_two_overlapping_lanes_count_twice_in_the_overlap() -> None:
    grid = target_grid(SQUARE, 10.0)
    # Up east 42 (covers 22..62: columns 2..5), sonar off across the turn, down east 62 (42..82: 4..7).
    up, down = lane((-30.0, 42.0), (130.0, 42.0)), lane((130.0, 62.0), (-30.0, 62.0))
    turn = np.array([[140.0, 52.0, np.pi / 2]])
    track = np.concatenate([up, turn, down])
    sonar = np.ones(len(track), dtype=bool)
    sonar[len(up)] = False
    counts = coverage_counts(grid, track[None], 20.0, sonar_on=sonar)[0]
    expected = np.zeros((10, 10))
    expected[:, 2:8] = [1, 1, 2, 2, 1, 1]
    np.testing.assert_array_equal(counts, expected)
    # The same two lanes as two runs of one lane each: once per run.
    two_runs = np.stack([up[:, :2], down[::-1, :2]])
    by_run = coverage_counts(grid, two_runs, 20.0)
    np.testing.assert_array_equal(by_run.sum(axis=0), expected)


def test_u_turn_with_the_sonar_on_counts_each_lane_once_and_the_turn_centre_once() -> None:
    # Lanes east 0 (north) and east 40 (south) joined by a half circle of radius 20 round C = (200, 20)
    # with the sonar on throughout; swath 30. Every ping line of the turn passes through C.
    s, r = 30.0, 20.0
    off = np.array([0.013, 0.029])  # keeps every cell centre off the footprint's edges
    up = np.column_stack([np.arange(0.0, 200.0, 2.0), np.zeros(100), np.zeros(100)])
    a = np.radians(np.arange(0.0, 180.0, 3.0))
    turn = np.column_stack([200.0 + r * np.sin(a), r - r * np.cos(a), a])
    down = np.column_stack([np.arange(200.0, -0.1, -2.0), np.full(101, 2 * r), np.full(101, np.pi)])
    track = np.concatenate([up, turn, down])
    track[:, :2] += off
    grid = target_grid([(0.0, -50.0), (260.0, -50.0), (260.0, 100.0), (0.0, 100.0)], 10.0)
    counts = coverage_counts(grid, track[None], s)[0]
    gx, gy = grid.centres()
    gx, gy = gx - off[0], gy - off[1]
    to_c = np.hypot(gx - 200.0, gy - r)
    lanes = gx < 200.0
    # By hand: each lane's strip once; the cells within s - r of C on the lanes' side are never
    # left by the ping line between the lanes (one continuous visit: the line sweeps them
    # backwards during the turn, undoing one lane); beyond the lane ends, the turn's half disc
    # of radius r + s once.
    expected = ((lanes & (np.abs(gy) <= s)).astype(int) + (lanes & (np.abs(gy - 2 * r) <= s))
                - (lanes & (to_c < s - r)) + (~lanes & (to_c <= r + s)))
    np.testing.assert_array_equal(counts, expected)
    assert counts.max() == 2
    assert counts[19, 6] == counts[19, 7] == 1  # (195, 15), (195, 25): next to the turn centre
    assert counts[18, 6] == counts[10, 6] == 2  # the same overlap farther down the lanes


def test_heading_wobble_and_stops_do_not_add_passes() -> None:
    grid = target_grid([(0.0, 0.0), (300.0, 0.0), (300.0, 100.0), (0.0, 100.0)], 10.0)
    rng = np.random.default_rng(3)
    straight = lane((-10.0, 50.3), (310.0, 50.3), spacing=2.6)
    wobbly = np.repeat(straight[None], 20, axis=0)
    wobbly[:, :, 2] += rng.normal(0.0, np.radians(5.0), wobbly.shape[:2])
    # Swath 30 m: east 20.3..80.3 holds columns 2..7.
    expected = columns_only(grid, [2, 3, 4, 5, 6, 7])
    for counts in coverage_counts(grid, wobbly, 30.0):
        np.testing.assert_array_equal(counts, expected)
    # A vehicle that stops (repeated poses, no heading given) keeps its heading.
    stopping = np.concatenate([straight[:40, :2], np.repeat(straight[40:41, :2], 5, axis=0), straight[40:, :2]])
    np.testing.assert_array_equal(coverage_counts(grid, stopping[None], 30.0)[0], expected)
    # One that waits where it starts takes the heading it leaves with (east here, not north).
    east = lane((150.3, -10.0), (150.3, 110.0), spacing=2.6)[:, :2]
    waiting = np.concatenate([np.repeat(east[:1], 5, axis=0), east])
    rows = np.zeros((grid.n_x, grid.n_y))
    rows[12:18, :] = 1  # north 120.3..180.3 holds rows 12..17
    np.testing.assert_array_equal(coverage_counts(grid, east[None], 30.0)[0], rows)
    np.testing.assert_array_equal(coverage_counts(grid, waiting[None], 30.0)[0], rows)


def test_track_outside_the_target_or_with_the_sonar_off_covers_nothing() -> None:
    triangle = target_grid([(0.0, 0.0), (100.0, 0.0), (0.0, 100.0)], 10.0)
    # Along x + y = 160, swath 10: within the grid's square but 30 m past the triangle's hypotenuse.
    corner = lane((100.0, 60.0), (60.0, 100.0))
    counts = coverage_counts(triangle, corner[None], 10.0)
    assert counts[0].sum() > 0
    assert not counts[:, triangle.inside].any()
    assert covered_once_fraction(counts, triangle.inside).mean == 0.0
    far = lane((-500.0, -500.0), (-500.0, 500.0))
    assert not coverage_counts(triangle, far[None], 75.0).any()
    across = lane((50.0, -20.0), (50.0, 120.0))
    assert coverage_counts(triangle, across[None], 20.0)[:, triangle.inside].any()
    dark = np.zeros(len(across), dtype=bool)
    assert not coverage_counts(triangle, across[None], 20.0, sonar_on=dark).any()


def random_tracks(runs: int, steps: int, seed: int) -> FloatArray:
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0.0, 0.15, (runs, steps)), axis=1) + rng.uniform(-3.0, 3.0, (runs, 1))
    length = rng.uniform(0.0, 4.0, (runs, steps))
    x = 100.0 + np.cumsum(length * np.cos(heading), axis=1) + rng.normal(0.0, 30.0, (runs, 1))
    y = 100.0 + np.cumsum(length * np.sin(heading), axis=1)
    return np.stack([x, y, heading + rng.normal(0.0, 0.05, (runs, steps))], axis=-1)


def test_vectorised_over_runs_equals_run_by_run_and_chunking_changes_nothing() -> None:
    grid = target_grid([(0.0, 0.0), (200.0, 30.0), (180.0, 220.0), (10.0, 150.0)], 10.0)
    tracks = random_tracks(6, 300, seed=5)
    sonar = np.random.default_rng(6).random((6, 300)) < 0.9
    together = coverage_counts(grid, tracks, 25.0, sonar)
    one_by_one = np.stack([coverage_counts(grid, tracks[r:r + 1], 25.0, sonar[r])[0] for r in range(6)])
    np.testing.assert_array_equal(together, one_by_one)
    for chunk in (1, 7, 64):
        np.testing.assert_array_equal(coverage_counts(grid, tracks, 25.0, sonar, chunk_steps=chunk), together)
    assert together.max() >= 2  # the random walks do cross themselves


def test_gentle_curve_agrees_with_the_flat_capped_buffer_of_the_track() -> None:
    grid = target_grid([(0.0, 0.0), (600.0, 0.0), (600.0, 600.0), (0.0, 600.0)], 10.0)
    gx, gy = grid.centres()
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 700.0, 2.6)
    for _ in range(3):
        th0, curvature = rng.uniform(0.0, 2 * np.pi), rng.uniform(-1 / 300, 1 / 300)
        heading = th0 + curvature * t + 0.05 * np.sin(t / 40.0)
        x = 300.0 + np.cumsum(2.6 * np.cos(heading)) - 350.0 * np.cos(th0)
        y = 300.0 + np.cumsum(2.6 * np.sin(heading)) - 350.0 * np.sin(th0)
        counts = coverage_counts(grid, np.column_stack([x, y])[None], 75.0)[0]
        footprint = LineString(np.column_stack([x, y])).buffer(75.0, cap_style="flat")
        reference = shapely.contains_xy(footprint, gx, gy)
        differ = (counts >= 1) != reference
        # The two footprints differ only in how they bend the swath's edge round a turn.
        assert np.all(shapely.distance(footprint.boundary, shapely.points(gx[differ], gy[differ])) < 2.0)
        assert differ.sum() <= 0.01 * reference.sum()
        assert counts.max() == 1


def test_coverage_metrics_on_hand_counts() -> None:
    counts = np.array([[[0, 1, 2], [1, 1, 5]], [[1, 1, 1], [0, 0, 9]]], dtype=np.int16)
    mask = np.array([[True, True, True], [True, True, False]])
    covered = covered_once_fraction(counts, mask)
    np.testing.assert_allclose(covered.values, [0.8, 0.6])
    assert covered.mean == pytest.approx(0.7)
    np.testing.assert_allclose(mean_coverage(counts, mask).values, [1.0, 0.6])
    np.testing.assert_array_equal(max_coverage(counts, mask).values, [2.0, 1.0])
    # Run 0 has 1, 3, 1 target cells seen 0, 1, 2 times; run 1 has 2, 3, 0.
    np.testing.assert_allclose(coverage_histogram(counts, mask), [1.5, 3.0, 0.5])
    np.testing.assert_allclose(coverage_histogram(counts, mask, max_count=1), [1.5, 3.5])
    with pytest.raises(ValueError, match="match the mask"):
        covered_once_fraction(counts, mask[:, :2])


def test_covered_fraction_of_a_painted_strip() -> None:
    grid = target_grid(SQUARE, 10.0)
    counts = coverage_counts(grid, np.stack([lane((-20.0, 52.0), (120.0, 52.0)), lane((-20.0, 12.0), (120.0, 12.0))]),
                             20.0)
    # Run 0 covers columns 3..6 (4 of 10), run 1 the columns 0..2 within 20 m of east 12 (-8..32).
    np.testing.assert_allclose(covered_once_fraction(counts, grid.inside).values, [0.4, 0.3])


def test_p_coverage_counts_runs_that_reach_one_minus_delta() -> None:
    fractions = [1.0, 0.95, 0.9, 0.85, 0.99]
    result = p_coverage(fractions, delta=0.1, epsilon=0.25)
    assert result.probability == pytest.approx(0.8)  # 0.9 itself reaches 1 - delta
    assert result.meets and result.runs == 5
    assert not p_coverage(fractions, delta=0.1, epsilon=0.1).meets
    assert p_coverage(fractions, delta=0.0, epsilon=0.0).probability == pytest.approx(0.2)
    assert p_coverage(fractions, delta=1.0, epsilon=0.0).meets
    with pytest.raises(ValueError, match="delta"):
        p_coverage(fractions, delta=1.5, epsilon=0.1)


def test_constant_offset_gives_rmse_and_endpoint_error_five() -> None:
    rng = np.random.default_rng(2)
    truth = np.cumsum(rng.normal(0.0, 2.0, (4, 10, 2)), axis=1)
    estimate = truth + np.array([3.0, 4.0])
    np.testing.assert_allclose(rmse_over_time(estimate, truth), np.full(10, 5.0))
    assert rmse(estimate, truth) == pytest.approx(5.0)
    np.testing.assert_allclose(endpoint_errors(estimate, truth), np.full(4, 5.0))
    summary = spread(endpoint_errors(estimate, truth))
    assert (summary.p50, summary.p95, summary.mean, summary.max) == pytest.approx((5.0, 5.0, 5.0, 5.0))


def test_rmse_counts_each_run_over_its_own_mission_not_while_it_waits_for_the_slowest() -> None:
    """Run 0 reaches its end at pose 1 (error 3 m) and is frozen there; run 1 flies to pose 3 at 4 m.
    Eq. 11 over the missions: (0 + 9 + 0 + 16 + 16 + 16) / 6; the frozen poses would add 9 twice."""
    truth = np.zeros((2, 4, 2))
    estimate = np.zeros((2, 4, 2))
    estimate[0, 1:, 0] = 3.0
    estimate[1, 1:, 1] = 4.0
    last = np.array([1, 3])
    assert rmse(estimate, truth, last) == pytest.approx(np.sqrt(57.0 / 6.0))
    assert rmse(estimate, truth) == pytest.approx(np.sqrt(75.0 / 8.0))
    np.testing.assert_allclose(rmse_over_time(estimate, truth, last), [0.0, np.sqrt(12.5), 4.0, 4.0])
    assert np.isnan(rmse_over_time(estimate, truth, np.array([0, 0]))[1])  # nobody flying: no RMSE


def test_rmse_is_across_runs_at_each_step() -> None:
    truth = np.zeros((2, 2, 2))
    estimate = np.array([[[0.0, 0.0], [1.0, 0.0]], [[6.0, 8.0], [1.0, 0.0]]])
    # Step 0: errors 0 and 10 -> sqrt(100 / 2); step 1: both 1.
    np.testing.assert_allclose(rmse_over_time(estimate, truth), [np.sqrt(50.0), 1.0])
    assert rmse(estimate, truth) == pytest.approx(np.sqrt(102.0 / 4.0))
    np.testing.assert_allclose(endpoint_errors(estimate, truth), [1.0, 1.0])
    summary = spread(np.arange(1.0, 101.0))
    assert (summary.p50, summary.p95) == pytest.approx((50.5, 95.05))
    with pytest.raises(ValueError, match="runs, steps, 2"):
        rmse(estimate[..., :1], truth[..., :1])


def test_calibration_success_within_the_window() -> None:
    planned = [100, 200, 300]
    obtained = [[98, 203, 400], [], [301, 300, 105], [95, 206]]
    result = calibration_success(planned, obtained, window=5)
    np.testing.assert_array_equal(result.hits, [[True, True, False], [False, False, False],
                                                [True, False, True], [True, False, False]])
    np.testing.assert_allclose(result.per_run, [2 / 3, 0.0, 2 / 3, 1 / 3])
    np.testing.assert_allclose(result.per_point, [0.75, 0.25, 0.25])
    assert result.rate == pytest.approx(5 / 12)
    none_planned = calibration_success([], obtained, window=5)
    assert np.isnan(none_planned.rate) and np.isnan(none_planned.per_run).all()


def test_reversing_over_unswept_ground_counts_zero_not_minus_one() -> None:
    """A vehicle driving backwards (heading north, travelling south) sweeps its ping line
    backwards: over ground never swept forwards that is no pass, and must not be a negative
    one, or it would pull the mean coverage of the run below what it swept forwards."""
    grid = target_grid(SQUARE, 10.0)
    forwards = lane((-20.0, 12.0), (120.0, 12.0))  # north along east 12: columns 0..2
    backwards = lane((120.0, 72.0), (-20.0, 72.0))
    backwards[:, 2] = 0.0  # heading north while travelling south: columns 5..9
    turn = np.array([[130.0, 42.0, 0.0]])
    track = np.concatenate([forwards, turn, backwards])
    sonar = np.ones(len(track), dtype=bool)
    sonar[len(forwards)] = False
    counts = coverage_counts(grid, track[None], 20.0, sonar_on=sonar)
    assert counts.min() == 0
    np.testing.assert_array_equal(counts[0], columns_only(grid, [0, 1, 2]))
    np.testing.assert_allclose(mean_coverage(counts, grid.inside).values, [0.3])
    np.testing.assert_allclose(covered_once_fraction(counts, grid.inside).values, [0.3])


def test_zero_window_and_zero_max_count_are_valid_edges() -> None:
    """A window of 0 s is inclusive (a fix exactly at the planned time counts); a histogram capped
    at 0 has one bin, every target cell; only negative values are refused."""
    result = calibration_success([100.0, 200.0], [[100.0, 201.0]], window=0.0)
    np.testing.assert_array_equal(result.hits, [[True, False]])
    with pytest.raises(ValueError, match="window"):
        calibration_success([100.0], [[100.0]], window=-1.0)
    counts = np.array([[[0, 1, 2], [1, 1, 5]]], dtype=np.int16)
    mask = np.ones((2, 3), dtype=bool)
    np.testing.assert_allclose(coverage_histogram(counts, mask, max_count=0), [6.0])
    np.testing.assert_allclose(coverage_histogram(np.zeros_like(counts), mask), [6.0])  # all cells unseen
    with pytest.raises(ValueError, match="max_count"):
        coverage_histogram(counts, mask, max_count=-1)


@pytest.mark.parametrize("target", [
    [(0.0, 0.0), (100.0, 0.0)],  # fewer than three points
    [(0.0, 0.0), (50.0, 50.0), (100.0, 100.0)],  # three on one line: zero area
    [(10.0, 10.0)] * 4,  # one point
])
def test_a_target_without_area_has_no_grid(target: list[tuple[float, float]]) -> None:
    with pytest.raises(ValueError, match="no area"):
        target_grid(target, 10.0)


def test_the_endpoint_error_is_the_last_steps() -> None:
    """An error growing by 1 m a step over 4 steps ends at 3 m (and 30 m for the run ten times worse)."""
    truth = np.zeros((2, 4, 2))
    estimate = np.zeros((2, 4, 2))
    estimate[0, :, 0] = [0.0, 1.0, 2.0, 3.0]
    estimate[1, :, 1] = [0.0, -10.0, -20.0, -30.0]
    np.testing.assert_allclose(endpoint_errors(estimate, truth), [3.0, 30.0])


def _chord_headings(xy: FloatArray) -> FloatArray:
    """The documented travel heading: along the chord through each pose's neighbours (one-sided at the ends)."""
    ahead = np.concatenate([xy[1:], xy[-1:]])
    behind = np.concatenate([xy[:1], xy[:-1]])
    d = ahead - behind
    return np.arctan2(d[:, 1], d[:, 0])


def test_without_headings_a_two_pose_track_sweeps_along_its_travel() -> None:
    grid = target_grid(SQUARE, 10.0)
    # East from 12 to 48 at north 33: the ping line (north 13..53) sweeps rows 1..4 over columns 1..4.
    counts = coverage_counts(grid, np.array([[[33.0, 12.0], [33.0, 48.0]]]), 20.0)[0]
    expected = np.zeros((10, 10))
    expected[1:5, 1:5] = 1
    np.testing.assert_array_equal(counts, expected)


def test_without_headings_an_l_shaped_track_is_painted_as_with_its_travel_headings() -> None:
    """East along north 30, then north along east 60: the second leg's chords have no east part,
    which must not make it look stopped (holding the first leg's heading). Two runs at once too."""
    grid = target_grid(SQUARE, 10.0)
    first, second = lane((30.0, -20.0), (30.0, 60.0)), lane((30.0, 60.0), (120.0, 60.0))
    xy = np.concatenate([first[:, :2], second[1:, :2]])
    with_headings = np.column_stack([xy, _chord_headings(xy)])
    other = lane((120.0, 15.0), (-20.0, 15.0))[:len(xy)]
    other_xy = np.concatenate([other[:, :2], np.repeat(other[-1:, :2], len(xy) - len(other), axis=0)])
    np.testing.assert_array_equal(coverage_counts(grid, xy[None], 20.0),
                                  coverage_counts(grid, with_headings[None], 20.0))
    both = coverage_counts(grid, np.stack([xy, other_xy]), 20.0)
    np.testing.assert_array_equal(both[0], coverage_counts(grid, xy[None], 20.0)[0])
    np.testing.assert_array_equal(both[1], coverage_counts(grid, other_xy[None], 20.0)[0])
    assert both[0][7:, 4:8].min() == 1  # the second leg's strip, away from the corner, once
