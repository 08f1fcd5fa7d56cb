"""PassPredictor with beacons (issue 16): which beacon is heard where, and the fixes it gives, against a
stepped numpy loop written here (the filter's measurement model differentiated numerically, eq. 9's noise,
the Kalman update and the cross-covariance carried step by step)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gateway.nav import models, pass_prediction
from gateway.nav.filter import FilterParams
from gateway.nav.fusion import PASS_GAP_S
from gateway.nav.pass_prediction import BeaconField, PassPredictor, heard_beacons
from gateway.nav.prediction import ErrorPropagator, NominalPath, sample_path

DZ, D_MAX = 30.0, 50.0  # horizontal reach 40 m: 40^2 + 30^2 = 50^2 exactly in floats
P0 = np.diag([4.0, 9.0, math.radians(2.0) ** 2, math.radians(1.5) ** 2, 0.003**2])


def _heard_by_hand(path: NominalPath, xy: np.ndarray, from_step: np.ndarray) -> np.ndarray:
    """The rule written out: the nearest beacon in slant range within D_MAX, once on the seabed."""
    heard = np.full(len(path.xy) - 1, -1)
    for pose in range(1, len(path.xy)):
        slant2 = [(path.xy[pose, 0] - bx) ** 2 + (path.xy[pose, 1] - by) ** 2 + DZ**2 for bx, by in xy]
        near = [b for b in range(len(xy)) if slant2[b] <= D_MAX**2 and pose >= from_step[b]]
        if near:
            heard[pose - 1] = min(near, key=lambda b: slant2[b])
    return heard


def test_heard_beacons_by_hand_at_the_edge_of_range_and_from_the_drop() -> None:
    """A line north at 1 m a step past A (100, 0) and C (160, 10): A is heard at exactly 50 m slant
    (x = 60 and 140), C from x = 122 to 198, and where both are in range the nearer one."""
    path = sample_path(np.array([(0.0, 0.0), (200.0, 0.0)]), 1.0, 1.0)  # pose k at x = k
    xy = np.array([(100.0, 0.0), (160.0, 10.0)])
    heard = heard_beacons(path, BeaconField(xy, DZ, np.zeros(2), D_MAX))
    expected = np.full(200, -1)
    expected[60 - 1:130] = 0  # (x - 100)^2 + 900 <= 2500; nearer than C while 120 x < 15700
    expected[131 - 1:198] = 1  # (x - 160)^2 + 100 + 900 <= 2500 for 122 <= x <= 198
    assert np.array_equal(heard, expected)
    assert np.array_equal(heard, _heard_by_hand(path, xy, np.zeros(2)))
    # the field's order does not matter
    swapped = heard_beacons(path, BeaconField(xy[::-1].copy(), DZ, np.zeros(2), D_MAX))
    assert np.array_equal(swapped, np.where(expected >= 0, 1 - expected, -1))
    # C dropped at step 135: heard from pose 135 on, A until then (it is in range up to x = 140)
    dropped = heard_beacons(path, BeaconField(xy, DZ, np.array([0.0, 135.0]), D_MAX))
    expected[60 - 1:135 - 1] = 0
    expected[135 - 1:198] = 1
    assert np.array_equal(dropped, expected)
    # a beacon on the seabed only after the path ends is never heard
    never = heard_beacons(path, BeaconField(xy, DZ, np.full(2, 201.0), D_MAX))
    assert np.all(never == -1)


def test_heard_beacons_over_a_lawnmower_among_many_beacons_match_the_rule_by_hand() -> None:
    """The binned search against every beacon tried: sixty beacons over a 600 m box (bins of the
    40 m reach), two on the same spot (the first of them is heard), some dropped late, and a
    path running beyond the beacons' box on every side, then across the lanes and diagonally (a
    pose's bin changes along either axis alone, or both)."""
    rng = np.random.default_rng(5)
    corners = [(-80.0, -80.0), (680.0, -80.0)]
    for k in range(1, 8):  # lanes 100 m apart, alternating, each past both sides of the box
        y = -80.0 + 100.0 * k
        corners += [(680.0, y), (-80.0, y)] if k % 2 else [(-80.0, y), (680.0, y)]
    corners += [(300.0, 700.0), (300.0, -80.0), (680.0, 680.0)]
    path = sample_path(np.array(corners), 3.0, 1.0)
    xy = rng.uniform(0.0, 600.0, (60, 2))
    xy[17] = xy[4]
    from_step = np.where(rng.random(60) < 0.3, rng.integers(0, len(path.xy), 60), 0).astype(float)
    heard = heard_beacons(path, BeaconField(xy, DZ, from_step, D_MAX))
    assert np.array_equal(heard, _heard_by_hand(path, xy, from_step))
    assert 0 < np.count_nonzero(heard >= 0) < len(heard)
    assert 17 not in heard and 4 in heard


