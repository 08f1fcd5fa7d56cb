"""The UKF wrapper's own terms (gateway.nav.filter) against hand-computed values and filterpy.

Each test pins a term a user would see change: which parameters a plan may set, the
process noise and prior the filter starts from, the covariance repair, and one update
from the default parameters computed by filterpy on its own (issue 16: mutants of
filter.py that the fusion tests let through).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from gateway.nav import models
from gateway.nav.filter import FilterParams, NavFilter, NavState, UpdateResult, nearest_positive_definite
from gateway.nav.models import UsblConstants
from protocols.settings import SettingsError

# --------------------------------------------------------------------------
# the limits a plan's filter_params are read with

# field -> (lowest, highest, lowest itself refused), written out by hand: the table the
# reader must enforce, so a loosened or tightened bound is a plan accepted or refused wrongly.
FLOAT_BOUNDS: dict[str, tuple[float, float, bool]] = {
    "step_s": (0.01, 10.0, False),
    "sigma_d": (0.0, math.inf, False),
    "sigma_omega": (0.0, math.inf, False),
    "sigma_compass": (0.0, math.inf, True),  # a zero-noise compass would make S singular
    "sigma_compass_bias": (0.0, math.inf, False),
    "sigma_scale": (0.0, math.inf, False),
    "compass_bias_tau_s": (0.0, math.inf, True),
    "gate_probability": (0.5, 1.0 - 1e-12, False),  # 1.0 is an infinite gate: nothing ever rejected
    "max_bearing_elevation_rad": (0.0, math.pi / 2, False),
    "polar_min_sigmas": (0.0, math.inf, False),
    "alpha": (0.0, 1.0, True),
    "beta": (0.0, math.inf, False),
    "kappa": (-4.0, 10.0, False),
    "heading_reset_sigma_rad": (0.0, math.pi, True),
    "heading_converged_sigma_rad": (0.0, math.pi, True),
    "imu_gap_s": (0.0, 60.0, True),
    "max_yaw_rate_rad_s": (0.0, 10.0, True),
    "dvl_gap_s": (0.0, 60.0, False),
    "held_speed_sigma_mps": (0.0, 10.0, False),
    "position_reset_min_span_s": (0.0, 3600.0, False),
}
USBL_BOUNDS: dict[str, tuple[float, float, bool]] = {
    "sound_speed": (1300.0, 1700.0, False),
    "rel_sound_speed_error": (0.0, 0.1, False),
    "timing_error_s": (0.0, 0.1, False),
    "rel_phase_error": (0.0, 0.5, False),
    "random_to_constant": (0.0, 10.0, True),
    "angle_floor_rad": (0.0, 0.2, False),
}
INT_BOUNDS: dict[str, tuple[int, int]] = {
    "heading_reset_after": (2, 3600),
    "converged_after": (1, 1000),
    "position_reset_after": (3, 10000),
    "nis_window": (2, 10000),
}


def _reads(name: str, value: float, usbl: bool) -> bool:
    data = {"usbl": {name: value}} if usbl else {name: value}
    try:
        FilterParams.from_dict(data)
    except SettingsError as e:
        assert name in str(e)
        return False
    return True


@pytest.mark.parametrize(("name", "usbl"), [(n, False) for n in FLOAT_BOUNDS] + [(n, True) for n in USBL_BOUNDS])
def test_each_number_is_read_up_to_its_bounds_and_refused_past_them(name: str, usbl: bool) -> None:
    lo, hi, lo_open = (USBL_BOUNDS if usbl else FLOAT_BOUNDS)[name]
    assert _reads(name, lo, usbl) is not lo_open
    assert _reads(name, math.nextafter(lo, math.inf), usbl)
    assert not _reads(name, math.nextafter(lo, -math.inf), usbl)
    if math.isfinite(hi):
        assert _reads(name, hi, usbl)
        assert not _reads(name, math.nextafter(hi, math.inf), usbl)


@pytest.mark.parametrize("name", sorted(INT_BOUNDS))
def test_each_count_is_read_up_to_its_bounds_and_refused_past_them(name: str) -> None:
    lo, hi = INT_BOUNDS[name]
    assert _reads(name, lo, False) and _reads(name, hi, False)
    assert not _reads(name, lo - 1, False) and not _reads(name, hi + 1, False)


def test_the_parameters_and_results_are_immutable() -> None:
    """One FilterParams is shared by the plan, the gateway's filter and the Monte Carlo's: a
    change through one would silently retune the others."""
    params = FilterParams()
    state = NavFilter(np.zeros(5), np.eye(5), params).state()
    result = UpdateResult(True, 1.0, np.zeros(1))
    for obj, name in ((params, "gate_probability"), (state, "x"), (result, "accepted")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, name, 0.5)
    assert isinstance(state, NavState)


# --------------------------------------------------------------------------
# prior, process noise, covariance repair


def test_the_prior_is_the_squared_sigmas_on_the_diagonal() -> None:
    params = FilterParams(sigma_compass_bias=0.02, sigma_scale=0.004)
    np.testing.assert_allclose(params.initial_covariance(10.0, 0.1),
                               np.diag([100.0, 100.0, 0.01, 4e-4, 1.6e-5]), rtol=1e-12)


def _process_noise_by_hand(params: FilterParams, s: np.ndarray, u: np.ndarray, dt: float, input_scale: float,
                           extra: tuple[float, float]) -> np.ndarray:
    """Input noise for ``dt`` (white: variance in proportion to dt / step_s) through the input
    Jacobian of ``theta' = theta + omega, x' = x + d (1 + k) cos theta', y' = ...``, plus the
    Gauss-Markov bias's drive ``sigma_b^2 (1 - exp(-2 dt / tau))``."""
    frac = dt / params.step_s
    theta, m, d = s[2] + u[1], 1.0 + s[4], u[0]
    g = np.zeros((5, 2))
    g[0] = [m * math.cos(theta), -d * m * math.sin(theta)]
    g[1] = [m * math.sin(theta), d * m * math.cos(theta)]
    g[2] = [0.0, 1.0]
    q_u = np.diag([(params.sigma_d * input_scale) ** 2 * frac + extra[0], params.sigma_omega**2 * frac + extra[1]])
    q = g @ q_u @ g.T
    q[3, 3] += params.sigma_compass_bias**2 * (1.0 - math.exp(-2.0 * dt / params.compass_bias_tau_s))
    return q


