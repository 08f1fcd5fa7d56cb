"""Geodesy (WGS84 <-> local NED) and the navigation models of gateway.nav.models."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pyproj import Geod

from gateway.nav import models
from gateway.nav.models import BIAS, THETA, UsblConstants, X, Y
from protocols.geodesy import LocalFrame

WGS84 = Geod(ellps="WGS84")

# --------------------------------------------------------------------------
# geodesy

origins = st.tuples(st.floats(-70.0, 70.0), st.floats(-179.0, 179.0))
local = st.floats(-20_000.0, 20_000.0)
ORIGIN_RESOLUTION_M = 2e-3  # PROJ's reading of the origin (1e-8 deg, 1.1 mm), with room


@settings(max_examples=200, deadline=None)
@given(origins, local, local)
def test_local_geo_round_trip_within_a_millimetre(origin: tuple[float, float], north: float,
                                                  east: float) -> None:
    frame = LocalFrame(*origin)
    lat, lon = frame.to_geo(north, east)
    n2, e2 = frame.to_local(lat, lon)
    assert abs(n2 - north) < 1e-3 and abs(e2 - east) < 1e-3


@settings(max_examples=100, deadline=None)
@given(origins, local, local)
def test_many_matches_scalar(origin: tuple[float, float], north: float, east: float) -> None:
    frame = LocalFrame(*origin)
    lat, lon = frame.to_geo_many(np.array([north, 0.0]), np.array([east, 0.0]))
    assert (lat[0], lon[0]) == pytest.approx(frame.to_geo(north, east), abs=1e-12)
    # PROJ reads the origin from its parameter string to about 1e-8 deg (a millimetre)
    assert (lat[1], lon[1]) == pytest.approx((origin[0], origin[1]), abs=1e-7)
    n, e = frame.to_local_many(lat, lon)
    assert n == pytest.approx([north, 0.0], abs=1e-3) and e == pytest.approx([east, 0.0], abs=1e-3)


@settings(max_examples=100, deadline=None)
@given(origins, local, local)
def test_distance_and_bearing_from_origin_match_the_ellipsoid(origin: tuple[float, float],
                                                             north: float, east: float) -> None:
    """Azimuthal equidistant about the origin: exact range, bearing atan2(east, north)."""
    r = math.hypot(north, east)
    if r < 1.0:
        return
    frame = LocalFrame(*origin)
    lat, lon = frame.to_geo(north, east)
    az, _, dist = WGS84.inv(origin[1], origin[0], lon, lat)
    # PROJ takes the origin to 1e-8 deg (an origin 9.9e-9 deg east of the meridian is read as on it):
    # 1.1 mm at the equator, along the line of sight or across it (at a metre's range, 1e-3 rad of bearing)
    assert dist == pytest.approx(r, abs=ORIGIN_RESOLUTION_M)
    assert r * abs(models.wrap_angle(math.radians(az) - math.atan2(east, north))) <= ORIGIN_RESOLUTION_M


def test_origin_maps_to_zero() -> None:
    frame = LocalFrame(43.2, 5.3)
    assert frame.to_local(43.2, 5.3) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert frame.to_geo(0.0, 0.0) == pytest.approx((43.2, 5.3), abs=1e-12)


def test_north_is_plus_latitude_and_east_is_plus_longitude() -> None:
    frame = LocalFrame(43.2, 5.3)
    lat, lon = frame.to_geo(1000.0, 0.0)
    assert lat > 43.2 and lon == pytest.approx(5.3, abs=1e-9)
    # one km north is about 1000 / 111 km of latitude
    assert lat - 43.2 == pytest.approx(1000.0 / 111_100.0, rel=0.01)
    lat, lon = frame.to_geo(0.0, 1000.0)
    assert lon > 5.3 and lat == pytest.approx(43.2, abs=1e-4)
    assert lon - 5.3 == pytest.approx(1000.0 / (111_320.0 * math.cos(math.radians(43.2))), rel=0.01)
    n, e = frame.to_local(43.21, 5.3)
    assert n > 0 and abs(e) < 1e-6
    n, e = frame.to_local(43.2, 5.31)
    assert e > 0 and abs(n) < 1.0


@pytest.mark.parametrize("origin", [(90.0, 0.0), (-90.0, 0.0), (0.0, 181.0), (float("nan"), 0.0)])
def test_invalid_origin_is_refused(origin: tuple[float, float]) -> None:
    with pytest.raises(ValueError):
        LocalFrame(*origin)


# --------------------------------------------------------------------------
# wrap_angle


@settings(max_examples=300)
@given(st.floats(-1e4, 1e4))
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    w = float(models.wrap_angle(a))
    assert -math.pi < w <= math.pi
    k = (a - w) / (2.0 * math.pi)
    assert k == pytest.approx(round(k), abs=1e-9)


def test_wrap_angle_edges() -> None:
    assert float(models.wrap_angle(math.pi)) == math.pi
    assert float(models.wrap_angle(-math.pi)) == math.pi
    assert float(models.wrap_angle(3 * math.pi)) == pytest.approx(math.pi)
    assert float(models.wrap_angle(0.0)) == 0.0
    assert float(models.wrap_angle(2 * math.pi + 0.5)) == pytest.approx(0.5)
    assert float(models.wrap_angle(-0.5)) == -0.5
    out = models.wrap_angle(np.array([-math.pi, 0.1, 7.0]))
    assert out.shape == (3,) and out[0] == math.pi


# --------------------------------------------------------------------------
# motion: turn, then step


def test_quarter_turn_moves_east_not_north() -> None:
    s = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    out = models.motion(s, np.array([1.0, math.pi / 2]))
    assert out[X] == pytest.approx(0.0, abs=1e-12)
    assert out[Y] == pytest.approx(1.0)
    assert out[THETA] == pytest.approx(math.pi / 2)


def test_motion_known_values() -> None:
    s = np.array([10.0, -5.0, math.radians(30.0), 0.02, 0.0])
    out = models.motion(s, np.array([2.0, math.radians(15.0)]), bias_decay=0.5)
    th = math.radians(45.0)
    assert out == pytest.approx([10.0 + 2 * math.cos(th), -5.0 + 2 * math.sin(th), th, 0.01, 0.0])


def test_motion_scale_error_lengthens_the_step() -> None:
    s = np.array([0.0, 0.0, 0.0, 0.0, 0.01])
    out = models.motion(s, np.array([100.0, 0.0]))
    assert out[X] == pytest.approx(101.0) and out[models.SCALE] == 0.01


def test_motion_wraps_heading() -> None:
    s = np.array([0.0, 0.0, 3.0, 0.0, 0.0])
    out = models.motion(s, np.array([1.0, 0.5]))
    assert -math.pi < out[THETA] <= math.pi
    assert out[THETA] == pytest.approx(3.5 - 2 * math.pi)
    assert out[X] == pytest.approx(math.cos(3.5)) and out[Y] == pytest.approx(math.sin(3.5))


def test_motion_does_not_modify_its_inputs() -> None:
    s = np.array([1.0, 2.0, 0.3, 0.1, 0.002])
    u = np.array([1.0, 0.2])
    s0, u0 = s.copy(), u.copy()
    models.motion(s, u, 0.9)
    assert np.array_equal(s, s0) and np.array_equal(u, u0)


def test_motion_broadcasts_like_a_loop() -> None:
    rng = np.random.default_rng(1)
    s = np.column_stack([rng.normal(0, 100, 50), rng.normal(0, 100, 50),
                         rng.uniform(-math.pi, math.pi, 50), rng.normal(0, 0.05, 50),
                         rng.normal(0, 0.003, 50)])
    u = np.column_stack([rng.uniform(0, 3, 50), rng.normal(0, 0.3, 50)])
    batch = models.motion(s, u, 0.99)
    loop = np.array([models.motion(s[i], u[i], 0.99) for i in range(50)])
    assert batch.shape == (50, 5)
    np.testing.assert_allclose(batch, loop, rtol=0, atol=1e-12)
    # one state, many inputs; and a (runs, steps) batch
    one = models.motion(s[0], u, 0.99)
    np.testing.assert_allclose(one, [models.motion(s[0], u[i], 0.99) for i in range(50)], atol=1e-12)
    grid = models.motion(s.reshape(5, 10, 5), u.reshape(5, 10, 2), 0.99)
    np.testing.assert_allclose(grid.reshape(50, 5), loop, atol=1e-12)


def test_motion_jacobians_match_finite_differences() -> None:
    s = np.array([3.0, -4.0, 0.7, 0.02, 0.003])
    u = np.array([1.8, 0.1])
    f, g = models.motion_jacobians(s, u, 0.95)
    eps = 1e-6
    for j in range(5):
        ds = np.zeros(5)
        ds[j] = eps
        col = (models.motion(s + ds, u, 0.95) - models.motion(s - ds, u, 0.95)) / (2 * eps)
        np.testing.assert_allclose(f[:, j], col, atol=1e-6)
    for j in range(2):
        du = np.zeros(2)
        du[j] = eps
        col = (models.motion(s, u + du, 0.95) - models.motion(s, u - du, 0.95)) / (2 * eps)
        np.testing.assert_allclose(g[:, j], col, atol=1e-6)


# --------------------------------------------------------------------------
# measurement models


def test_compass_h_is_heading_plus_bias_wrapped() -> None:
    s = np.array([[0.0, 0.0, 0.3, 0.1], [0.0, 0.0, 3.1, 0.1]])
    z = models.compass_h(s)
    assert z.shape == (2, 1)
    assert z[0, 0] == pytest.approx(0.4)
    assert z[1, 0] == pytest.approx(3.2 - 2 * math.pi)


def test_usbl_h_known_geometry() -> None:
    s = np.array([0.0, 0.0, 0.0, 0.0])
    beacon = np.array([30.0, 40.0])
    z = models.usbl_h(s, beacon, 0.0)
    assert z == pytest.approx([50.0, math.atan2(40.0, 30.0)])
    z = models.usbl_h(s, beacon, 120.0)
    assert z[0] == pytest.approx(130.0)
    # heading east: a beacon due north is on the port side (azimuth -pi/2)
    z = models.usbl_h(np.array([0.0, 0.0, math.pi / 2, 0.0]), np.array([100.0, 0.0]), 0.0)
    assert z == pytest.approx([100.0, -math.pi / 2])
    # beacon astern: azimuth +-pi, wrapped to pi
    z = models.usbl_h(np.array([10.0, 0.0, 0.0, 0.3]), np.array([0.0, 0.0]), 0.0)
    assert z == pytest.approx([10.0, math.pi])
    # the compass bias does not enter the USBL azimuth (measured from the bow)
    z = models.usbl_h(np.array([0.0, 0.0, 0.5, 0.2]), np.array([0.0, 10.0]), 0.0)
    assert z[1] == pytest.approx(math.pi / 2 - 0.5)


def test_usbl_h_broadcasts() -> None:
    rng = np.random.default_rng(2)
    s = np.column_stack([rng.normal(0, 50, 20), rng.normal(0, 50, 20), rng.uniform(-3, 3, 20),
                         np.zeros(20)])
    beacon = np.array([10.0, -20.0])
    batch = models.usbl_h(s, beacon, 25.0)
    loop = np.array([models.usbl_h(s[i], beacon, 25.0) for i in range(20)])
    np.testing.assert_allclose(batch, loop, atol=1e-12)


# --------------------------------------------------------------------------
# eq. 9


K = UsblConstants()
K_EQ9 = UsblConstants(angle_floor_rad=0.0)  # the paper's eq. 9 alone, without the angular floor


def test_eq9_hand_computed_at_100_m() -> None:
    dt_over_t = 5e-4 * 1500.0 / 100.0  # dT / T with T = r / c
    expected = 100.0 * math.sqrt((2 * 0.001) ** 2 + dt_over_t**2 + 0.01**2)
    assert expected == pytest.approx(1.26590, abs=1e-5)
    assert float(models.usbl_axis_sigma(np.asarray(100.0), np.asarray(1.0), K_EQ9)) == pytest.approx(expected,
                                                                                               rel=1e-12)


def test_eq9_scales_with_abs_cos() -> None:
    full = float(models.usbl_axis_sigma(np.asarray(300.0), np.asarray(1.0), K_EQ9))
    for c in (-1.0, -0.5, 0.0, 0.25, 0.8):
        sigma = float(models.usbl_axis_sigma(np.asarray(300.0), np.asarray(c), K_EQ9))
        assert sigma == pytest.approx(abs(c) * full, abs=1e-12)


def test_eq9_grows_with_range() -> None:
    r = np.array([10.0, 50.0, 100.0, 300.0, 1000.0, 2000.0])
    sigma = models.usbl_axis_sigma(r, np.ones_like(r), K_EQ9)
    assert np.all(np.diff(sigma) > 0)
    # far away the relative terms dominate: sigma ~ r * sqrt((2 dc/c)^2 + (dphi/phi)^2)
    rel = math.sqrt(0.002**2 + 0.01**2)
    assert sigma[-1] / r[-1] == pytest.approx(rel, rel=1e-3)
    # and the timing term keeps it at c * dT near the array
    assert float(models.usbl_axis_sigma(np.asarray(1e-3), np.asarray(1.0), K_EQ9)) == pytest.approx(
        1500.0 * 5e-4, rel=1e-3)
    # doubling the range less than doubles sigma (the timing term is constant in metres)
    assert 1.0 < sigma[2] / sigma[1] < 2.0


def test_angle_floor_keeps_an_on_axis_bearing_uncertain() -> None:
    sigma = float(models.usbl_axis_sigma(np.asarray(100.0), np.asarray(0.0), K))
    assert sigma == pytest.approx(100.0 * K.angle_floor_rad)
    full = float(models.usbl_axis_sigma(np.asarray(100.0), np.asarray(1.0), K))
    assert full == pytest.approx(math.hypot(1.26590, 100.0 * K.angle_floor_rad), abs=1e-5)


def test_eq9_constants_are_used() -> None:
    k = UsblConstants(sound_speed=1480.0, rel_sound_speed_error=0.002, timing_error_s=1e-3,
                      rel_phase_error=0.02, angle_floor_rad=0.0)
    expected = 200.0 * 0.6 * math.sqrt(0.004**2 + (1e-3 * 1480.0 / 200.0) ** 2 + 0.02**2)
    assert float(models.usbl_axis_sigma(np.asarray(200.0), np.asarray(0.6), k)) == pytest.approx(expected)


def _assert_spd(slant: float, azimuth: float, dz: float) -> None:
    r = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), dz, K)
    assert r.shape == (2, 2)
    assert np.all(np.isfinite(r))
    assert r[0, 1] == r[1, 0]
    assert np.all(np.linalg.eigvalsh(r) > 0), f"R not positive definite: {r.tolist()}"


@settings(max_examples=300, deadline=None)
@example(slant=100.0, azimuth=0.0, dz_frac=0.0)
@example(slant=100.0, azimuth=0.0, dz_frac=0.3)
@example(slant=500.0, azimuth=math.pi / 2, dz_frac=0.1)
@given(slant=st.floats(1.0, 5000.0), azimuth=st.floats(-math.pi, math.pi), dz_frac=st.floats(0.0, 0.95))
def test_usbl_noise_is_symmetric_positive_definite(slant: float, azimuth: float, dz_frac: float) -> None:
    """On the array's axes too (the explicit examples): the angle floor keeps R definite there.
    An off-axis variant of this test, kept while the on-axis case was expected to fail, is gone:
    this one covers it."""
    _assert_spd(slant, azimuth, dz_frac * slant)


def test_usbl_noise_batch_and_range_growth() -> None:
    slant = np.array([50.0, 100.0, 400.0, 1500.0])
    az = np.array([0.1, -2.0, 1.0, 3.0])
    r = models.usbl_noise(slant, az, 20.0, K)
    assert r.shape == (4, 2, 2)
    for i in range(4):
        np.testing.assert_allclose(r[i], models.usbl_noise(np.asarray(slant[i]), np.asarray(az[i]), 20.0, K))
    r_same_az = models.usbl_noise(slant, np.zeros(4), 20.0, K)
    assert np.all(np.diff(r_same_az[:, 0, 0]) > 0)  # range variance grows with range


def test_usbl_noise_level_and_side() -> None:
    """Bow-on, level: range error is the x-axis sigma; azimuth error the y-axis one (zero there)."""
    slant = 100.0
    r = models.usbl_noise(np.asarray(slant), np.asarray(0.0), 0.0, K)
    sx = float(models.usbl_axis_sigma(np.asarray(slant), np.asarray(1.0), K))
    assert r[0, 0] == pytest.approx(2.0 * sx**2, rel=1e-6)  # constant + equal random part
    assert r[0, 1] == pytest.approx(0.0, abs=1e-12)
    # a beacon abeam swaps the roles of the axes: same range variance
    r90 = models.usbl_noise(np.asarray(slant), np.asarray(math.pi / 2), 0.0, K)
    assert r90[0, 0] == pytest.approx(r[0, 0], rel=1e-9)
    # 45 degrees: the cross-LOS component is non-zero
    r45 = models.usbl_noise(np.asarray(slant), np.asarray(math.pi / 4), 0.0, K)
    assert r45[1, 1] > 0.0


# --------------------------------------------------------------------------
# angle-aware residuals and means


def test_residual_state_wraps_only_heading() -> None:
    a = np.array([10.0, 5.0, math.pi - 0.1, 0.3])
    b = np.array([4.0, 7.0, -math.pi + 0.1, 0.1])
    y = models.residual_state(a, b)
    assert y == pytest.approx([6.0, -2.0, -0.2, 0.2])


def test_mean_state_across_the_wrap() -> None:
    sigmas = np.array([[1.0, 0.0, math.pi - 0.1, 0.0], [3.0, 2.0, -math.pi + 0.1, 0.2]])
    w = np.array([0.5, 0.5])
    m = models.mean_state(sigmas, w)
    assert m[X] == pytest.approx(2.0) and m[Y] == pytest.approx(1.0) and m[BIAS] == pytest.approx(0.1)
    assert abs(abs(m[THETA]) - math.pi) < 1e-9  # not 0, which a plain mean would give


def test_mean_state_handles_negative_weights() -> None:
    """Merwe sigma points have a negative centre weight; the circular mean must still be right."""
    theta = 2.5
    sigmas = np.array([[0.0, 0.0, theta, 0.0], [0.0, 0.0, theta + 0.2, 0.0], [0.0, 0.0, theta - 0.2, 0.0]])
    w = np.array([-1.0, 1.0, 1.0])
    assert models.mean_state(sigmas, w)[THETA] == pytest.approx(theta, abs=1e-12)


def test_angle_aware_residual_and_mean_for_measurements() -> None:
    residual = models.angle_aware_residual((1,))
    mean = models.angle_aware_mean((1,))
    y = residual(np.array([100.0, -3.1]), np.array([90.0, 3.1]))
    assert y == pytest.approx([10.0, 2 * math.pi - 6.2])
    sig = np.array([[100.0, 3.0], [110.0, -3.0]])
    z = mean(sig, np.array([0.5, 0.5]))
    assert z[0] == pytest.approx(105.0)
    assert abs(abs(z[1]) - math.pi) < 1e-9
    # batched residual over sigma points
    ys = residual(sig, np.array([105.0, math.pi]))
    assert ys == pytest.approx(np.array([[-5.0, 3.0 - math.pi], [5.0, math.pi - 3.0]]))


def test_an_origin_a_hair_off_the_meridian_is_within_the_resolution() -> None:
    """The failing example hypothesis found: an origin 8e-9 deg east, a point a metre north."""
    frame = LocalFrame(0.0, 8.0457e-09)
    lat, lon = frame.to_geo(1.0, 0.0)
    az, _, dist = WGS84.inv(8.0457e-09, 0.0, lon, lat)
    assert dist == pytest.approx(1.0, abs=ORIGIN_RESOLUTION_M)
    assert abs(models.wrap_angle(math.radians(az))) <= ORIGIN_RESOLUTION_M