def test_the_binned_kernels_run_as_python_index_only_within_their_arrays(monkeypatch: pytest.MonkeyPatch) -> None:
    """numba does not check indices: a neighbourhood written past the end of its scratch array would
    overwrite whatever memory follows. Run as Python (numpy checks every index) over many beacons,
    several to a neighbourhood, the binned kernels give what the compiled ones give."""
    path = sample_path(np.array([(-80.0, -80.0), (680.0, -80.0), (680.0, 20.0), (-80.0, 20.0), (300.0, 700.0)]),
                       3.0, 1.0)
    xy = np.random.default_rng(7).uniform(0.0, 600.0, (200, 2))  # some eight to a bin and its neighbours
    field = BeaconField(xy, DZ, np.zeros(200), D_MAX)
    heard, first = heard_beacons(path, field), pass_prediction.first_in_reach(path, xy, DZ, D_MAX)
    for name in ("_gather", "_nearest_heard", "_first_in_reach"):
        monkeypatch.setattr(pass_prediction, name, getattr(pass_prediction, name).py_func)
    assert np.array_equal(heard_beacons(path, field), heard)
    assert np.array_equal(pass_prediction.first_in_reach(path, xy, DZ, D_MAX), first)
    assert len(set(heard[heard >= 0].tolist())) > 10


def test_the_first_pose_in_the_beacon_grids_first_bin_gathers_its_neighbours() -> None:
    """A beacon half a metre behind the path's start: the grid's origin is the beacon, so the first pose
    looked at (pose 0 for the first reach, pose 1 for hearing) lies in bin (0, 0), where the kernels'
    record of the bin last gathered starts; it gathers all the same, and hears the beacon."""
    path = sample_path(np.array([(0.0, 0.0), (10.0, 0.0)]), 1.0, 1.0)  # pose k at x = k
    xy = np.array([(-0.5, 0.0)])
    heard = heard_beacons(path, BeaconField(xy, DZ, np.zeros(1), D_MAX))
    assert np.all(heard == 0)  # every pose, from pose 1 on, is within the 40 m reach
    assert list(pass_prediction.first_in_reach(path, xy, DZ, D_MAX)) == [0]


def test_a_beacon_exactly_at_the_slant_reach_below_a_pose_is_heard_there_alone() -> None:
    """d_max equal to the depth below: the horizontal reach is zero, and only the pose straight above
    the beacon (at x = 5 m) is within d_max of it; it is heard there, and first reached there."""
    path = sample_path(np.array([(0.0, 0.0), (10.0, 0.0)]), 1.0, 1.0)  # pose k at x = k
    xy = np.array([(5.0, 0.0)])
    heard = heard_beacons(path, BeaconField(xy, DZ, np.zeros(1), DZ))
    assert list(np.flatnonzero(heard >= 0) + 1) == [5] and heard[4] == 0
    assert list(pass_prediction.first_in_reach(path, xy, DZ, DZ)) == [5]


def test_a_pass_goes_on_across_a_silence_of_exactly_the_gap_and_restarts_after_a_longer_one() -> None:
    """The filter's rule (``fusion``: a new pass when the silence exceeds PASS_GAP_S): with a gap of
    60 poses, fixes at poses 1 and 61 are one pass (k = 1, 2); the next, 61 poses later, starts anew;
    another beacon's fixes count on their own."""
    heard = np.full(200, -1, dtype=np.int64)
    heard[[0, 60, 121]] = 0
    heard[[10, 11]] = 1
    poses, which, count = pass_prediction._fix_of_pass(heard, 2, 60.0)
    assert list(poses) == [1, 11, 12, 61, 122]
    assert list(which) == [0, 1, 1, 0, 0]
    assert list(count) == [1.0, 1.0, 2.0, 2.0, 1.0]


