"""The online navigation filter: filterpy's UKF behind a small typed API.

filterpy owns the unscented maths; this wrapper owns what a vehicle needs
around it: the models of ``gateway.nav.models`` injected as functions,
input-dependent process noise, Mahalanobis gating of every update with the
rejection counted, and a covariance kept symmetric.

It also owns the few surgical operations on the estimate that recovery needs
(``reset_heading``, ``inflate_position``, ``limit_heading_variance``) and
extra input variance for inputs that were not measured (a gap in the gyro or
the DVL). When to use them is ``gateway.nav.fusion``'s decision, explained
there; none of them runs on the paths the batched Monte Carlo filter mirrors.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gateway.nav import models
from gateway.nav.models import STATE_DIM, FloatArray, UsblConstants
from protocols.settings import Limits, Reader, SettingsError


@dataclass(frozen=True, slots=True)
class FilterParams:
    """Noise the filter assumes, per filter step of ``step_s`` seconds."""

    step_s: float = 1.0
    sigma_d: float = 0.05  # m per step: DVL noise integrated over a step
    sigma_omega: float = math.radians(0.05)  # rad per step: gyro angle random walk
    sigma_compass: float = math.radians(1.0)  # rad, white part of a compass reading
    sigma_compass_bias: float = math.radians(1.5)  # rad, stationary sigma of the bias
    sigma_scale: float = 0.003  # prior sigma of the along-track scale error k
    compass_bias_tau_s: float = 1800.0  # s, correlation time of the bias
    usbl: UsblConstants = field(default_factory=UsblConstants)
    gate_probability: float = 0.999  # chi-square gate of every update
    max_bearing_elevation_rad: float = math.radians(60.0)  # steeper fixes are fused as ranges only
    # beacons nearer than this many position sigmas are fused as body-frame offsets (models.polar_usable)
    polar_min_sigmas: float = 3.0
    alpha: float = 0.3
    beta: float = 2.0
    kappa: float = 0.0
    # Recovery and integrity (gateway.nav.fusion's module docstring gives the reasons).
    # A run of this many compass updates (one per filter step: 15 s at 1 s steps) with a
    # large innovation (rejected, or beyond 99 % of the innovation's spread) re-initialises
    # the heading from the compass.
    heading_reset_after: int = 15
    heading_reset_sigma_rad: float = math.radians(30.0)  # heading sigma right after a reset
    # A reset or an IMU gap is converged again once the heading sigma is under this (or twice
    # what the compass alone gives, if larger) and converged_after compass updates in a row
    # have been accepted; after a position reset, converged_after fixes in a row.
    heading_converged_sigma_rad: float = math.radians(5.0)
    converged_after: int = 5
    imu_gap_s: float = 0.5  # the last gyro rate is held this long (5 samples at 10 Hz), not longer
    max_yaw_rate_rad_s: float = 0.2  # the vehicle's fastest turn: bounds the heading change of a gap
    dvl_gap_s: float = 1.0  # a held DVL velocity older than this grows an along-track error
    held_speed_sigma_mps: float = 0.1  # sigma of the speed change a held DVL velocity misses
    # This many rejected fixes in a row, over at least position_reset_min_span_s, whose implied
    # positions agree with each other within their own noise, inflate the position covariance.
    position_reset_after: int = 15
    position_reset_min_span_s: float = 20.0
    nis_window: int = 30  # accepted updates whose mean NIS is checked against its chi-square band

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "filter parameters", where: str = "",
                  error: type[SettingsError] = SettingsError) -> FilterParams:
        """Read and check the parameters (``plan.json``'s ``filter_params``, a replay's overrides)."""
        return Reader(data, source, where, error).dataclass(cls, FILTER_LIMITS)

    def decay(self, dt: float) -> float:
        """Gauss-Markov decay of the compass bias over ``dt`` seconds."""
        return math.exp(-dt / self.compass_bias_tau_s)

    @property
    def bias_decay(self) -> float:
        return self.decay(self.step_s)

    @property
    def bias_process_var(self) -> float:
        return self.sigma_compass_bias**2 * (1.0 - self.bias_decay**2)

    def initial_covariance(self, position_sigma_m: float, heading_sigma_rad: float) -> FloatArray:
        """What the AUV knows as it dives, over (x, y, theta, compass bias, scale): the gateway's,
        the planner's and the Monte Carlo's prior alike."""
        return np.diag([position_sigma_m**2, position_sigma_m**2, heading_sigma_rad**2,
                        self.sigma_compass_bias**2, self.sigma_scale**2])


_POSITIVE = (0.0, math.inf, True)
_NON_NEGATIVE = (0.0, math.inf, False)
FILTER_LIMITS: Limits = {
    "step_s": (0.01, 10.0, False), "sigma_d": _NON_NEGATIVE, "sigma_omega": _NON_NEGATIVE,
    "sigma_compass": _POSITIVE, "sigma_compass_bias": _NON_NEGATIVE, "sigma_scale": _NON_NEGATIVE,
    "compass_bias_tau_s": _POSITIVE, "gate_probability": (0.5, 1.0 - 1e-12, False),
    "max_bearing_elevation_rad": (0.0, math.pi / 2, False), "polar_min_sigmas": _NON_NEGATIVE,
    "alpha": (0.0, 1.0, True), "beta": _NON_NEGATIVE, "kappa": (-4.0, 10.0, False),
    # recovery and integrity (the bounds of the int fields are read as integers)
    "heading_reset_after": (2.0, 3600.0, False), "heading_reset_sigma_rad": (0.0, math.pi, True),
    "heading_converged_sigma_rad": (0.0, math.pi, True), "converged_after": (1.0, 1000.0, False),
    "imu_gap_s": (0.0, 60.0, True), "max_yaw_rate_rad_s": (0.0, 10.0, True),
    "dvl_gap_s": (0.0, 60.0, False), "held_speed_sigma_mps": (0.0, 10.0, False),
    "position_reset_after": (3.0, 10000.0, False), "position_reset_min_span_s": (0.0, 3600.0, False),
    "nis_window": (2.0, 10000.0, False),
    # UsblConstants
    "sound_speed": (1300.0, 1700.0, False), "rel_sound_speed_error": (0.0, 0.1, False),
    "timing_error_s": (0.0, 0.1, False), "rel_phase_error": (0.0, 0.5, False),
    "random_to_constant": (0.0, 10.0, True), "angle_floor_rad": (0.0, 0.2, False),
}


def nearest_positive_definite(a: FloatArray, floor: float = 1e-12) -> FloatArray:
    """Symmetrise and clip the eigenvalues to a small positive floor (broadcasting)."""
    w, v = np.linalg.eigh(0.5 * (a + np.swapaxes(a, -1, -2)))
    w = np.maximum(w, floor * np.maximum(w.max(axis=-1, keepdims=True), floor))
    return np.asarray(np.einsum("...ij,...j,...kj->...ik", v, w, v))


@dataclass(frozen=True, slots=True)
class NavState:
    time: float
    x: float
    y: float
    theta: float
    compass_bias: float
    scale: float
    covariance: FloatArray  # 5x5 over (x, y, theta, b, k)

    @property
    def horizontal_sigma(self) -> float:
        """Square root of the largest eigenvalue of the position covariance (m)."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.covariance[:2, :2])[-1], 0.0)))


