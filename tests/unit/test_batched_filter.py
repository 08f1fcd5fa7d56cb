"""The batched filter equals filterpy's, step by step, on identical inputs."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gateway.nav import batched_kernels as kernels
from gateway.nav import models
from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams, NavFilter
from gateway.nav.models import FloatArray

# every test of the filter runs on the compiled kernels and on the numpy form they are held to
BOTH_FORMS = pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])


def _states(rng: np.random.Generator, runs: int, spread_m: float, heading_rad: float = 3.0, biased: bool = True,
            origin: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Random states of ``runs`` runs: position about ``origin``, heading within +-``heading_rad``, the
    gyro and compass biases drawn or zero (drawn in that order, as the tests' seeds expect)."""
    x = rng.normal(0, spread_m, runs) + origin[0]
    y = rng.normal(0, spread_m, runs) + origin[1]
    theta = rng.uniform(-heading_rad, heading_rad, runs)
    if not biased:
        return np.column_stack([x, y, theta, np.zeros(runs), np.zeros(runs)])
    return np.column_stack([x, y, theta, rng.normal(0, 0.02, runs), rng.normal(0, 0.003, runs)])


@BOTH_FORMS
def test_batched_filter_equals_filterpy_step_by_step(compiled: bool) -> None:
    rng = np.random.default_rng(11)
    params = FilterParams()
    runs = 6
    x0 = _states(rng, runs, 5.0)
    p0 = np.diag([4.0, 4.0, math.radians(10) ** 2, params.sigma_compass_bias**2, params.sigma_scale**2])
    singles = [NavFilter(x0[r], p0, params) for r in range(runs)]
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params, compiled=compiled)
    beacon = np.array([150.0, 40.0])
    dz = 30.0
    worst = 0.0
    for k in range(200):
        u = np.column_stack([rng.uniform(1.5, 3.0, runs), rng.normal(0, 0.05, runs)])
        dt = 1.0 if k % 7 else 0.4  # split steps, as around a fix
        batched.predict(u, dt)
        for r, f in enumerate(singles):
            f.predict(u[r], f.time + dt)
        heading = np.array([f.state().theta for f in singles]) + rng.normal(0, 0.01, runs)
        mask = rng.random(runs) < 0.8
        accepted, _ = batched.update_compass(heading, mask)
        for r, f in enumerate(singles):
            if mask[r]:
                assert f.update_compass(float(heading[r])).accepted == accepted[r]
        if k % 5 == 0:
            states = [f.state() for f in singles]
            slant = np.array([math.hypot(math.hypot(beacon[0] - s.x, beacon[1] - s.y), dz) for s in states])
            slant += rng.normal(0, 1.0, runs)
            az = np.array([math.atan2(beacon[1] - s.y, beacon[0] - s.x) - s.theta for s in states])
            az = (az + rng.normal(0, 0.01, runs) + math.pi) % (2 * math.pi) - math.pi
            mask = rng.random(runs) < 0.7
            accepted, _ = batched.update_usbl(slant, az, np.broadcast_to(beacon, (runs, 2)),
                                              np.full(runs, dz), mask)
            for r, f in enumerate(singles):
                if mask[r]:
                    assert f.update_usbl(float(slant[r]), float(az[r]), beacon, dz).accepted == accepted[r]
        for r, f in enumerate(singles):
            s = f.state()
            single = np.array([s.x, s.y, s.theta, s.compass_bias, s.scale])
            diff = single - batched.x[r]
            diff[2] = (diff[2] + math.pi) % (2 * math.pi) - math.pi
            worst = max(worst, float(np.abs(diff).max()), float(np.abs(s.covariance - batched.p[r]).max()))
    assert worst < 1e-9, worst
    # the covariances stayed positive definite: every factor was the written-out one, not LAPACK's repair
    assert batched.cholesky_recoveries == 0 and not any(f.cholesky_recoveries for f in singles)
    assert batched.kernel_refusals == 0  # the kernels' own answers, not the numpy form's


