"""USBL fixes from a prior position spread comparable to the beacon's range.

The Monte Carlo's failure, in a small controlled setting: an AUV with tens of
metres of dead-reckoning error reaches a beacon about 50 m away. Fused as
``[slant, azimuth]``, the sigma points straddled the beacon and the fix
turned the heading by 20 to 40 deg with a reported sigma of about a degree;
the next pass's fixes were then gated out. A single fix from such a prior
can tell the heading almost nothing (the position it would pin the heading
against is itself 50 m uncertain): the heading must stay put and its error
must stay consistent with its sigma.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.nav import models
from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams, NavFilter
from gateway.planning.scenario import load_scenario
from sim_vehicle.batch import usbl_axis_sigma

PARAMS = FilterParams()
DZ = 30.0
HEADING = math.radians(30.0)
RANGE = 50.0  # horizontal, truth to beacon
SIGMA_XY = 50.0
# the beacon dead ahead of the true AUV at the origin
BEACON = np.array([RANGE * math.cos(HEADING), RANGE * math.sin(HEADING)])


def _prior() -> np.ndarray:
    """50 m of position error, the heading known to 1 deg (the compass), the bias to its stationary sigma."""
    return np.diag([SIGMA_XY**2, SIGMA_XY**2, math.radians(1.0) ** 2, PARAMS.sigma_compass_bias**2,
                    PARAMS.sigma_scale**2])


def _estimate(toward_deg: float, distance: float) -> np.ndarray:
    """The estimate ``distance`` metres from the true position, ``toward_deg`` off the line to the beacon."""
    a = HEADING + math.radians(toward_deg)
    return np.array([distance * math.cos(a), distance * math.sin(a), HEADING, 0.0, 0.0])


# Estimates short of the beacon, on it and beside it. Fused as [slant, azimuth], 35 m short
# turned the heading by 59 deg (and left the AUV 85 m off with 1 m of sigma), on the beacon by
# 3 deg, and 35 m at 30 deg left 2 m of error against 1.3 m of sigma; the other two held.
ESTIMATES = [(0.0, 20.0), (0.0, 35.0), (0.0, 50.0), (30.0, 35.0), (-30.0, 35.0)]


@pytest.mark.parametrize("batched", [False, True], ids=["filterpy", "batched"])
@pytest.mark.parametrize(("toward_deg", "distance"), ESTIMATES)
def test_first_fix_from_a_wide_prior_leaves_the_heading_alone(batched: bool, toward_deg: float,
                                                              distance: float) -> None:
    x0 = _estimate(toward_deg, distance)
    truth = np.array([0.0, 0.0, HEADING, 0.0, 0.0])
    slant, azimuth = models.usbl_h(truth, BEACON, DZ)  # noise-free: the heading has no cause to move
    if batched:
        bf = BatchedNavFilter(x0[None], _prior()[None], PARAMS)
        accepted, _ = bf.update_usbl(np.array([slant]), np.array([azimuth]), BEACON[None], np.array([DZ]),
                                     np.array([True]))
        ok, x, p = bool(accepted[0]), bf.x[0], bf.p[0]
    else:
        f = NavFilter(x0, _prior(), PARAMS)
        ok = f.update_usbl(float(slant), float(azimuth), BEACON, DZ).accepted
        _, x, p = f.snapshot()
    assert ok
    turned = math.degrees(abs(float(models.wrap_angle(x[2] - x0[2]))))
    assert turned < 2.0, turned
    heading_error = float(models.wrap_angle(x[2] - truth[2]))
    assert abs(heading_error) <= 3.0 * math.sqrt(p[2, 2]), (heading_error, p[2, 2])
    # and the fix does place the AUV: range and bearing from a known heading pin the position
    position_error = math.hypot(x[0], x[1])
    assert position_error < 1.0, position_error
    assert position_error <= 3.0 * math.sqrt(np.linalg.eigvalsh(p[:2, :2])[-1])


def test_fixes_from_a_wide_prior_are_consistent() -> None:
    """Over draws from the prior and eq. 9's noise, the first fix leaves a consistent filter.

    Mean NEES over heading, position and the joint ``[x, y, theta, b]`` at
    their dimensions (1, 2, 4): the coupling of position to heading that the
    fix leaves must be right, not only each part's sigma.
    """
    scenario = load_scenario("quick")
    params, usbl = scenario.filter_params(), scenario.usbl
    runs = 2000
    rng = np.random.default_rng(7)
    truth = np.zeros((runs, 5))
    truth[:, 2] = HEADING
    x0 = truth + rng.multivariate_normal(np.zeros(5), _prior(), runs)  # estimates drawn from the prior
    f = BatchedNavFilter(x0, np.broadcast_to(_prior(), (runs, 5, 5)), params)
    # sim_vehicle's receiver: eq. 9 in the array frame of the true heading, constant and random parts
    c, s = math.cos(HEADING), math.sin(HEADING)
    d = BEACON - truth[:, :2]
    rel = np.column_stack([c * d[:, 0] + s * d[:, 1], c * d[:, 1] - s * d[:, 0], np.full(runs, DZ)])
    slant = np.linalg.norm(rel, axis=1)
    sigma = usbl_axis_sigma(slant, rel / slant[:, None], usbl.sound_speed, usbl.rel_sound_speed_error,
                            usbl.timing_error_s, usbl.rel_phase_error, usbl.angle_floor_rad)
    meas = rel + sigma * math.sqrt(1.0 + usbl.random_to_constant**2) * rng.standard_normal((runs, 3))
    accepted, d2 = f.update_usbl(np.linalg.norm(meas, axis=1), np.arctan2(meas[:, 1], meas[:, 0]),
                                 np.broadcast_to(BEACON, (runs, 2)), np.full(runs, DZ), np.ones(runs, bool))
    assert accepted.mean() > 0.99
    assert (d2 >= 0.0).all()  # an innovation covariance that stays positive definite
    turned = np.degrees(np.abs(models.wrap_angle(f.x[:, 2] - x0[:, 2])))
    assert turned.max() < 2.0, turned.max()
    e = (f.x - truth)[accepted, :4]
    e[:, 2] = models.wrap_angle(e[:, 2])
    p = f.p[accepted, :4, :4]
    heading = np.mean(e[:, 2] ** 2 / p[:, 2, 2])
    position = np.mean(np.einsum("ri,rij,rj->r", e[:, :2], np.linalg.inv(p[:, :2, :2]), e[:, :2]))
    joint = np.mean(np.einsum("ri,rij,rj->r", e, np.linalg.inv(p), e))
    # 2000 draws: the means' sampling sigmas are about 3 % of their dimension
    assert heading == pytest.approx(1.0, rel=0.12), heading
    assert position == pytest.approx(2.0, rel=0.12), position
    assert joint == pytest.approx(4.0, rel=0.12), joint


def test_offset_form_is_the_polar_fix_in_the_body_frame() -> None:
    truth = np.array([3.0, -4.0, HEADING, 0.01, 0.0])
    slant, azimuth = models.usbl_h(truth, BEACON, DZ)
    r = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), DZ, PARAMS.usbl)
    z, r_offset = models.usbl_offset(slant, azimuth, DZ, r)
    np.testing.assert_allclose(models.usbl_offset_h(truth, BEACON, HEADING, z), z, atol=1e-9)
    # its heading term is the rotation's derivative at the fix
    step = 1e-6
    turned = truth + np.array([0.0, 0.0, step, 0.0, 0.0])
    exact = models.usbl_h(turned, BEACON, DZ)
    exact_offset, _ = models.usbl_offset(exact[0], exact[1], DZ, r)
    np.testing.assert_allclose(models.usbl_offset_h(turned, BEACON, HEADING, z), exact_offset, atol=1e-9)
    # R mapped through the conversion: a positive definite covariance of about eq. 9's metres
    assert np.linalg.eigvalsh(r_offset)[0] > 0.0
    np.testing.assert_allclose(r_offset, r_offset.T)


def test_polar_form_is_kept_for_a_beacon_far_outside_the_spread() -> None:
    p_xy = np.diag([25.0, 4.0])  # largest sigma 5 m
    assert models.largest_position_variance(p_xy) == pytest.approx(25.0)
    rotated = np.array([[14.5, 10.5], [10.5, 14.5]])  # eigenvalues 25 and 4
    assert models.largest_position_variance(rotated) == pytest.approx(25.0)
    assert models.polar_usable(16.0, 40.0, p_xy, 3.0)
    assert not models.polar_usable(14.0, 40.0, p_xy, 3.0)  # the measured range is inside 3 sigma
    assert not models.polar_usable(40.0, 14.0, p_xy, 3.0)  # the estimate is
    # per run, over a batch
    np.testing.assert_array_equal(models.polar_usable(np.array([60.0, 10.0]), np.array([60.0, 60.0]),
                                                      np.broadcast_to(p_xy, (2, 2, 2)), 3.0), [True, False])
