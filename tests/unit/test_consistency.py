"""Filter consistency (NEES) over a Monte Carlo of the simulated sensors.

The truth is drawn from the filter's prior and driven through the
simulator's own error terms (``sim_vehicle.batch``: gyro angle random walk
and bias, compass white noise and Gauss-Markov bias, DVL white noise and
scale factor) and USBL fixes with eq. 9's constant and random parts. NEES is
taken over ``[x, y, theta, b]``, the states with a defined truth.

The fixes of one pass share the beacon's constant error, and the filter
weights them for it (``models.pass_inflation``): with fixes, the mean NEES
keeps to the band at 99.5 % of the steps; without, at about 97 % (the
gyro bias, which the filter does not model, shows as brief excursions a
few per cent above the band's upper edge).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from gateway.nav.batched import BatchedNavFilter
from gateway.nav.models import pass_inflation
from gateway.nav.prediction import sample_path
from gateway.planning.scenario import load_scenario
from protocols.sensor_grades import SensorGrades
from sim_vehicle.batch import simulate_steps, usbl_axis_sigma

RUNS = 300
BEACONS = (np.array([700.0, 20.0]), np.array([1400.0, 300.0]))
BEACON_DEPTH, AUV_DEPTH = 60.0, 30.0


def mean_nees(with_fixes: bool) -> np.ndarray:
    scenario = load_scenario("quick")
    params, usbl = scenario.filter_params(), scenario.usbl
    config = SensorGrades(**{k: getattr(scenario.sensors, k) for k in scenario.sensors.__dataclass_fields__})
    pts = []
    for k in range(3):
        a, b = (0.0, 1500.0) if k % 2 == 0 else (1500.0, 0.0)
        pts += [(a, 150.0 * k), (b, 150.0 * k)]
    path = sample_path(np.array(pts), 2.572, 1.0)
    rng = np.random.default_rng(2)
    p0 = scenario.initial_covariance()
    start = np.column_stack([rng.normal(0, math.sqrt(p0[0, 0]), RUNS), rng.normal(0, math.sqrt(p0[1, 1]), RUNS),
                             path.theta[0] + rng.normal(0, math.sqrt(p0[2, 2]), RUNS)])
    m = simulate_steps(path.u[:, 0], path.u[:, 1], start, config, 1.0, rng)
    x0 = np.zeros((RUNS, 5))
    x0[:, 2] = path.theta[0]
    f = BatchedNavFilter(x0, np.broadcast_to(p0, (RUNS, 5, 5)), params)
    dz = BEACON_DEPTH - AUV_DEPTH
    constant = [rng.standard_normal((RUNS, 3)) for _ in BEACONS]
    count = [np.zeros(RUNS) for _ in BEACONS]
    nees = np.zeros(len(path.u))
    for k in range(len(path.u)):
        f.predict(np.column_stack([m.d[:, k], m.omega[:, k]]), 1.0)
        f.update_compass(m.compass[:, k])
        truth = m.truth[:, k + 1]
        for beacon, const, n in zip(BEACONS, constant, count, strict=True) if with_fixes else ():
            rel = np.column_stack([beacon[0] - truth[:, 0], beacon[1] - truth[:, 1], np.full(RUNS, dz)])
            slant = np.linalg.norm(rel, axis=1)
            heard = slant <= scenario.d_max_m
            if not heard.any():
                continue
            c, s = np.cos(truth[:, 2]), np.sin(truth[:, 2])
            array = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
            sigma = usbl_axis_sigma(slant, array / slant[:, None], usbl.sound_speed, usbl.rel_sound_speed_error,
                                    usbl.timing_error_s, usbl.rel_phase_error, usbl.angle_floor_rad)
            meas = array + sigma * (const + usbl.random_to_constant * rng.standard_normal((RUNS, 3)))
            n += heard
            f.update_usbl(np.linalg.norm(meas, axis=1), np.arctan2(meas[:, 1], meas[:, 0]),
                          np.broadcast_to(beacon, (RUNS, 2)), np.full(RUNS, dz), heard,
                          pass_inflation(n, usbl.random_to_constant))
        heading_error = (f.x[:, 2] - truth[:, 2] + np.pi) % (2 * np.pi) - np.pi
        e = np.column_stack([f.x[:, 0] - truth[:, 0], f.x[:, 1] - truth[:, 1], heading_error,
                             f.x[:, 3] - m.compass_bias[:, k + 1]])
        nees[k] = np.mean(np.einsum("ri,rij,rj->r", e, np.linalg.inv(f.p[:, :4, :4]), e))
    return nees


BAND = (chi2.ppf(0.025, 4 * RUNS) / RUNS, chi2.ppf(0.975, 4 * RUNS) / RUNS)


@pytest.mark.parametrize("with_fixes", [False, True])
def test_nees_over_simulated_sensors(with_fixes: bool) -> None:
    """The mean NEES over the runs keeps to the 95 % chi-square band.

    A consistent filter's mean NEES leaves a 95 % band at about 5 % of the
    steps (the band is a per-step probability), so the test asks for at
    least 95 % of the steps inside, the median inside, and no excursion
    beyond 10 % of the band's edge.
    """
    nees = mean_nees(with_fixes)
    inside = (nees >= BAND[0]) & (nees <= BAND[1])
    assert inside.mean() >= 0.95, inside.mean()
    assert BAND[0] <= np.median(nees) <= BAND[1], np.median(nees)
    assert 0.9 * BAND[0] <= nees.min() and nees.max() <= 1.1 * BAND[1], (nees.min(), nees.max())


@pytest.mark.parametrize("horizontal", [60.0, 90.0, 200.0, 450.0])
def test_error_after_a_fix_is_what_eq9_predicts_for_its_slant_range(horizontal: float) -> None:
    """One fix: the position error it leaves is eq. 9's at that slant range, combined with the prior."""
    scenario = load_scenario("quick")
    params, usbl = scenario.filter_params(), scenario.usbl
    runs, dz, prior = 4000, BEACON_DEPTH - AUV_DEPTH, 5.0
    rng = np.random.default_rng(int(horizontal))
    beacon = np.array([horizontal, 0.0])  # dead ahead of an AUV near the origin heading north
    truth = rng.normal(0.0, prior, (runs, 2))
    x0 = np.zeros((runs, 5))
    x0[:, :2] = truth + rng.normal(0.0, prior, (runs, 2))  # estimates drawn from the prior about truth
    f = BatchedNavFilter(x0, np.broadcast_to(np.diag([prior**2, prior**2, 1e-8, 1e-8, 1e-8]), (runs, 5, 5)),
                         params)
    rel = np.column_stack([beacon[0] - truth[:, 0], beacon[1] - truth[:, 1], np.full(runs, dz)])
    slant = np.linalg.norm(rel, axis=1)
    axis_sigma = usbl_axis_sigma(slant, rel / slant[:, None], usbl.sound_speed, usbl.rel_sound_speed_error,
                                 usbl.timing_error_s, usbl.rel_phase_error, usbl.angle_floor_rad)
    total = math.sqrt(1.0 + usbl.random_to_constant**2)  # one fix holds its constant and random parts
    meas = rel + axis_sigma * total * rng.standard_normal((runs, 3))
    accepted, _ = f.update_usbl(np.linalg.norm(meas, axis=1), np.arctan2(meas[:, 1], meas[:, 0]),
                                np.broadcast_to(beacon, (runs, 2)), np.full(runs, dz), np.ones(runs, bool))
    assert accepted.mean() > 0.99
    err = f.x[accepted, :2] - truth[accepted]
    # eq. 9 at each run's own geometry, as an RMS over the runs: along the line of sight
    # (north) the horizontal error is the slant error over cos(elevation); across it
    # (east) it is eq. 9's y axis
    sx, sy, sz = (total * axis_sigma).T
    horiz = np.hypot(rel[:, 0], rel[:, 1])
    along = float(np.sqrt(np.mean((np.hypot(sx * horiz / slant, sz * dz / slant) * slant / horiz) ** 2)))
    across = float(np.sqrt(np.mean(sy**2)))

    def with_prior(fix: float) -> float:
        return 1.0 / math.sqrt(1.0 / fix**2 + 1.0 / prior**2)

    assert err[:, 0].std() == pytest.approx(with_prior(along), rel=0.1)
    assert err[:, 1].std() == pytest.approx(with_prior(across), rel=0.15)