@BOTH_FORMS
def test_gate_rejects_a_50_m_outlier_in_every_run(compiled: bool) -> None:
    params = FilterParams()
    runs = 4
    x0 = np.zeros((runs, 5))
    p0 = np.broadcast_to(np.diag([4.0, 4.0, 1e-4, 1e-4, 1e-6]), (runs, 5, 5))
    f = BatchedNavFilter(x0, p0, params, compiled=compiled)
    slant = np.full(runs, math.hypot(100.0 + 50.0, 30.0))
    accepted, d2 = f.update_usbl(slant, np.zeros(runs), np.tile([100.0, 0.0], (runs, 1)),
                                 np.full(runs, 30.0), np.ones(runs, bool))
    assert not accepted.any()
    assert (d2 > 100).all()
    assert np.array_equal(f.x, x0)


@pytest.mark.parametrize("origin", [(0.0, 0.0), (-600.0, 450.0)])
@BOTH_FORMS
def test_batched_filter_equals_filterpy_on_fixes_from_a_wide_prior(origin: tuple[float, float],
                                                                   compiled: bool) -> None:
    """The body-frame offset form (a beacon inside the position spread) is the same in both filters,
    wherever the scene lies in the local frame (the form is chosen on ranges, not on coordinates)."""
    rng = np.random.default_rng(12)
    params = FilterParams()
    runs = 8
    beacon = np.array([40.0, 25.0]) + origin
    dz = 30.0
    x0 = _states(rng, runs, 30.0, origin=origin)
    p0 = np.diag([40.0**2, 30.0**2, math.radians(3) ** 2, params.sigma_compass_bias**2, params.sigma_scale**2])
    singles = [NavFilter(x0[r], p0, params) for r in range(runs)]
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params, compiled=compiled)
    offset_fixes = 0
    worst = 0.0
    for k in range(12):
        u = np.column_stack([rng.uniform(1.5, 3.0, runs), rng.normal(0, 0.05, runs)])
        batched.predict(u, 1.0)
        for r, f in enumerate(singles):
            f.predict(u[r], f.time + 1.0)
        states = [f.state() for f in singles]
        # fixes about the estimates, so that the gate passes them while the spread is wide
        horiz = np.array([math.hypot(beacon[0] - s.x, beacon[1] - s.y) for s in states]) + rng.normal(0, 1.0, runs)
        slant = np.hypot(horiz, dz)
        az = np.array([math.atan2(beacon[1] - s.y, beacon[0] - s.x) - s.theta for s in states])
        az = (az + rng.normal(0, 0.02, runs) + math.pi) % (2 * math.pi) - math.pi
        predicted = np.hypot(beacon[0] - batched.x[:, 0], beacon[1] - batched.x[:, 1])
        near = ~models.polar_usable(horiz, predicted, batched.p[:, :2, :2], params.polar_min_sigmas)
        mask = rng.random(runs) < 0.8
        offset_fixes += int((near & mask & models.bearing_usable(slant, dz, params.max_bearing_elevation_rad)).sum())
        accepted, _ = batched.update_usbl(slant, az, np.broadcast_to(beacon, (runs, 2)), np.full(runs, dz), mask,
                                          1.0 + k)
        for r, f in enumerate(singles):
            if mask[r]:
                assert f.update_usbl(float(slant[r]), float(az[r]), beacon, dz, 1.0 + k).accepted == accepted[r]
        for r, f in enumerate(singles):
            s = f.state()
            diff = np.array([s.x, s.y, s.theta, s.compass_bias, s.scale]) - batched.x[r]
            diff[2] = (diff[2] + math.pi) % (2 * math.pi) - math.pi
            worst = max(worst, float(np.abs(diff).max()), float(np.abs(s.covariance - batched.p[r]).max()))
    assert offset_fixes >= runs // 2, offset_fixes  # the form under test was taken (then the polar one)
    assert worst < 1e-9, worst
    assert batched.cholesky_recoveries == 0


def _worst(singles: list[NavFilter], batched: BatchedNavFilter) -> float:
    """Largest difference of state (heading wrapped) and covariance between filterpy's and the batch."""
    worst = 0.0
    for r, f in enumerate(singles):
        s = f.state()
        diff = np.array([s.x, s.y, s.theta, s.compass_bias, s.scale]) - batched.x[r]
        diff[2] = (diff[2] + math.pi) % (2 * math.pi) - math.pi
        worst = max(worst, float(np.abs(diff).max()), float(np.abs(s.covariance - batched.p[r]).max()))
    return worst


