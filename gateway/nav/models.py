"""Motion and measurement models: pure numpy, broadcasting over leading batch axes.

One set of maths for the online filter (filterpy), the planner's predicted
error and the batched Monte Carlo filter.

Conventions
-----------
* Local frame NED: x north, y east (metres). Heading ``theta`` is yaw,
  clockwise from north, radians, wrapped to (-pi, pi].
* State ``s = [x, y, theta, b, k]``: the paper's ``[x, y, theta]`` (eq. 5)
  plus ``b``, the compass's slowly varying bias (first-order Gauss-Markov),
  and ``k``, the along-track scale error of dead reckoning (a constant).
  The bias is the dominant error of a DVL + magnetic compass dead reckoner;
  a filter that ignores it believes its heading to the compass's white
  noise, grows far too little position uncertainty and then gates out the
  first USBL fix. ``k`` carries the DVL's scale factor and the second-order
  shortening of every step that a persistent heading error causes
  (``cos e ~ 1 - e^2/2``), which white step noise cannot represent: without
  it the filter is overconfident along track (NEES well above its band).
  USBL azimuths (measured from the bow) and successive fixes make both
  observable.
* Input ``u = [d, omega]`` per filter step: distance run along the heading
  and heading change (integrated DVL forward velocity and gyro yaw rate).
* Order of turn and step (paper eq. 3): **turn first, then step**:
  ``theta' = theta + omega``, ``x' = x + d (1 + k) cos(theta')``,
  ``y' = y + d (1 + k) sin(theta')``.
* Compass: ``z = theta + b + noise``.
* USBL (passive, one-way travel time) from a beacon at local ``(bx, by)``,
  ``dz = beacon depth - AUV depth``: ``z = [slant range, azimuth]`` where
  azimuth is the bearing of the beacon clockwise from the bow,
  ``atan2(by - y, bx - x) - theta``, wrapped. A fix is fused in that polar
  form, as its range alone near the vertical (``bearing_usable``), or as the
  beacon's body-frame offset when the beacon lies inside the position
  spread (``polar_usable``, ``usbl_offset_h``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

STATE_DIM = 5
TWO_PI = 2.0 * np.pi
X, Y, THETA, BIAS, SCALE = 0, 1, 2, 3, 4


def wrap_angle(a: FloatArray | float) -> FloatArray:
    """Wrap to (-pi, pi] (``ceil`` puts -pi on +pi; one pass, it sits on every hot path)."""
    a = np.asarray(a, dtype=np.float64)
    return np.asarray(a - TWO_PI * np.ceil((a - np.pi) / TWO_PI))


def motion(s: FloatArray, u: FloatArray, bias_decay: float = 1.0) -> FloatArray:
    """Propagate states ``s[..., 5]`` by inputs ``u[..., 2]`` (turn, then step)."""
    theta = s[..., THETA] + u[..., 1]
    step = u[..., 0] * (1.0 + s[..., SCALE])
    out = np.empty(np.broadcast_shapes(s.shape, (*u.shape[:-1], STATE_DIM)))
    out[..., X] = s[..., X] + step * np.cos(theta)
    out[..., Y] = s[..., Y] + step * np.sin(theta)
    out[..., THETA] = wrap_angle(theta)
    out[..., BIAS] = s[..., BIAS] * bias_decay
    out[..., SCALE] = s[..., SCALE]
    return out


def motion_jacobians(s: FloatArray, u: FloatArray, bias_decay: float = 1.0) -> tuple[FloatArray, FloatArray]:
    """d motion / d state (5x5) and d motion / d input (5x2), broadcasting."""
    theta = s[..., THETA] + u[..., 1]
    c, sn, d = np.cos(theta), np.sin(theta), u[..., 0]
    m = 1.0 + s[..., SCALE]
    shape = np.broadcast_shapes(s.shape[:-1], u.shape[:-1])
    f = np.zeros((*shape, STATE_DIM, STATE_DIM))
    f[..., X, X] = 1.0
    f[..., Y, Y] = 1.0
    f[..., THETA, THETA] = 1.0
    f[..., BIAS, BIAS] = bias_decay
    f[..., SCALE, SCALE] = 1.0
    f[..., X, THETA] = -d * m * sn
    f[..., Y, THETA] = d * m * c
    f[..., X, SCALE] = d * c
    f[..., Y, SCALE] = d * sn
    g = np.zeros((*shape, STATE_DIM, 2))
    g[..., X, 0] = m * c
    g[..., Y, 0] = m * sn
    g[..., X, 1] = -d * m * sn
    g[..., Y, 1] = d * m * c
    g[..., THETA, 1] = 1.0
    return f, g


def compass_h(s: FloatArray) -> FloatArray:
    """Predicted compass reading ``[theta + b]`` (wrapped), shape ``(..., 1)``."""
    return np.asarray(wrap_angle(s[..., THETA] + s[..., BIAS]))[..., None]


def usbl_h(s: FloatArray, beacon_xy: FloatArray, dz: float | FloatArray) -> FloatArray:
    """Predicted ``[slant range, azimuth from the bow]``, shape ``(..., 2)``."""
    dx = beacon_xy[..., 0] - s[..., X]
    dy = beacon_xy[..., 1] - s[..., Y]
    out = np.empty((*s.shape[:-1], 2))
    out[..., 0] = np.sqrt(dx * dx + dy * dy + dz * dz)
    out[..., 1] = wrap_angle(np.arctan2(dy, dx) - s[..., THETA])
    return out


@dataclass(frozen=True, slots=True)
class UsblConstants:
    """Paper eq. 9 and section 5.1: error budget of a USBL fix."""

    sound_speed: float = 1500.0
    rel_sound_speed_error: float = 0.001  # dc / c
    timing_error_s: float = 5e-4  # dT
    rel_phase_error: float = 0.01  # dphi / phi
    random_to_constant: float = 1.0  # random part equal to the constant part
    # Eq. 9 makes an axis's error proportional to |cos| of its angle, so a beacon
    # dead ahead would have an exact bearing (a singular covariance). Real arrays
    # resolve angles no better than about a tenth of a degree: a floor, in
    # quadrature, per axis.
    angle_floor_rad: float = 0.0017453292519943296  # 0.1 deg

    def vector(self) -> FloatArray:
        """The fields in order, for compiled code (``usbl_kernel.polar_noise``)."""
        return np.array([self.sound_speed, self.rel_sound_speed_error, self.timing_error_s, self.rel_phase_error,
                         self.random_to_constant, self.angle_floor_rad])


def usbl_axis_sigma(slant: FloatArray, direction_cos: FloatArray, k: UsblConstants) -> FloatArray:
    """Eq. 9: ``sigma = r sqrt(cos^2 a ((2 dc/c)^2 + (dT/T)^2 + (dphi/phi)^2) + floor^2)``.

    ``direction_cos`` is the cosine of the angle between the line of sight and
    the array axis; ``floor`` is ``angle_floor_rad``. Returns the sigma of the
    constant part; the random part has ``random_to_constant`` times that.
    """
    travel_time = slant / k.sound_speed
    rel = np.sqrt(
        (2.0 * k.rel_sound_speed_error) ** 2
        + (k.timing_error_s / travel_time) ** 2
        + k.rel_phase_error**2
    )
    return np.asarray(slant * np.sqrt((direction_cos * rel) ** 2 + k.angle_floor_rad**2))


def horizontal_range(slant: FloatArray | float, dz: FloatArray | float) -> FloatArray:
    """Horizontal range from slant range and depth difference (a millimetre at least)."""
    return np.asarray(np.sqrt(np.maximum(np.square(slant) - np.square(dz), 1e-6)))


def horizontal_reach(d_max: float, dz: float) -> float:
    """Horizontal distance within which a beacon ``dz`` below (or above) the receiver is heard
    at slant range ``d_max``: 0 when it cannot be heard at all."""
    return math.sqrt(max(d_max**2 - dz**2, 0.0))


def usbl_noise(slant: FloatArray, azimuth: FloatArray, dz: float | FloatArray, k: UsblConstants) -> FloatArray:
    """Measurement covariance of ``[slant range, azimuth]`` implied by eq. 9, ``(..., 2, 2)``.

    The array-frame position error has independent axis sigmas from eq. 9
    (constant and random parts added in variance, since the filter sees a
    single fix as one draw of both). Range error is the projection on the
    line of sight, azimuth error the horizontal cross-line-of-sight part
    divided by the horizontal range.
    """
    slant = np.asarray(slant, dtype=np.float64)
    horiz = horizontal_range(slant, dz)
    ca = horiz * np.cos(azimuth) / slant  # cosine to the array x axis (bow)
    cb = horiz * np.sin(azimuth) / slant  # cosine to the array y axis (starboard)
    cg = dz / slant
    scale = 1.0 + k.random_to_constant**2
    vx = scale * usbl_axis_sigma(slant, ca, k) ** 2
    vy = scale * usbl_axis_sigma(slant, cb, k) ** 2
    vz = scale * usbl_axis_sigma(slant, np.asarray(cg), k) ** 2
    # line-of-sight unit vector and horizontal perpendicular, array frame
    los = np.stack([ca, cb, np.broadcast_to(cg, ca.shape)], axis=-1)
    perp = np.stack([-np.sin(azimuth), np.cos(azimuth), np.zeros_like(ca)], axis=-1)
    var = np.stack([vx, vy, vz], axis=-1)
    r = np.zeros((*slant.shape, 2, 2))
    r[..., 0, 0] = np.sum(var * los**2, axis=-1)
    r[..., 1, 1] = np.sum(var * perp**2, axis=-1) / horiz**2
    r[..., 0, 1] = r[..., 1, 0] = np.sum(var * los * perp, axis=-1) / horiz
    return r


def usbl_range_h(s: FloatArray, beacon_xy: FloatArray, dz: float | FloatArray) -> FloatArray:
    """Predicted ``[slant range]`` alone, shape ``(..., 1)``: for beacons near the zenith or nadir."""
    return usbl_h(s, beacon_xy, dz)[..., :1]


def bearing_usable(slant: FloatArray | float, dz: FloatArray | float,
                   max_elevation_rad: float) -> npt.NDArray[np.bool_]:
    """Whether a fix's azimuth is worth fusing.

    Near the vertical the bearing swings through half a turn within a few
    metres of horizontal offset: it is not the near-linear measurement a
    Gaussian filter can take (a pass straight over a beacon made the filter
    overconfident by three orders of magnitude), and a real array resolves it
    worst there. Such fixes are fused as ranges only.
    """
    horiz = horizontal_range(slant, dz)
    return np.asarray(np.arctan2(np.abs(dz), horiz) <= max_elevation_rad, dtype=np.bool_)


def largest_position_variance(p_xy: FloatArray) -> FloatArray:
    """Largest eigenvalue of position covariances ``(..., 2, 2)``, in closed form."""
    a, b, c = p_xy[..., 0, 0], p_xy[..., 0, 1], p_xy[..., 1, 1]
    half = 0.5 * (a - c)
    return np.asarray(0.5 * (a + c) + np.sqrt(half * half + b * b))


def polar_usable(measured_horizontal: FloatArray | float, predicted_horizontal: FloatArray | float,
                 p_xy: FloatArray, min_sigmas: float) -> npt.NDArray[np.bool_]:
    """Whether a fix may be fused as ``[slant, azimuth]``: the beacon is far outside the position spread.

    The azimuth (and the slant range) is near-linear in position only while
    the position spread is small against the horizontal range. When the
    beacon lies inside the spread, the sigma points straddle it: their
    azimuths fan out over half a turn, the unscented mean and covariance
    (with this filter's large negative central weight) stop meaning anything
    (``S`` could lose positive definiteness: a negative Mahalanobis distance,
    which no gate rejects), and the cross-covariance loaded the bearing
    innovation onto the heading and compass bias: a first fix from 50 m of
    dead-reckoning error at 50 m range turned the heading 22 deg with a
    reported sigma of 1 deg. Fused as a range alone, the same fix collapsed
    the position across the line of sight just as wrongly. Both the
    estimate's and the measurement's horizontal range must clear
    ``min_sigmas`` times the largest position sigma: the sigma points sit
    about the estimate, the posterior on the measured range.
    """
    spread = min_sigmas * np.sqrt(largest_position_variance(p_xy))
    nearest = np.minimum(measured_horizontal, predicted_horizontal)
    return np.asarray(nearest > spread, dtype=np.bool_)


def usbl_offset_h(s: FloatArray, beacon_xy: FloatArray, theta_ref: FloatArray | float,
                  offset_ref: FloatArray) -> FloatArray:
    """Predicted horizontal offset of the beacon in the body frame, ``[forward, starboard]``, ``(..., 2)``.

    The form a fix takes when ``polar_usable`` says the polar one is not. The
    offset ``R(theta)^T (beacon - p)`` is linear in position; its heading term
    is linearised about ``theta_ref`` (the prior estimate) with the lever arm
    of the measured offset ``offset_ref``, not of the estimate: from tens of
    metres of position error the estimate's lever arm is anything from a few
    metres to twice the range, and with it the filter's coupling of position
    to heading (overconfident in position when the estimate lies near the
    beacon). What is left out is second order: the measurement's metre of
    error times a heading error of a few hundredths of a radian, and the
    rotation's curvature over that heading error. Linear in the state, so one
    update is exact (no progressive correction).
    """
    dx = beacon_xy[..., 0] - s[..., X]
    dy = beacon_xy[..., 1] - s[..., Y]
    c, sn = np.cos(theta_ref), np.sin(theta_ref)
    turn = wrap_angle(s[..., THETA] - theta_ref)
    out = np.empty((*s.shape[:-1], 2))
    # d/dtheta of R(theta)^T d is [starboard, -forward] of d
    out[..., 0] = c * dx + sn * dy + offset_ref[..., 1] * turn
    out[..., 1] = c * dy - sn * dx - offset_ref[..., 0] * turn
    return out


def usbl_offset(slant: FloatArray | float, azimuth: FloatArray | float, dz: FloatArray | float,
                r_polar: FloatArray) -> tuple[FloatArray, FloatArray]:
    """A ``[slant, azimuth]`` fix as the body-frame offset of ``usbl_offset_h`` and its covariance.

    The covariance is eq. 9's polar one mapped through the conversion's
    Jacobian at the fix: its errors (metres, against tens of metres of
    range) are small enough for the linear map to be exact in practice.
    Returns ``(z (..., 2), R (..., 2, 2))``.
    """
    slant = np.asarray(slant, dtype=np.float64)
    azimuth = np.asarray(azimuth, dtype=np.float64)
    horiz = horizontal_range(slant, dz)
    c, sn = np.cos(azimuth), np.sin(azimuth)
    z = np.stack([horiz * c, horiz * sn], axis=-1)
    jac = np.empty((*horiz.shape, 2, 2))
    stretch = slant / horiz  # d horizontal / d slant
    jac[..., 0, 0] = stretch * c
    jac[..., 0, 1] = -horiz * sn
    jac[..., 1, 0] = stretch * sn
    jac[..., 1, 1] = horiz * c
    r = jac @ r_polar @ np.swapaxes(jac, -1, -2)
    return z, np.asarray(0.5 * (r + np.swapaxes(r, -1, -2)))


MAX_UPDATE_SPLITS = 8


def pass_inflation(k: FloatArray | float, random_to_constant: float) -> FloatArray:
    """Factor on eq. 9's R for the k-th fix (k >= 1) of one pass by a beacon.

    The fixes of a pass share the beacon's constant error (sound speed,
    clock, array calibration). With constant and random variances
    ``a = 1 / (1 + rho^2)`` and ``b = rho^2 / (1 + rho^2)`` of R, the mean of k
    fixes has variance ``V_k = a + b / k``; fusing the k-th with
    ``R_k = k (k - 1) V_k V_{k-1} / b`` makes the information of the first k
    fixes exactly ``1 / V_k``: it saturates at ``1 / a``, as a shared error
    allows (a pass cannot average the constant error away). For rho = 1,
    ``R_k = k (k + 1) / 2``. Exact for a fixed geometry; along a pass the
    geometry turns, so it errs on the cautious side.
    """
    if not random_to_constant > 0.0:
        # no random part: a pass would hold one fix's information, and R_k be infinite
        raise ValueError(f"random_to_constant must be positive, got {random_to_constant}")
    rho2 = random_to_constant**2
    a, b = 1.0 / (1.0 + rho2), rho2 / (1.0 + rho2)
    k = np.maximum(np.asarray(k, dtype=np.float64), 1.0)
    previous = np.maximum(k - 1.0, 1.0)
    later = k * (k - 1.0) * (a + b / k) * (a + b / previous) / b
    return np.asarray(np.where(k <= 1.0, 1.0, later))


def update_splits(spread: FloatArray, noise: FloatArray) -> FloatArray:
    """How many progressive steps a measurement update takes (broadcasting).

    When the state's spread in measurement space (``S - R``) dwarfs the noise,
    one unscented update is a long jump through a non-linear function (the
    first fix of a pass, from tens of metres of dead-reckoning error, left two
    to three times eq. 9's error). Applying the same measurement ``n`` times
    with ``n R`` gives the same answer for a linear model and re-draws the
    sigma points between steps for a non-linear one (progressive correction).
    ``n = ceil(log2(tr(spread R^-1) / dim))``, from 1 to ``MAX_UPDATE_SPLITS``.
    """
    dim = noise.shape[-1]
    ratio = np.trace(spread @ np.linalg.inv(noise), axis1=-2, axis2=-1) / dim
    return np.asarray(np.clip(np.ceil(np.log2(np.maximum(ratio, 1.0))), 1, MAX_UPDATE_SPLITS))


def residual_state(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a - b`` with the heading wrapped (filterpy ``residual_x``)."""
    y = np.subtract(a, b)
    y[..., THETA] = wrap_angle(y[..., THETA])
    return y


def mean_state(sigmas: FloatArray, weights: FloatArray) -> FloatArray:
    """Weighted mean of sigma points ``(..., n_sigma, 4)``; heading by circular mean."""
    x = weights @ sigmas
    theta = sigmas[..., THETA]
    x[..., THETA] = np.arctan2(np.sin(theta) @ weights, np.cos(theta) @ weights)
    return np.asarray(x)


def angle_aware_residual(angle_index: tuple[int, ...]):  # type: ignore[no-untyped-def]
    """Residual ``a - b`` of measurement vectors with the given components wrapped."""

    def residual(a: FloatArray, b: FloatArray) -> FloatArray:
        y = np.subtract(a, b)
        for i in angle_index:
            y[..., i] = wrap_angle(y[..., i])
        return y

    return residual


def angle_aware_mean(angle_index: tuple[int, ...]):  # type: ignore[no-untyped-def]
    """Weighted mean of measurement sigma points with circular means for angles."""

    def mean(sigmas: FloatArray, weights: FloatArray) -> FloatArray:
        z = weights @ sigmas
        for i in angle_index:
            z[..., i] = np.arctan2(np.sin(sigmas[..., i]) @ weights, np.cos(sigmas[..., i]) @ weights)
        return np.asarray(z)

    return mean


# The measurement residuals and means of the filters: compass [heading], USBL
# [slant, azimuth], USBL range alone [slant], USBL body-frame offset [forward, starboard].
COMPASS_RESIDUAL = angle_aware_residual((0,))
COMPASS_MEAN = angle_aware_mean((0,))
USBL_RESIDUAL = angle_aware_residual((1,))
USBL_MEAN = angle_aware_mean((1,))
RANGE_MEAN = angle_aware_mean(())
OFFSET_MEAN = angle_aware_mean(())