def _numerical_h(s: np.ndarray, beacon: np.ndarray) -> np.ndarray:
    """d usbl_h / d state at ``s``, by central differences of the filter's own measurement model."""
    h = np.zeros((2, models.STATE_DIM))
    for j in range(models.STATE_DIM):
        e = np.zeros(models.STATE_DIM)
        e[j] = 1e-6
        diff = models.usbl_h(s + e, beacon, DZ) - models.usbl_h(s - e, beacon, DZ)
        diff[1] = models.wrap_angle(diff[1])
        h[:, j] = diff / 2e-6
    return h


def _reference(path: NominalPath, params: FilterParams, field: BeaconField, steps: list[int],
               pairs: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, int, int]]]:
    """The covariance at ``steps``, the cross-covariance of ``pairs`` and the fixes (pose, beacon, k, rows):
    predict with the reference's F and Q, the compass's scalar update, then at a pose that hears a beacon
    the update of ``[slant, azimuth]`` (the slant alone when steep) with eq. 9's R inflated for the k-th
    fix of its pass. ``Cov(e_now, e_early)`` is carried by every step's ``(I - K h) F`` and every fix's
    ``I - K H``."""
    prop = ErrorPropagator(params, P0, path)
    hc = np.zeros(models.STATE_DIM)
    hc[models.THETA] = hc[models.BIAS] = 1.0
    heard = _heard_by_hand(path, field.xy, field.from_step)
    p = P0.copy()
    at: dict[int, np.ndarray] = {0: p.copy()}
    carried: dict[int, np.ndarray] = {}
    cross = np.zeros((len(pairs), 2, 2))
    last: dict[int, int] = {}
    count: dict[int, int] = {}
    fixes: list[tuple[int, int, int, int]] = []

    def pairs_at(k: int) -> None:
        for i, (early, _) in enumerate(pairs):
            if early == k:
                carried[i] = p[:, :2].copy()
        for i, (_, late) in enumerate(pairs):
            if late == k:
                cross[i] = carried.pop(i)[:2]

    pairs_at(0)
    for k in range(len(path.u)):
        f, q = prop._f[k], prop._q[k]
        prior = f @ p @ f.T + q
        gain = prior @ hc / (hc @ prior @ hc + params.sigma_compass**2)
        a = (np.eye(models.STATE_DIM) - np.outer(gain, hc)) @ f
        p = prior - np.outer(gain, hc @ prior)
        for i in carried:
            carried[i] = a @ carried[i]
        pose, b = k + 1, int(heard[k])
        if b >= 0:
            count[b] = 1 if pose - last.get(b, -10**9) > PASS_GAP_S / params.step_s else count[b] + 1
            last[b] = pose
            s = np.array([*path.xy[pose], path.theta[pose], 0.0, 0.0])
            z = models.usbl_h(s, field.xy[b], DZ)
            slant, azimuth = z[0], z[1]
            r = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), DZ, params.usbl)
            r = r * models.pass_inflation(count[b], params.usbl.random_to_constant)
            h = _numerical_h(s, field.xy[b])
            rows = 2 if models.bearing_usable(slant, DZ, params.max_bearing_elevation_rad) else 1
            h, r = h[:rows], r[:rows, :rows]
            kalman = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
            update = np.eye(models.STATE_DIM) - kalman @ h
            p = update @ p
            p = 0.5 * (p + p.T)
            for i in carried:
                carried[i] = update @ carried[i]
            fixes.append((pose, b, count[b], rows))
        at[pose] = p.copy()
        pairs_at(pose)
    return np.array([at[k][:2, :2] for k in steps]), cross, fixes