@pytest.mark.parametrize(("input_scale", "extra"), [(None, None), (2.5, (0.04, 1e-4))])
def test_process_noise_over_a_partial_step_is_the_input_noise_through_the_motion(
        input_scale: float | None, extra: tuple[float, float] | None) -> None:
    params = FilterParams(step_s=0.5, sigma_d=0.07, sigma_omega=0.002, sigma_compass_bias=0.03,
                          compass_bias_tau_s=600.0)
    s = np.array([3.0, -4.0, 0.3, 0.01, 0.02])
    u = np.array([1.2, 0.05])
    f = NavFilter(s, np.eye(5), params)
    if input_scale is None:  # the defaults: measured inputs, nothing extra
        q = f.process_noise(u, 0.2)
        want = _process_noise_by_hand(params, s, u, 0.2, 1.0, (0.0, 0.0))
    else:
        assert extra is not None
        q = f.process_noise(u, 0.2, input_scale, extra)
        want = _process_noise_by_hand(params, s, u, 0.2, input_scale, extra)
    np.testing.assert_allclose(q, want, rtol=1e-12, atol=1e-18)


def test_a_covariance_that_lost_definiteness_is_repaired_to_its_nearest_positive_one() -> None:
    # a negative eigenvalue is raised to the floor times the largest; the eigenvectors stay
    np.testing.assert_allclose(nearest_positive_definite(np.diag([4.0, -1.0])), np.diag([4.0, 4e-12]),
                               rtol=1e-9, atol=1e-20)
    # a non-symmetric round-off is its symmetric part, which is already positive definite
    a = np.array([[2.0, 1.0], [0.0, 2.0]])
    np.testing.assert_allclose(nearest_positive_definite(a), [[2.0, 0.5], [0.5, 2.0]], rtol=1e-12)
    # broadcasting over a batch: each matrix on its own
    batch = np.stack([a, np.diag([4.0, -1.0]), np.array([[1.0, 0.0], [3.0, 9.0]])])
    out = nearest_positive_definite(batch)
    for k in range(3):
        np.testing.assert_allclose(out[k], nearest_positive_definite(batch[k]), rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(out[2], [[1.0, 1.5], [1.5, 9.0]], rtol=1e-12)


# --------------------------------------------------------------------------
# updates from the default parameters


def test_a_compass_update_is_the_linear_kalman_update_with_the_default_compass_noise() -> None:
    """z = theta + b is linear: the unscented update is exactly Kalman's, S = P_tt + 2 P_tb + P_bb + R,
    with R = (1 deg)^2 by default."""
    x0 = np.array([5.0, 2.0, 0.2, 0.01, 0.001])
    p0 = np.diag([4.0, 4.0, math.radians(3.0) ** 2, math.radians(1.5) ** 2, 0.003**2])
    p0[0, 2] = p0[2, 0] = 0.05  # a heading correlated with the position, as after a turn
    f = NavFilter(x0, p0, FilterParams())
    z = 0.25
    result = f.update_compass(z)
    h = np.array([0.0, 0.0, 1.0, 1.0, 0.0])
    s = h @ p0 @ h + math.radians(1.0) ** 2
    k = p0 @ h / s
    y = z - (x0[2] + x0[3])
    state = f.state()
    assert result.accepted and result.mahalanobis2 == pytest.approx(y * y / s, rel=1e-9)
    np.testing.assert_allclose([state.x, state.y, state.theta, state.compass_bias, state.scale], x0 + k * y,
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(state.covariance, p0 - np.outer(k, k) * s, rtol=1e-9, atol=1e-15)


def _filterpy_reference(x0: np.ndarray, p0: np.ndarray) -> UnscentedKalmanFilter:
    """filterpy's UKF with van der Merwe's scaled points at the documented defaults (alpha 0.3,
    beta 2: optimal for a Gaussian prior, kappa 0) and the models' functions."""
    points = MerweScaledSigmaPoints(5, alpha=0.3, beta=2.0, kappa=0.0, subtract=models.residual_state,
                                    sqrt_method=scipy.linalg.cholesky)
    ukf = UnscentedKalmanFilter(dim_x=5, dim_z=2, dt=1.0, hx=models.usbl_h, fx=models.motion, points=points,
                                x_mean_fn=models.mean_state, residual_x=models.residual_state,
                                z_mean_fn=models.USBL_MEAN, residual_z=models.USBL_RESIDUAL)
    ukf.x, ukf.P = x0.copy(), p0.copy()
    ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)
    return ukf


def test_a_fix_from_a_tight_prior_is_one_unscented_update_equal_to_filterpys() -> None:
    """A prior this tight (its spread in measurement space under R) needs no progressive steps:
    one update, identical to filterpy's own with the default sigma points."""
    x0 = np.array([30.0, -20.0, 0.4, 0.01, 0.002])
    p0 = np.diag([0.3**2, 0.3**2, math.radians(0.2) ** 2, math.radians(1.5) ** 2, 0.003**2])
    beacon, dz = np.array([120.0, 40.0]), 30.0
    slant, azimuth = models.usbl_h(np.array([30.4, -19.7, 0.4, 0.0, 0.0]), beacon, dz)
    r = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), dz, UsblConstants())
    ref = _filterpy_reference(x0, p0)
    ref.update(np.array([slant, azimuth]), R=r, beacon_xy=beacon, dz=dz)
    spread = ref.S - r
    assert np.trace(spread @ np.linalg.inv(r)) / 2 <= 2.0  # one step: ceil(log2(ratio)) <= 1

    f = NavFilter(x0, p0, FilterParams())
    result = f.update_usbl(float(slant), float(azimuth), beacon, dz)
    _, x, p = f.snapshot()
    assert result.accepted
    assert result.mahalanobis2 == pytest.approx(ref.mahalanobis**2, rel=1e-9)
    np.testing.assert_allclose(result.innovation, ref.y, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x, ref.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(p, 0.5 * (ref.P + ref.P.T), rtol=1e-7, atol=1e-14)


def test_a_far_beacon_across_the_origin_is_fused_in_polar_form() -> None:
    """The polar form needs the beacon far outside the position spread, measured from the
    estimate: 180 m away here against 3 x 20 m (it is 45 m from the origin's mirror image)."""
    x0 = np.array([100.0, 50.0, 0.0, 0.0, 0.0])
    p0 = np.diag([20.0**2, 20.0**2, math.radians(1.0) ** 2, math.radians(1.5) ** 2, 0.003**2])
    beacon, dz = np.array([-60.0, -30.0]), 30.0
    slant, azimuth = models.usbl_h(x0, beacon, dz)
    f = NavFilter(x0, p0, FilterParams())
    result = f.update_usbl(float(slant), float(azimuth + math.radians(2.0)), beacon, dz)
    # polar innovation: metres of range, radians of azimuth (the offset form's would be metres, ~6 m across)
    assert result.accepted
    assert abs(result.innovation[0]) < 2.0
    assert result.innovation[1] == pytest.approx(math.radians(2.0), abs=0.005)
