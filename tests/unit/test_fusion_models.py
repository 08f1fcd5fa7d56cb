"""The models behind the fusion's terms (gateway.nav.models), each against an independent reference.

The weighting of repeated fixes against the least-squares mean of correlated
measurements, eq. 9's polar covariance against the linearised array-frame
covariance, the motion Jacobians against finite differences, and the USBL's
horizontal reach against Pythagoras (issue 16: mutants of models.py).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gateway.nav import models, usbl_kernel
from gateway.nav.models import UsblConstants


def _mean_variance(k: int, constant: float, random: float) -> float:
    """Variance of the best linear unbiased mean of k measurements sharing an error of variance
    ``constant`` and each with its own of variance ``random``: 1 / (1^T C^-1 1), C = a 1 1^T + b I."""
    c = constant * np.ones((k, k)) + random * np.eye(k)
    ones = np.ones(k)
    return float(1.0 / (ones @ np.linalg.solve(c, ones)))


def test_the_kth_fix_of_a_pass_with_equal_parts_is_weighted_k_k_plus_1_over_2() -> None:
    """random_to_constant 1 (the default): R_k = k (k + 1) / 2 times one fix's R."""
    k = np.arange(1, 31)
    np.testing.assert_allclose(models.pass_inflation(k, 1.0), k * (k + 1) / 2.0, rtol=1e-12)
    assert float(models.pass_inflation(1, 1.0)) == 1.0
    assert float(models.pass_inflation(0.5, 1.0)) == 1.0  # below the first fix: the first fix's weight


@pytest.mark.parametrize("rho", [0.3, 1.0, 2.5])
def test_the_fixes_of_a_pass_hold_the_information_of_their_least_squares_mean(rho: float) -> None:
    """One fix's R split into a constant part 1 / (1 + rho^2) and a random part rho^2 / (1 + rho^2):
    the first k fixes, fused as independent with R_j = pass_inflation(j), hold exactly the information
    of the best linear mean of k such correlated measurements (computed here from their covariance
    matrix), which saturates at 1 / constant."""
    constant, random = 1.0 / (1.0 + rho**2), rho**2 / (1.0 + rho**2)
    k = np.arange(1, 21)
    information = np.cumsum(1.0 / models.pass_inflation(k, rho))
    reference = np.array([1.0 / _mean_variance(int(n), constant, random) for n in k])
    np.testing.assert_allclose(information, reference, rtol=1e-9)
    assert information[-1] < 1.0 / constant


def test_a_pass_needs_a_random_part() -> None:
    with pytest.raises(ValueError, match="random_to_constant"):
        models.pass_inflation(3, 0.0)


def _axis_variance(slant: float, cos: float, k: UsblConstants) -> float:
    """Eq. 9 by hand, constant and random parts added: (1 + rho^2) r^2 (cos^2 rel^2 + floor^2)."""
    rel2 = (2.0 * k.rel_sound_speed_error) ** 2 + (k.timing_error_s * k.sound_speed / slant) ** 2 \
        + k.rel_phase_error**2
    return (1.0 + k.random_to_constant**2) * slant**2 * (cos**2 * rel2 + k.angle_floor_rad**2)