def _lanes() -> tuple[NominalPath, FilterParams, BeaconField]:
    """Two lanes 20 m apart, out along 30 deg then back, 1 m a step at 2 s steps (PASS_GAP_S is 60 steps).

    Along the lanes' frame (rotated by 30 deg so that no heading is a multiple of 90 deg, where an
    azimuth of the wrong sign would give the same noise): B (250, 10) is heard on both lanes with 44
    steps of silence around the turn (one pass); A (160, 10) with 224 steps between (a new pass: more
    than 60 steps, though fewer than 240). Both pass within 10 m, steeper than 60 deg: those fixes are
    ranges alone."""
    c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    rotate = np.array([[c, -s], [s, c]])
    lanes = np.array([(0.0, 0.0), (300.0, 0.0), (300.0, 20.0), (0.0, 20.0)])
    path = sample_path(lanes @ rotate.T, 0.5, 2.0)
    params = FilterParams(step_s=2.0)
    field = BeaconField(np.array([(160.0, 10.0), (250.0, 10.0)]) @ rotate.T, DZ, np.zeros(2), D_MAX)
    return path, params, field


def test_fixes_along_two_lanes_match_a_stepped_reference() -> None:
    """The covariance at every step and the cross-covariance of passes across fixes, against
    ``_reference``: a fix taken at its pose with its own beacon's geometry and noise, the k-th of
    its pass inflated, a pass restarted after PASS_GAP_S of silence."""
    path, params, field = _lanes()
    n = len(path.u)
    steps = list(range(n + 1))
    # unsorted, sharing steps, within a pass, across a pass, from the start to the end, a step with itself
    pairs = [(300, 450), (0, n), (170, 170), (150, 190), (100, 400), (190, 350), (350, 600), (170, 480)]
    ref_position, ref_cross, fixes = _reference(path, params, field, steps, pairs)
    # the case is what the docstring says: both kinds of fix, a pass continued and one restarted
    assert {rows for *_, rows in fixes} == {1, 2}
    first_of_pass = [(pose, b) for pose, b, k, _ in fixes if k == 1]
    assert [b for _, b in first_of_pass] == [0, 1, 0]
    assert max(k for _, b, k, _ in fixes if b == 1) > 100  # B's 44 silent steps did not restart it

    out = PassPredictor(path, params, P0, steps[::-1], pairs).covariances(field)
    scale = np.max(np.abs(ref_position))
    assert np.allclose(out.position[::-1], ref_position, rtol=1e-6, atol=1e-9 * scale)
    assert np.allclose(out.cross, ref_cross, rtol=1e-6, atol=1e-9 * scale)
    assert np.array_equal(out.position, out.position.transpose(0, 2, 1))  # upper triangles, mirrored
    # and the fixes matter: the same predictor without beacons drifts far more
    free = PassPredictor(path, params, P0, [n], []).covariances()
    assert free.position[0][1, 1] > 4.0 * out.position[0][1, 1]


def test_a_fix_leaves_the_covariance_symmetric_to_the_bit() -> None:
    """``_fuse`` symmetrises every pair of its update: at a pose with a fix (read before the next
    predict) the position block is exactly symmetric, so no consumer sees two different x-y terms."""
    path, params, field = _lanes()
    fix_poses = np.flatnonzero(heard_beacons(path, field) >= 0) + 1
    out = PassPredictor(path, params, P0, fix_poses, []).covariances(field)
    assert np.all(out.position[:, 0, 1] == out.position[:, 1, 0])


@pytest.mark.parametrize("max_elevation_deg", [0.0, 30.0, 60.0, 90.0])
@pytest.mark.parametrize("dz", [30.0, -30.0, 0.0])
def test_a_fix_model_by_the_angle_identities_is_the_one_by_the_angles(max_elevation_deg: float, dz: float) -> None:
    """``_fix_model`` takes the azimuth's cosine and sine by the angle difference identities and the
    steepness by a horizontal range: against the angle itself (``atan2``, ``usbl_kernel.polar_noise``)
    and ``models.bearing_usable``, all round a pose, near and far, straight overhead, at every
    permitted elevation limit."""
    from gateway.nav.usbl_kernel import polar_noise

    params = FilterParams()
    usbl, max_elevation = params.usbl.vector(), math.radians(max_elevation_deg)
    steep = pass_prediction._steep_below(dz, max_elevation)
    theta = math.radians(-118.0)
    dims = set()
    for bx, by in [(0.0, 0.0), (3.0, -4.0), (-17.0, 52.0), (400.0, 1.0), (-0.5, -900.0), (30.0, 30.0 * math.sqrt(3))]:
        h, r = np.zeros((2, models.STATE_DIM)), np.zeros((2, 2))
        dim = pass_prediction._fix_model.py_func(10.0, 20.0, math.cos(theta), math.sin(theta), 10.0 + bx, 20.0 + by,
                                                 dz, usbl, 1.5, steep, h, r)
        slant = math.sqrt(max(bx * bx + by * by, 1e-6) + dz * dz)
        expected = np.zeros((2, 2))
        polar_noise(slant, math.atan2(by, bx) - theta, dz, usbl, expected)
        assert r == pytest.approx(1.5 * expected, rel=1e-12, abs=1e-15)
        assert dim == (2 if models.bearing_usable(slant, dz, max_elevation) else 1)
        dims.add(dim)
        assert h[0, :2] == pytest.approx([-bx / slant, -by / slant], rel=1e-12)
    if dz != 0.0 and 0.0 < max_elevation_deg < 90.0:
        assert dims == {1, 2}  # the cases reach both sides of the limit