@BOTH_FORMS
def test_steep_fixes_are_ranges_in_both_filters(compiled: bool) -> None:
    """A beacon 100 m below and at most 40 m across is steeper than max_bearing_elevation (60 deg):
    both filters fuse the slant alone (models.bearing_usable), with the same result."""
    rng = np.random.default_rng(13)
    params = FilterParams()
    runs = 6
    beacon = np.array([20.0, -10.0])
    dz = 100.0
    x0 = _states(rng, runs, 3.0, biased=False)
    p0 = params.initial_covariance(3.0, math.radians(3.0))
    singles = [NavFilter(x0[r], p0, params) for r in range(runs)]
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params, compiled=compiled)
    for _ in range(8):
        u = np.column_stack([rng.uniform(0.5, 1.0, runs), rng.normal(0, 0.05, runs)])
        batched.predict(u, 1.0)
        for r, f in enumerate(singles):
            f.predict(u[r], f.time + 1.0)
        horiz = np.array([math.hypot(beacon[0] - f.state().x, beacon[1] - f.state().y) for f in singles])
        assert (horiz < dz / math.tan(params.max_bearing_elevation_rad)).all()  # steep: range only
        slant = np.hypot(horiz, dz) + rng.normal(0, 0.5, runs)
        az = rng.uniform(-math.pi, math.pi, runs)  # a steep fix's bearing is not used: any will do
        accepted, d2 = batched.update_usbl(slant, az, np.broadcast_to(beacon, (runs, 2)), np.full(runs, dz),
                                           np.ones(runs, bool))
        for r, f in enumerate(singles):
            result = f.update_usbl(float(slant[r]), float(az[r]), beacon, dz)
            assert result.accepted == accepted[r]
            assert result.mahalanobis2 == pytest.approx(float(d2[r]), rel=1e-9)
            assert len(result.innovation) == 1
    assert _worst(singles, batched) < 1e-9


@BOTH_FORMS
def test_a_far_fix_from_a_wide_prior_is_split_progressively_in_both_filters(compiled: bool) -> None:
    """Position sigma 30 m against a beacon 400 m away: polar form (far outside the spread), and a
    spread in measurement space far above eq. 9's noise (30 m against 5 to 7 m in slant), so the
    update is split into several progressive steps (models.update_splits), in both filters alike."""
    rng = np.random.default_rng(14)
    params = FilterParams()
    runs = 5
    beacon = np.array([400.0, 30.0])
    dz = 30.0
    x0 = _states(rng, runs, 30.0, heading_rad=0.3, biased=False)
    p0 = params.initial_covariance(30.0, math.radians(2.0))
    singles = [NavFilter(x0[r], p0, params) for r in range(runs)]
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params, compiled=compiled)
    truth = x0[:, :2] + rng.normal(0, 10.0, (runs, 2))
    horiz = np.hypot(beacon[0] - truth[:, 0], beacon[1] - truth[:, 1])
    slant = np.hypot(horiz, dz)
    az = np.arctan2(beacon[1] - truth[:, 1], beacon[0] - truth[:, 0]) - x0[:, 2]
    r = models.usbl_noise(slant, az, dz, params.usbl)
    assert (np.sqrt(r[..., 0, 0]) < 8.0).all()
    splits = models.update_splits(np.broadcast_to(np.diag([30.0**2, (30.0 / 400.0) ** 2]), r.shape), r)
    assert (splits >= 3).all(), splits
    accepted, _ = batched.update_usbl(slant, az, np.broadcast_to(beacon, (runs, 2)), np.full(runs, dz),
                                      np.ones(runs, bool), noise_scale=np.linspace(1.0, 3.0, runs))
    assert accepted.all()
    # K S K^T written as K Pxz^T is symmetric only to round-off: the update symmetrises it, as
    # NavFilter does, so every run's covariance is symmetric to the bit
    np.testing.assert_array_equal(batched.p, np.swapaxes(batched.p, 1, 2))
    for k, f in enumerate(singles):
        assert f.update_usbl(float(slant[k]), float(az[k]), beacon, dz, float(np.linspace(1.0, 3.0, runs)[k])).accepted
    assert _worst(singles, batched) < 1e-9
    # and the progressive steps brought the estimates to the fixes' range (the beacon lies along x;
    # across, a bearing through a 2 deg heading at 400 m holds the position to 14 m only)
    assert np.abs(batched.x[:, 0] - truth[:, 0]).max() < 1.5