@pytest.mark.parametrize(("slant", "azimuth", "dz"), [(150.0, 0.7, 30.0), (80.0, -2.4, 60.0), (300.0, 1.9, -40.0)])
def test_eq9_polar_covariance_is_the_array_frame_covariance_through_the_measurement(
        slant: float, azimuth: float, dz: float) -> None:
    """The beacon at slant * (cos a, cos b, cos g) in the array frame, eq. 9's independent axis errors
    there, mapped to [slant, azimuth] by the Jacobian of (|p|, atan2(p_y, p_x)) (finite differences):
    the same 2x2 covariance as models.usbl_noise, with a random-to-constant ratio other than 1."""
    k = UsblConstants(random_to_constant=0.6)
    horiz = math.sqrt(slant**2 - dz**2)
    p = np.array([horiz * math.cos(azimuth), horiz * math.sin(azimuth), dz])
    cov = np.diag([_axis_variance(slant, float(c), k) for c in p / slant])

    def measure(q: np.ndarray) -> np.ndarray:
        return np.array([np.linalg.norm(q), math.atan2(q[1], q[0])])

    h = 1e-4
    jac = np.column_stack([(measure(p + h * e) - measure(p - h * e)) / (2 * h) for e in np.eye(3)])
    expected = jac @ cov @ jac.T
    r = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), dz, k)
    np.testing.assert_allclose(r, expected, rtol=1e-6, atol=1e-14)
    assert abs(r[0, 1]) > 1e-3 * math.sqrt(r[0, 0] * r[1, 1])  # a correlated case: the sign matters
    # the compiled form the compiled loops take (the batched filter's update, the pass predictor)
    compiled = np.zeros((2, 2))
    assert usbl_kernel.polar_noise(slant, azimuth, dz, k.vector(), compiled) == pytest.approx(horiz, rel=1e-12)
    np.testing.assert_allclose(compiled, r, rtol=1e-12, atol=0.0)


def test_the_compiled_eq9_is_the_reference_over_geometries_and_constants() -> None:
    """``usbl_kernel.polar_noise`` against ``models.usbl_noise`` from overhead to the horizon, all round
    the bow, beacons above and below, and constants other than the defaults (each field read from its
    own slot of ``UsblConstants.vector``)."""
    k = UsblConstants(sound_speed=1480.0, rel_sound_speed_error=0.003, timing_error_s=2e-4,
                      rel_phase_error=0.02, random_to_constant=0.7, angle_floor_rad=0.004)
    vector = k.vector()
    assert list(vector) == [getattr(k, f.name) for f in dataclasses.fields(k)]
    out = np.zeros((2, 2))
    for slant in (31.0, 80.0, 400.0, 2500.0):
        for azimuth in np.linspace(-math.pi, math.pi, 13):
            for dz in (30.0, -30.0, 1e-3):
                reference = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), dz, k)
                usbl_kernel.polar_noise(slant, float(azimuth), dz, vector, out)
                np.testing.assert_allclose(out, reference, rtol=1e-12, atol=0.0)


def test_motion_jacobians_are_the_derivatives_of_the_motion_and_broadcast() -> None:
    """One state under a batch of inputs, and a batch of states under one input: the Jacobians are
    per row, and equal the central differences of models.motion in state and input."""
    states = np.array([[3.0, -2.0, 0.8, 0.01, 0.02], [0.0, 1.0, -2.9, -0.02, 0.0], [10.0, 5.0, 3.1, 0.0, -0.01]])
    inputs = np.array([[2.0, 0.1], [1.5, -0.3], [0.5, 2.0]])
    decay = 0.97
    h = 1e-6
    for s, u in ((states[0], inputs), (states, inputs[0])):
        f, g = models.motion_jacobians(s, u, decay)
        assert f.shape == (3, 5, 5) and g.shape == (3, 5, 2)
        for r in range(3):
            sr, ur = np.broadcast_to(s, (3, 5))[r], np.broadcast_to(u, (3, 2))[r]
            for j in range(5):
                e = np.eye(5)[j] * h
                np.testing.assert_allclose(f[r, :, j], (models.motion(sr + e, ur, decay)
                                                        - models.motion(sr - e, ur, decay)) / (2 * h), atol=1e-8)
            for j in range(2):
                e = np.eye(2)[j] * h
                np.testing.assert_allclose(g[r, :, j], (models.motion(sr, ur + e, decay)
                                                        - models.motion(sr, ur - e, decay)) / (2 * h), atol=1e-8)


def test_the_horizontal_reach_is_pythagoras_and_zero_out_of_range() -> None:
    """A beacon 60 m below (or above) heard at up to 100 m slant is heard within 80 m across; one
    deeper than the slant range reaches is heard nowhere."""
    assert models.horizontal_reach(100.0, 60.0) == pytest.approx(80.0)
    assert models.horizontal_reach(100.0, -60.0) == pytest.approx(80.0)
    assert models.horizontal_reach(100.0, 100.0) == 0.0
    assert models.horizontal_reach(50.0, 60.0) == 0.0