def test_a_beacon_exactly_at_the_elevation_limit_gives_its_azimuth() -> None:
    """``atan2(|dz|, horiz) <= max``: at the limit itself the azimuth is fused, as the filter does (a
    3-4-5 triangle, where every number on the way is exact)."""
    params = FilterParams()
    max_elevation = math.atan2(30.0, 40.0)
    steep = pass_prediction._steep_below(30.0, max_elevation)
    assert steep == 40.0
    h, r = np.zeros((2, models.STATE_DIM)), np.zeros((2, 2))
    dim = pass_prediction._fix_model.py_func(0.0, 0.0, 1.0, 0.0, 40.0, 0.0, 30.0, params.usbl.vector(), 1.0, steep,
                                             h, r)
    assert bool(models.bearing_usable(50.0, 30.0, max_elevation)) and dim == 2


def test_the_compiled_kernels_agree_with_themselves_run_as_python(monkeypatch: pytest.MonkeyPatch) -> None:
    """numba does not check indices: a loop that reads one element past an array's end reads whatever
    memory follows (and may take it for a fix or a pair's step). Run as Python, where numpy checks every
    index, the kernels must give what the compiled ones give."""
    path, params, field = _lanes()
    n = len(path.u)
    steps = [0, 170, 300, n]
    pairs = [(150, 190), (0, 300), (170, 170)]  # the last ends before the path does: its loop reads on
    compiled = PassPredictor(path, params, P0, steps, pairs).covariances(field)
    compiled_free = PassPredictor(path, params, P0, steps, pairs).covariances()
    for name in ("_recursion", "_fuse", "_fix_model", "_fix_of_pass", "_nearest_heard"):
        monkeypatch.setattr(pass_prediction, name, getattr(pass_prediction, name).py_func)
    python = PassPredictor(path, params, P0, steps, pairs).covariances(field)
    python_free = PassPredictor(path, params, P0, steps, pairs).covariances()
    assert np.allclose(python.position, compiled.position, rtol=1e-12, atol=0.0)
    assert np.allclose(python.cross, compiled.cross, rtol=1e-12, atol=0.0)
    assert np.allclose(python_free.position, compiled_free.position, rtol=1e-12, atol=0.0)
    assert np.allclose(python_free.cross, compiled_free.cross, rtol=1e-12, atol=0.0)


def test_the_public_records_are_immutable() -> None:
    """A beacon field is tried against many predictors and the covariances are read by the coverage
    model: neither may be rebound after it was made."""
    field = BeaconField(np.zeros((1, 2)), DZ, np.zeros(1), D_MAX)
    with pytest.raises(dataclasses.FrozenInstanceError):
        field.d_max = 2.0 * D_MAX  # type: ignore[misc]
    path = sample_path(np.array([(0.0, 0.0), (10.0, 0.0)]), 1.0, 1.0)
    out = PassPredictor(path, FilterParams(), P0, [0], []).covariances()
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.position = np.zeros((1, 2, 2))  # type: ignore[misc]