@BOTH_FORMS
def test_a_covariance_that_lost_definiteness_is_repaired_as_filterpys_is(compiled: bool) -> None:
    """One run's covariance is not positive definite (a correlation of 1.2 between x and y): its
    sigma points come from the nearest positive definite matrix, counted once, as in NavFilter; the
    other runs are untouched by the repair."""
    params = FilterParams()
    runs = 3
    x0 = np.zeros((runs, 5))
    x0[:, 2] = [0.1, 0.5, -1.0]
    p0 = np.broadcast_to(params.initial_covariance(2.0, math.radians(3.0)), (runs, 5, 5)).copy()
    p0[1, 0, 1] = p0[1, 1, 0] = 1.2 * 4.0
    assert np.linalg.eigvalsh(p0[1]).min() < 0.0
    singles = [NavFilter(x0[r], p0[r], params) for r in range(runs)]
    batched = BatchedNavFilter(x0, p0, params, compiled=compiled)
    u = np.array([[2.0, 0.01], [1.5, -0.02], [1.0, 0.0]])
    batched.predict(u, 1.0)
    for r, f in enumerate(singles):
        f.predict(u[r], 1.0)
    assert [f.cholesky_recoveries for f in singles] == [0, 1, 0]
    assert batched.cholesky_recoveries == 1
    assert _worst(singles, batched) < 1e-9


def test_process_noise_is_navfilters() -> None:
    """The public process_noise, per run, as NavFilter.process_noise on the same state and input."""
    rng = np.random.default_rng(15)
    params = FilterParams()
    runs = 4
    x0 = _states(rng, runs, 5.0)
    p0 = params.initial_covariance(2.0, math.radians(2.0))
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params)
    u = np.column_stack([rng.uniform(1.0, 3.0, runs), rng.normal(0, 0.1, runs)])
    scale = np.array([1.0, 2.0, 0.5, 3.0])
    q = batched.process_noise(u, 0.4, scale)
    assert q.shape == (runs, 5, 5)
    for r in range(runs):
        single = NavFilter(x0[r], p0, params)
        np.testing.assert_allclose(q[r], single.process_noise(u[r], 0.4, float(scale[r])), rtol=1e-12, atol=1e-18)


@BOTH_FORMS
def test_an_elongated_spread_is_judged_by_its_largest_sigma_in_both_filters(compiled: bool) -> None:
    """Position sigmas of 40 m along x and 10 m along y, rotated by 30 deg: the largest is 40 m, so
    a beacon 100 to 200 m away is fused as an offset below 3 * 40 = 120 m and in polar form beyond,
    in both filters alike (models.polar_usable). With a random-to-constant ratio of 0.5, not 1,
    eq. 9's (1 + rho^2) is not 2 either."""
    params = FilterParams(usbl=replace(FilterParams().usbl, random_to_constant=0.5))
    runs = 9
    rot = np.array([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]])
    p0 = params.initial_covariance(1.0, math.radians(2.0))
    p0[:2, :2] = rot @ np.diag([40.0**2, 10.0**2]) @ rot.T
    assert math.sqrt(models.largest_position_variance(p0[:2, :2])) == pytest.approx(40.0)
    dz = 30.0
    ranges = np.linspace(100.0, 200.0, runs)
    beacons = np.column_stack([ranges * math.cos(0.3), ranges * math.sin(0.3)])
    x0 = np.zeros((runs, 5))
    singles = [NavFilter(x0[r], p0, params) for r in range(runs)]
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params, compiled=compiled)
    # the truth 5 m from the estimate: every fix accepted
    truth = np.array([3.0, -4.0])
    horiz = np.hypot(beacons[:, 0] - truth[0], beacons[:, 1] - truth[1])
    slant = np.hypot(horiz, dz)
    az = np.arctan2(beacons[:, 1] - truth[1], beacons[:, 0] - truth[0])
    polar = models.polar_usable(horiz, ranges, p0[:2, :2], params.polar_min_sigmas)
    assert polar.any() and not polar.all()
    accepted, d2 = batched.update_usbl(slant, az, beacons, np.full(runs, dz), np.ones(runs, bool))
    assert accepted.all()
    for r, f in enumerate(singles):
        result = f.update_usbl(float(slant[r]), float(az[r]), beacons[r], dz)
        assert result.accepted
        assert result.mahalanobis2 == pytest.approx(float(d2[r]), rel=1e-9)
    assert _worst(singles, batched) < 1e-9


