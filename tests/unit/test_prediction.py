"""Predicted error along a path against a Monte Carlo of the same noise model (paper eq. 3, 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams
from gateway.nav.prediction import NominalPath, dead_reckoning_moments, predict_error, sample_path
from gateway.planning.scenario import load_scenario
from protocols.sensor_grades import SensorGrades
from sim_vehicle.batch import simulate_steps

SIGMA_D = 0.1  # m per 1 s step: table 1's sigma_v = 0.1 m/s
SIGMA_W = math.radians(0.5)  # rad per step: table 1's sigma_theta = 0.5 deg


def lawnmower_10km() -> NominalPath:
    lane, spacing, lanes = 1900.0, 150.0, 5
    pts = []
    for k in range(lanes):
        a, b = (0.0, lane) if k % 2 == 0 else (lane, 0.0)
        pts += [(a, k * spacing), (b, k * spacing)]
    path = sample_path(np.array(pts), 2.572, 1.0)
    assert 9900 < path.u[:, 0].sum() < 10100
    return path


def monte_carlo(path: NominalPath, steps: np.ndarray, runs: int, rng: np.random.Generator,
                chunk: int = 2000) -> np.ndarray:
    """Dead reckoning of noisy steps, turn first, then step (eq. 3): errors (runs, len(steps), 2)."""
    n = len(path.u)
    out = []
    for start in range(0, runs, chunk):
        r = min(chunk, runs - start)
        d = path.u[:, 0] + SIGMA_D * rng.standard_normal((r, n))
        theta = path.theta[0] + np.cumsum(path.u[:, 1] + SIGMA_W * rng.standard_normal((r, n)), axis=1)
        x = np.cumsum(d * np.cos(theta), axis=1) - (path.xy[1:, 0] - path.xy[0, 0])
        y = np.cumsum(d * np.sin(theta), axis=1) - (path.xy[1:, 1] - path.xy[0, 1])
        out.append(np.stack([x[:, steps], y[:, steps]], axis=-1))
    return np.concatenate(out)


# With 2000 runs the sampling error of a standard deviation is itself 2 to 6 % here
# (the heading wanders 30 degrees, the errors are heavy-tailed), so the 5 % check is run
# on ten times as many runs, where that error is about 1 %; 2000-run figures are in the
# benchmark (benchmarks/nav.py).
RUNS = 20_000


def test_dead_reckoning_bias_and_spread_match_monte_carlo_within_5_percent() -> None:
    path = lawnmower_10km()
    predicted = dead_reckoning_moments(path, SIGMA_D, SIGMA_W)
    steps = np.linspace(len(path.u) // 10, len(path.u) - 1, 8).astype(int)
    errors = monte_carlo(path, steps, RUNS, np.random.default_rng(20261213))
    for col, k in enumerate(steps):
        sample = errors[:, col]
        std_mc = sample.std(axis=0)
        std_pred = np.sqrt(np.diag(predicted.covariance[k + 1]))
        assert std_mc == pytest.approx(std_pred, rel=0.05), (k, std_mc, std_pred)
        # The bias is small against the spread on a lawnmower (lanes cancel): hold it to
        # 5 % where it stands out of the Monte Carlo's own sampling error, else to that error.
        bias_mc = sample.mean(axis=0)
        bias_pred = predicted.bias[k + 1]
        tolerance = np.maximum(0.05 * np.abs(bias_pred), 3.0 * std_mc / math.sqrt(RUNS))
        assert np.all(np.abs(bias_mc - bias_pred) <= tolerance), (k, bias_mc, bias_pred, tolerance)
        corr_mc = np.corrcoef(sample.T)[0, 1]
        cov = predicted.covariance[k + 1]
        assert corr_mc == pytest.approx(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]), abs=0.03)


def test_eq4_bias_on_a_straight_run() -> None:
    """Straight north: mu_x = sum d (exp(-i s^2 / 2) - 1), mu_y = 0 (x north, y east)."""
    path = sample_path(np.array([(0.0, 0.0), (5000.0, 0.0)]), 2.5, 1.0)
    m = dead_reckoning_moments(path, SIGMA_D, SIGMA_W)
    i = np.arange(1, len(path.u) + 1)
    expected = np.sum(path.u[:, 0] * (np.exp(-i * SIGMA_W**2 / 2) - 1.0))
    assert m.bias[-1, 0] == pytest.approx(expected, rel=1e-9)
    assert abs(m.bias[-1, 1]) < 1e-9
    assert m.bias[-1, 0] < -100.0  # heading random walk shortens the dead-reckoned run


def test_predicted_covariance_with_compass_matches_the_filter_over_monte_carlo() -> None:
    """The planner's linearised prediction (with compass updates) against the errors of the
    batched UKF over 2000 runs of the same noise model, along the same 10 km lawnmower.

    The prediction linearises about the planned path. Where heading errors are a few
    degrees the runs' paths turn away from it and mix the large cross-track error into
    along-track (30 % more along-track spread at 5 deg): the check uses a compass
    whose bias is known to a degree, where the linearisation is what the planner uses.
    """
    params = FilterParams(sigma_d=SIGMA_D, sigma_omega=math.radians(0.05), sigma_compass=math.radians(0.3),
                          sigma_compass_bias=math.radians(1.0), compass_bias_tau_s=3600.0, sigma_scale=0.002)
    path = lawnmower_10km()
    n, runs = len(path.u), 2000
    p0 = np.diag([4.0, 4.0, math.radians(1.0) ** 2, params.sigma_compass_bias**2, params.sigma_scale**2])
    predicted = predict_error(path, params, p0, use_compass=True)
    rng = np.random.default_rng(5)
    sd = np.sqrt(np.diag(p0))
    truth0 = np.column_stack([path.xy[0, 0] + sd[0] * rng.standard_normal(runs),
                              path.xy[0, 1] + sd[1] * rng.standard_normal(runs),
                              path.theta[0] + sd[2] * rng.standard_normal(runs)])
    bias = sd[3] * rng.standard_normal(runs)
    scale = sd[4] * rng.standard_normal(runs)
    x0 = np.zeros((runs, 5))
    x0[:, :2] = path.xy[0]
    x0[:, 2] = path.theta[0]
    f = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params)
    tx, ty, tth = truth0[:, 0].copy(), truth0[:, 1].copy(), truth0[:, 2].copy()
    phi = params.decay(1.0)
    checks = set(np.linspace(n // 10, n - 1, 6).astype(int))
    for k in range(n):
        d, w = path.u[k]
        tth = tth + w
        tx, ty = tx + d * np.cos(tth), ty + d * np.sin(tth)
        bias = phi * bias + params.sigma_compass_bias * math.sqrt(1 - phi * phi) * rng.standard_normal(runs)
        u = np.column_stack([d / (1 + scale) + SIGMA_D * rng.standard_normal(runs),
                             w + params.sigma_omega * rng.standard_normal(runs)])
        f.predict(u, 1.0)
        f.update_compass(tth + bias + params.sigma_compass * rng.standard_normal(runs))
        if k in checks:
            err = np.column_stack([f.x[:, 0] - tx, f.x[:, 1] - ty])
            std_pred = np.sqrt(np.diag(predicted.covariance[k + 1])[:2])
            assert err.std(axis=0) == pytest.approx(std_pred, rel=0.05), (k, err.std(axis=0), std_pred)
            assert np.all(np.abs(err.mean(axis=0)) <= 3 * std_pred / math.sqrt(runs) + 0.05 * std_pred)


def test_predicted_95th_percentile_matches_the_simulated_sensors_within_20_percent() -> None:
    """The planner's prediction against the simulator's own error terms (gyro angle random
    walk and bias, compass white noise and Gauss-Markov bias, DVL noise and scale factor),
    with the gateway's filter in the loop: the 95th percentile of the position error along
    a 10 km lawnmower."""
    scenario = load_scenario("quick")
    params = scenario.filter_params()
    config = SensorGrades(**{k: getattr(scenario.sensors, k) for k in scenario.sensors.__dataclass_fields__})
    path = lawnmower_10km()
    runs, n = 1000, len(path.u)
    p0 = scenario.initial_covariance()
    predicted = predict_error(path, params, p0, use_compass=True)
    rng = np.random.default_rng(3)
    sd = np.sqrt(np.diag(p0))
    start = np.column_stack([sd[0] * rng.standard_normal(runs), sd[1] * rng.standard_normal(runs),
                             path.theta[0] + sd[2] * rng.standard_normal(runs)])
    m = simulate_steps(path.u[:, 0], path.u[:, 1], start, config, 1.0, rng)
    x0 = np.zeros((runs, 5))
    x0[:, 2] = path.theta[0]
    f = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params)
    unit = np.random.default_rng(9).standard_normal((100_000, 2))
    for k in range(n):
        f.predict(np.column_stack([m.d[:, k], m.omega[:, k]]), 1.0)
        f.update_compass(m.compass[:, k])
        if k % 400 == 399:
            truth = m.truth[:, k + 1]
            simulated = np.percentile(np.hypot(f.x[:, 0] - truth[:, 0], f.x[:, 1] - truth[:, 1]), 95)
            chol = np.linalg.cholesky(predicted.covariance[k + 1][:2, :2])
            expected = np.percentile(np.hypot(*(unit @ chol.T + predicted.bias[k + 1]).T), 95)
            assert simulated == pytest.approx(expected, rel=0.2), (k, simulated, expected)


def test_a_path_is_sampled_at_speed_times_step() -> None:
    """2 m/s at 0.5 s steps: a pose every metre (the tests elsewhere step at 1 s, where speed * step_s
    and speed / step_s agree)."""
    path = sample_path(np.array([(0.0, 0.0), (10.0, 0.0)]), 2.0, 0.5)
    assert len(path.xy) == 11
    assert path.xy[:, 0] == pytest.approx(np.arange(11.0))
    assert path.time == pytest.approx(0.5 * np.arange(11))


def test_a_pass_resolves_the_heading_to_two_fixes_a_chord_apart() -> None:
    """sqrt(2) sigma_fix / chord: fixes of 2 m sigma heard over the 2 sqrt(500^2 - 100^2) m chord."""
    from gateway.nav.prediction import pass_heading_variance

    chord = 2.0 * math.sqrt(500.0**2 - 100.0**2)
    assert pass_heading_variance(np.diag([4.0, 1.0]), 500.0, 100.0) == pytest.approx(2.0 * 4.0 / chord**2, rel=1e-12)


def test_the_eq4_radius_is_the_length_of_the_eq4_bias_from_the_launch() -> None:
    from gateway.nav.prediction import eq4_bias, eq4_radius

    path = lawnmower_10km()
    bias = eq4_bias(path, 0.01)
    radius = eq4_radius(path, 0.01)
    assert radius == pytest.approx(np.hypot(bias[:, 0], bias[:, 1]), rel=1e-12)
    assert radius[0] == 0.0 and len(radius) == len(path.xy) and radius[-1] > 1.0