def test_beacon_sets_heard_alike_share_one_computation_and_no_other_does() -> None:
    """The planner's routed plan drops each beacon before the AUV first comes within its reach, so it
    hears what its unrouted trial did: the predictor returns the covariances it kept. A set heard
    differently (a beacon dropped after the AUV first passed it, or moved) is computed afresh, and a
    set heard nowhere is the no-fix case. The kept arrays are read-only: no caller can change another's."""
    path, params, field = _lanes()
    n = len(path.u)
    predictor = PassPredictor(path, params, P0, [0, 170, 300, n], [(150, 190), (0, 300)])
    first = predictor.covariances(field)
    heard = heard_beacons(path, field)
    first_pose = [int(np.flatnonzero(heard == b)[0]) + 1 for b in range(2)]
    # on the seabed just in time for the first pose hearing each: heard alike
    in_time = BeaconField(field.xy, DZ, np.array(first_pose, dtype=float), D_MAX)
    assert predictor.covariances(in_time) is first
    # B one pose late: its first fix is lost, so are the covariances after it
    late = BeaconField(field.xy, DZ, np.array([first_pose[0], first_pose[1] + 1.0]), D_MAX)
    later = predictor.covariances(late)
    assert later is not first and later.position[-1][0, 0] > first.position[-1][0, 0]
    fresh = PassPredictor(path, params, P0, [0, 170, 300, n], [(150, 190), (0, 300)]).covariances(late)
    assert np.array_equal(later.position, fresh.position) and np.array_equal(later.cross, fresh.cross)
    # A moved by a centimetre: heard at the same poses, from elsewhere
    moved = BeaconField(field.xy + np.array([[0.01, 0.0], [0.0, 0.0]]), DZ, np.zeros(2), D_MAX)
    assert np.array_equal(heard_beacons(path, moved), heard)
    assert not np.array_equal(predictor.covariances(moved).position, first.position)
    # heard nowhere: the no-fix covariances
    never = BeaconField(field.xy, DZ, np.full(2, n + 1.0), D_MAX)
    assert predictor.covariances(never) is predictor.covariances()
    # the first beacon alone heard (the other never on the seabed) is not the no-fix case, asked first
    alone = PassPredictor(path, params, P0, [0, 170, 300, n], [(150, 190), (0, 300)])
    first_only = alone.covariances(BeaconField(field.xy, DZ, np.array([0.0, n + 1.0]), D_MAX))
    assert alone.covariances() is not first_only
    assert alone.covariances().position[-1][0, 0] > first_only.position[-1][0, 0]
    # the planner's routed answer finds its unrouted trial kept: at most 1 + 8 + 6 trials before it
    from gateway.planning import planner
    assert 1 + planner.TARGET_TRIALS + planner.OTHER_DRAWS < PassPredictor.CACHED
    with pytest.raises(ValueError, match="read-only"):
        first.position[0, 0, 0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        first.cross[0, 0, 0] = 0.0


def test_first_in_reach_is_the_first_pose_within_reach_by_brute_force() -> None:
    """The binned scan against every pose tried for every beacon: beacons along and between the lanes,
    two on one spot, two reached from the first pose (one exactly at the reach, 40 m: 40^2 + 30^2 = 50^2,
    one within it from the second pose too), and ones
    the path never comes near (-1); with no beacon, and with a reach below the depth, nothing."""
    path = sample_path(np.array([(0.0, 0.0), (600.0, 0.0), (600.0, 100.0), (0.0, 100.0)]), 1.0, 1.0)
    rng = np.random.default_rng(5)
    xy = np.vstack([rng.uniform(-50.0, 650.0, (40, 2)) * [1.0, 0.25], [(300.0, 30.0), (300.0, 30.0)],
                    [(0.0, -30.0), (0.0, -40.0), (5000.0, 5000.0), (300.0, -200.0)]])
    first = pass_prediction.first_in_reach(path, xy, DZ, D_MAX)
    horizontal2 = D_MAX**2 - DZ**2
    expected = []
    for bx, by in xy:
        inside = np.flatnonzero((path.xy[:, 0] - bx) ** 2 + (path.xy[:, 1] - by) ** 2 <= horizontal2)
        expected.append(int(inside[0]) if inside.size else -1)
    assert list(first) == expected
    assert first[-4] == first[-3] == 0 and first[-2] == -1 and first[-1] == -1 and first[40] == first[41] > 0
    assert len(set(expected)) > 20  # the beacons are reached at many different poses
    assert pass_prediction.first_in_reach(path, np.zeros((0, 2)), DZ, D_MAX).shape == (0,)
    assert list(pass_prediction.first_in_reach(path, xy[:3], DZ, DZ / 2.0)) == [-1, -1, -1]