@BOTH_FORMS
def test_a_fix_at_exactly_the_elevation_limit_keeps_its_bearing_in_both_filters(compiled: bool) -> None:
    """models.bearing_usable keeps the bearing up to and including max_bearing_elevation (60 deg):
    a slant of 34.64101615137755 m with the beacon 30 m below is at exactly 60 deg in floating point,
    and both filters fuse it with its bearing (two dimensions), not as a range."""
    params = FilterParams()
    dz, slant = 30.0, 34.64101615137755
    assert float(np.arctan2(dz, models.horizontal_range(slant, dz))) == params.max_bearing_elevation_rad
    assert models.bearing_usable(slant, dz, params.max_bearing_elevation_rad)
    p0 = params.initial_covariance(1.0, math.radians(2.0))
    beacon = np.array([models.horizontal_range(slant, dz) + 0.5, 0.3])
    single = NavFilter(np.zeros(5), p0, params)
    batched = BatchedNavFilter(np.zeros((1, 5)), p0[None], params, compiled=compiled)
    result = single.update_usbl(slant, 0.0, beacon, dz)
    accepted, d2 = batched.update_usbl(np.array([slant]), np.zeros(1), beacon[None], np.full(1, dz), np.ones(1, bool))
    assert result.accepted and accepted[0]
    assert len(result.innovation) == 2
    assert result.mahalanobis2 == pytest.approx(float(d2[0]), rel=1e-9)
    assert _worst([single], batched) < 1e-9


@pytest.mark.parametrize("origin", [(0.0, 0.0), (-600.0, 450.0)])
@BOTH_FORMS
def test_the_form_is_chosen_on_the_nearer_of_the_measured_and_predicted_ranges(origin: tuple[float, float],
                                                                              compiled: bool) -> None:
    """Position sigma 10 m: a beacon 25 m from the estimate is inside three sigmas, the fix's own
    37 m is outside. The nearer decides (models.polar_usable): the fix is fused as a body-frame
    offset in both filters, wherever the scene lies in the local frame."""
    params = FilterParams()
    p0 = params.initial_covariance(10.0, math.radians(2.0))
    x0 = np.array([origin[0], origin[1], 0.0, 0.0, 0.0])
    beacon = np.array([origin[0] + 25.0, origin[1]])
    dz = 30.0
    horiz = 37.0  # the truth 12 m behind the estimate
    slant = math.hypot(horiz, dz)
    assert not models.polar_usable(horiz, 25.0, p0[:2, :2], params.polar_min_sigmas)
    assert models.polar_usable(horiz, horiz, p0[:2, :2], params.polar_min_sigmas)  # on the measured alone: polar
    single = NavFilter(x0, p0, params)
    batched = BatchedNavFilter(x0[None], p0[None], params, compiled=compiled)
    result = single.update_usbl(slant, 0.0, beacon, dz)
    accepted, d2 = batched.update_usbl(np.array([slant]), np.zeros(1), beacon[None], np.full(1, dz), np.ones(1, bool))
    assert result.accepted and accepted[0]
    assert result.mahalanobis2 == pytest.approx(float(d2[0]), rel=1e-9)
    assert _worst([single], batched) < 1e-9
    assert batched.x[0, 0] - origin[0] == pytest.approx(-12.0, abs=3.0)  # moved most of the way to the truth


def _fixes(rng: np.random.Generator, x: FloatArray, beacon: FloatArray, dz: float) -> tuple[FloatArray, FloatArray]:
    """Slants and azimuths of ``beacon`` from states ``x`` (R, 5), a metre and a hundredth off."""
    horiz = np.hypot(beacon[0] - x[:, 0], beacon[1] - x[:, 1]) + rng.normal(0, 1.0, len(x))
    az = np.arctan2(beacon[1] - x[:, 1], beacon[0] - x[:, 0]) - x[:, 2] + rng.normal(0, 0.01, len(x))
    return np.hypot(horiz, dz), az