@dataclass(frozen=True, slots=True)
class UpdateResult:
    accepted: bool
    mahalanobis2: float
    innovation: FloatArray




class NavFilter:
    def __init__(self, x0: FloatArray, p0: FloatArray, params: FilterParams, time: float = 0.0) -> None:
        # filterpy and scipy's stats and linalg take 0.75 s to import: the planner and the command line,
        # which read FilterParams from here, do not run the filter
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
        from scipy.linalg import cholesky
        from scipy.stats import chi2

        self._cholesky = cholesky
        self.params = params
        self.time = time
        self.cholesky_recoveries = 0
        points = MerweScaledSigmaPoints(
            STATE_DIM, alpha=params.alpha, beta=params.beta, kappa=params.kappa,
            sqrt_method=self._sqrt, subtract=models.residual_state,
        )
        self._ukf = UnscentedKalmanFilter(
            dim_x=STATE_DIM, dim_z=1, dt=params.step_s, hx=models.compass_h, fx=self._fx,
            points=points, x_mean_fn=models.mean_state, residual_x=models.residual_state,
        )
        self._ukf.x = np.asarray(x0, dtype=np.float64).copy()
        self._ukf.P = np.asarray(p0, dtype=np.float64).copy()
        self._gate = {dim: float(chi2.ppf(params.gate_probability, dim)) for dim in (1, 2)}

    def _sqrt(self, a: FloatArray) -> FloatArray:
        """Upper Cholesky factor (filterpy's convention), repairing a covariance that lost
        positive definiteness to round-off instead of letting the filter die."""
        try:
            return np.asarray(self._cholesky(a))
        except np.linalg.LinAlgError:
            self.cholesky_recoveries += 1
            return np.asarray(self._cholesky(nearest_positive_definite(a)))

    @staticmethod
    def _fx(s: FloatArray, dt: float, u: FloatArray, decay: float) -> FloatArray:
        return models.motion(s, u, decay)

    def process_noise(self, u: FloatArray, dt: float, input_scale: float = 1.0,
                      extra_input_var: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
        """Input noise over ``dt`` mapped through the motion Jacobian, plus the bias's drive.

        ``extra_input_var`` is added to the variances of ``[d, omega]`` as they are: the
        error of an input that was not measured (a held DVL velocity, a gyro gap), which
        does not scale with ``dt`` the way white sensor noise does.
        """
        p = self.params
        frac = dt / p.step_s
        decay = p.decay(dt)
        _, g = models.motion_jacobians(self._ukf.x, u, decay)
        q_u = np.diag([(p.sigma_d * input_scale) ** 2 * frac + extra_input_var[0],
                       p.sigma_omega**2 * frac + extra_input_var[1]])
        q = g @ q_u @ g.T
        q[models.BIAS, models.BIAS] += p.sigma_compass_bias**2 * (1.0 - decay**2)
        return q

    def predict(self, u: FloatArray, time: float, input_scale: float = 1.0,
                extra_input_var: tuple[float, float] = (0.0, 0.0)) -> None:
        """Propagate to ``time`` with input ``u = [d, omega]`` run since the last step.

        ``input_scale`` inflates the DVL noise; ``extra_input_var`` adds the variance of
        inputs that were not measured (``process_noise``).
        """
        u = np.asarray(u, dtype=np.float64)
        dt = time - self.time
        if dt <= 0.0:
            return
        self._ukf.Q = self.process_noise(u, dt, input_scale, extra_input_var)
        self._ukf.predict(dt=dt, u=u, decay=self.params.decay(dt))
        self._symmetrise()
        self.time = time

    @property
    def heading_variance(self) -> float:
        return float(self._ukf.P[models.THETA, models.THETA])

    def reset_heading(self, theta: float, variance: float) -> None:
        """Re-initialise the heading: its mean, a variance, and no correlation with the rest.

        The old cross-covariances described a heading the filter no longer holds; kept,
        they would let the next compass update move position, bias and scale by a
        correlation that was never real.
        """
        ukf = self._ukf
        ukf.x[models.THETA] = float(models.wrap_angle(theta))
        ukf.P[models.THETA, :] = 0.0
        ukf.P[:, models.THETA] = 0.0
        ukf.P[models.THETA, models.THETA] = variance

    def inflate_position(self, variance: float) -> None:
        """Add ``variance`` to both position axes (the estimate's mean is kept).

        Adding to the diagonal keeps the covariance positive definite and its
        correlations meaningful: it says the position is that much less certain.
        """
        self._ukf.P[models.X, models.X] += variance
        self._ukf.P[models.Y, models.Y] += variance

    def limit_heading_variance(self, cap: float) -> None:
        """Scale the heading's row and column so its variance is at most ``cap``.

        Past a few tens of degrees the unscented transform of the motion stops
        meaning anything (``gateway.nav.fusion`` on gaps). ``D P D`` with a
        diagonal ``D`` keeps the covariance positive definite and the
        correlations of the heading with the rest unchanged.
        """
        p = self._ukf.P
        var = p[models.THETA, models.THETA]
        if var > cap:
            f = math.sqrt(cap / var)
            p[models.THETA, :] *= f
            p[:, models.THETA] *= f

    def update_compass(self, heading: float) -> UpdateResult:
        r = np.array([[self.params.sigma_compass**2]])
        # linear in the state: one step is exact, no progressive correction needed
        return self._update(np.array([heading]), r, models.compass_h, models.COMPASS_RESIDUAL, models.COMPASS_MEAN, {},
                            progressive=False)

    def update_usbl(self, slant: float, azimuth: float, beacon_xy: FloatArray, dz: float,
                    noise_scale: float = 1.0) -> UpdateResult:
        """A USBL fix; ``noise_scale`` inflates R (see ``Fusion`` on correlated errors).

        Fused as ``[slant, azimuth]``; as the slant alone when steep
        (``models.bearing_usable``); as the beacon's body-frame offset when the
        beacon lies inside the position spread (``models.polar_usable``).
        """
        r = noise_scale * models.usbl_noise(np.asarray(slant), np.asarray(azimuth), dz, self.params.usbl)
        beacon = np.asarray(beacon_xy, dtype=np.float64)
        args = {"beacon_xy": beacon, "dz": dz}
        if not models.bearing_usable(slant, dz, self.params.max_bearing_elevation_rad):
            return self._update(np.array([slant]), r[:1, :1], models.usbl_range_h, np.subtract, models.RANGE_MEAN,
                                args)
        x = self._ukf.x
        predicted = math.hypot(beacon[0] - x[models.X], beacon[1] - x[models.Y])
        if models.polar_usable(models.horizontal_range(slant, dz), predicted, self._ukf.P[:2, :2],
                               self.params.polar_min_sigmas):
            return self._update(np.array([slant, azimuth]), r, models.usbl_h, models.USBL_RESIDUAL,
                                models.USBL_MEAN, args)
        z, r_offset = models.usbl_offset(slant, azimuth, dz, r)
        offset_args = {"beacon_xy": beacon, "theta_ref": float(x[models.THETA]), "offset_ref": z}
        return self._update(z, r_offset, models.usbl_offset_h, np.subtract, models.OFFSET_MEAN, offset_args,
                            progressive=False)

    def _update(  # type: ignore[no-untyped-def]
        self, z: FloatArray, r: FloatArray, hx, residual, mean, hx_args: dict[str, object],
        progressive: bool = True,
    ) -> UpdateResult:
        ukf = self._ukf
        # filterpy's update reuses the sigma points of the last predict; redraw
        # them from the current estimate so sequential updates stay correct.
        ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)
        sigmas_h = hx(ukf.sigmas_f, **hx_args)
        z_pred = mean(sigmas_h, ukf.Wm)
        dz_sig = residual(sigmas_h, z_pred)
        s = np.einsum("i,ij,ik->jk", ukf.Wc, dz_sig, dz_sig) + r
        innovation = residual(z, z_pred)
        d2 = float(innovation @ np.linalg.solve(s, innovation))
        if not d2 <= self._gate[len(z)]:
            return UpdateResult(False, d2, innovation)
        ukf.residual_z, ukf.z_mean = residual, mean
        splits = int(models.update_splits(s - r, r)) if progressive else 1
        for step in range(splits):
            if step:
                ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)
            ukf.update(z, R=r * splits, hx=hx, **hx_args)
            ukf.x[models.THETA] = float(models.wrap_angle(ukf.x[models.THETA]))
            self._symmetrise()
        return UpdateResult(True, d2, innovation)

    def _symmetrise(self) -> None:
        p = self._ukf.P
        self._ukf.P = 0.5 * (p + p.T)

    def snapshot(self) -> tuple[float, FloatArray, FloatArray]:
        return self.time, self._ukf.x.copy(), self._ukf.P.copy()

    def restore(self, snap: tuple[float, FloatArray, FloatArray]) -> None:
        self.time = snap[0]
        self._ukf.x = snap[1].copy()
        self._ukf.P = snap[2].copy()

    def state(self) -> NavState:
        x = self._ukf.x
        return NavState(self.time, float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]),
                        self._ukf.P.copy())