def test_the_kernels_equal_the_numpy_form_on_every_form_of_fix() -> None:
    """Polar, offset and range fixes, progressive and gated, masked, on 12 runs: the compiled filter and
    the numpy one agree to round-off at every step, acceptances and d2 included (unmasked runs too)."""
    rng = np.random.default_rng(21)
    params = FilterParams()
    runs = 12
    x0 = _states(rng, runs, 20.0)
    p0 = params.initial_covariance(20.0, math.radians(3.0))
    compiled = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params)
    numpy_form = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params, compiled=False)
    # far (polar, split), near (offset) and below (range) beacons, one per run and step
    beacons = np.array([[400.0, 30.0], [30.0, 20.0], [10.0, -5.0]])
    depths = np.array([30.0, 30.0, 120.0])
    taken: set[int] = set()  # the beacons of accepted fixes
    for k in range(30):
        u = np.column_stack([rng.uniform(0.5, 2.0, runs), rng.normal(0, 0.05, runs)])
        for f in (compiled, numpy_form):
            f.predict(u, 1.0 if k % 3 else 0.5, np.linspace(0.5, 2.0, runs))
        pick = rng.integers(0, 3, runs)
        slant, az = _fixes(rng, compiled.x, beacons[0], 30.0)
        for b in range(3):
            s, a = _fixes(rng, compiled.x, beacons[b], depths[b])
            slant = np.where(pick == b, s, slant)
            az = np.where(pick == b, a, az)
        if k % 4 == 0:
            slant = slant + 60.0  # an outlier in every run: the gate
        mask = rng.random(runs) < 0.8
        scale = rng.uniform(1.0, 4.0, runs)
        outs = [f.update_usbl(slant, az, beacons[pick], depths[pick], mask, scale) for f in (compiled, numpy_form)]
        np.testing.assert_array_equal(outs[0][0], outs[1][0])
        np.testing.assert_allclose(outs[0][1], outs[1][1], rtol=1e-9, atol=1e-12)
        taken.update(pick[mask & outs[0][0]].tolist())
        heading = compiled.x[:, 2] + rng.normal(0, 0.02, runs)
        cmask = rng.random(runs) < 0.9
        outs = [f.update_compass(heading, cmask) for f in (compiled, numpy_form)]
        np.testing.assert_array_equal(outs[0][0], outs[1][0])
        np.testing.assert_allclose(outs[0][1], outs[1][1], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(compiled.x, numpy_form.x, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(compiled.p, numpy_form.p, rtol=0.0, atol=1e-9)
    assert taken == {0, 1, 2}  # every form was accepted somewhere
    assert compiled.cholesky_recoveries == numpy_form.cholesky_recoveries == 0
    assert compiled.kernel_refusals == 0  # the kernels' own answers, not the numpy form's


def test_the_kernels_agree_with_themselves_run_as_python(monkeypatch: pytest.MonkeyPatch) -> None:
    """numba does not check indices: a loop one element too long reads and writes whatever memory
    follows. Run as Python, where numpy checks every index, the kernels give what the compiled ones do."""
    rng = np.random.default_rng(23)
    params = FilterParams()
    runs = 4
    x0 = _states(rng, runs, 20.0, biased=False)
    p0 = np.broadcast_to(params.initial_covariance(20.0, math.radians(3.0)), (runs, 5, 5))
    beacons = np.array([[400.0, 30.0], [30.0, 20.0], [10.0, -5.0], [-300.0, 100.0]])  # polar, offset, range
    depths = np.array([30.0, 30.0, 120.0, 30.0])

    def fly() -> BatchedNavFilter:
        f = BatchedNavFilter(x0, p0, params)
        inputs = np.random.default_rng(24)
        for _ in range(3):
            f.predict(np.column_stack([np.full(runs, 1.5), inputs.normal(0, 0.05, runs)]), 1.0)
            slant, az = np.empty(runs), np.empty(runs)
            for b in range(runs):  # run b hears beacon b
                s, a = _fixes(inputs, f.x, beacons[b], depths[b])
                slant[b], az[b] = s[b], a[b]
            f.update_usbl(slant, az, beacons, depths, np.array([True, True, True, False]))
            f.update_compass(f.x[:, 2] + inputs.normal(0, 0.02, runs))
        assert f.kernel_refusals == 0
        return f

    compiled = fly()
    for name in ("_wrap", "factor", "predict", "update_compass", "_measure", "_inverse", "_innovation",
                 "_quadratic", "_update", "update_usbl"):
        monkeypatch.setattr(kernels, name, getattr(kernels, name).py_func)
    python = fly()
    np.testing.assert_allclose(python.x, compiled.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(python.p, compiled.p, rtol=1e-12, atol=1e-15)


@BOTH_FORMS
def test_the_update_of_some_runs_is_the_update_of_a_filter_of_those_runs(compiled: bool) -> None:
    """update_usbl_runs: what update_usbl does on a filter of those runs alone; the others untouched."""
    rng = np.random.default_rng(22)
    params = FilterParams()
    runs = 7
    x0 = _states(rng, runs, 10.0, biased=False)
    p0 = np.broadcast_to(params.initial_covariance(10.0, math.radians(3.0)), (runs, 5, 5))
    f = BatchedNavFilter(x0, p0, params, compiled=compiled)
    who = np.array([1, 4, 5])
    alone = BatchedNavFilter(x0[who], p0[who], params, compiled=False)
    beacon = np.array([[300.0, 40.0], [50.0, 10.0], [20.0, 0.0]])
    dz = np.array([30.0, 30.0, 100.0])
    slant, az = _fixes(rng, x0[who], beacon[0], 30.0)
    slant[1:] = [math.hypot(math.hypot(50.0 - x0[4, 0], 10.0 - x0[4, 1]), 30.0),
                 math.hypot(math.hypot(20.0 - x0[5, 0], -x0[5, 1]), 100.0)]
    accepted = f.update_usbl_runs(who, slant, az, beacon, dz, np.array([1.0, 2.0, 3.0]))
    expected, _ = alone.update_usbl(slant, az, beacon, dz, np.ones(3, bool), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(accepted, expected)
    assert accepted.any()
    np.testing.assert_allclose(f.x[who], alone.x, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(f.p[who], alone.p, rtol=0.0, atol=1e-9)
    others = np.setdiff1d(np.arange(runs), who)
    np.testing.assert_array_equal(f.x[others], x0[others])
    np.testing.assert_array_equal(f.p[others], p0[others])


@BOTH_FORMS
def test_a_repair_in_an_update_of_some_runs_is_counted_once_for_them(compiled: bool) -> None:
    """One of the runs updated has a covariance that is not positive definite: the update is the
    numpy form's on those runs (repaired once, and only those runs), whether compiled or not."""
    params = FilterParams()
    runs = 5
    x0 = np.zeros((runs, 5))
    p0 = np.broadcast_to(params.initial_covariance(3.0, math.radians(3.0)), (runs, 5, 5)).copy()
    p0[3, 0, 1] = p0[3, 1, 0] = 1.2 * 9.0
    who = np.array([0, 3, 4])
    f = BatchedNavFilter(x0, p0, params, compiled=compiled)
    alone = BatchedNavFilter(x0[who], p0[who], params, compiled=False)
    beacon = np.tile([200.0, 20.0], (3, 1))
    slant = np.full(3, math.hypot(math.hypot(200.0, 20.0), 30.0) + 1.0)
    az = np.full(3, math.atan2(20.0, 200.0))
    accepted = f.update_usbl_runs(who, slant, az, beacon, np.full(3, 30.0), np.ones(3))
    expected, _ = alone.update_usbl(slant, az, beacon, np.full(3, 30.0), np.ones(3, bool), np.ones(3))
    assert f.cholesky_recoveries == alone.cholesky_recoveries >= 1
    np.testing.assert_array_equal(accepted, expected)
    np.testing.assert_allclose(f.x[who], alone.x, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(f.p[who], alone.p, rtol=0.0, atol=1e-12)
    np.testing.assert_array_equal(f.p[[1, 2]], p0[[1, 2]])
