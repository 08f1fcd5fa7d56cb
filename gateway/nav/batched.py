"""The online filter's UKF vectorised across Monte Carlo runs.

The same maths as ``gateway.nav.filter.NavFilter`` (filterpy's
``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints`` and our models),
step for step, written over a leading run axis with no Python loop over
runs: the evaluation runs hundreds of missions with the filter in the loop.
Measurement availability and gating are per run (boolean masks).
``tests/unit/test_batched_filter.py`` holds it equal to filterpy to 1e-9.
"""

from __future__ import annotations

import numpy as np

from gateway.nav import models
from gateway.nav.filter import FilterParams, nearest_positive_definite
from gateway.nav.models import STATE_DIM, THETA, FloatArray

BoolArray = np.ndarray


class BatchedNavFilter:
    def __init__(self, x0: FloatArray, p0: FloatArray, params: FilterParams) -> None:
        self.params = params
        self.x = np.array(x0, dtype=np.float64)  # (R, 4)
        self.p = np.array(p0, dtype=np.float64)  # (R, 4, 4)
        n = STATE_DIM
        lam = params.alpha**2 * (n + params.kappa) - n
        self._scale = lam + n
        self.wm = np.full(2 * n + 1, 0.5 / (n + lam))
        self.wc = self.wm.copy()
        self.wm[0] = lam / (n + lam)
        self.wc[0] = lam / (n + lam) + (1.0 - params.alpha**2 + params.beta)
        from scipy.stats import chi2

        self._gate = {d: float(chi2.ppf(params.gate_probability, d)) for d in (1, 2)}
        self.cholesky_recoveries = 0

    @property
    def runs(self) -> int:
        return int(self.x.shape[0])

    def sigma_points(self, x: FloatArray, p: FloatArray) -> FloatArray:
        """Merwe scaled sigma points, (R, 2n+1, n), as filterpy builds them."""
        lower = self._cholesky(self._scale * p)
        offsets = np.swapaxes(lower, -1, -2)  # rows of the upper factor = scipy's U[k]
        n = STATE_DIM
        sig = np.empty(x.shape[:-1] + (2 * n + 1, n))
        sig[..., 0, :] = x
        plus = x[..., None, :] + offsets
        minus = x[..., None, :] - offsets
        plus[..., THETA] = models.wrap_angle(plus[..., THETA])
        minus[..., THETA] = models.wrap_angle(minus[..., THETA])
        sig[..., 1:n + 1, :] = plus
        sig[..., n + 1:, :] = minus
        return sig

    def _cholesky(self, a: FloatArray) -> FloatArray:
        try:
            return np.linalg.cholesky(a)
        except np.linalg.LinAlgError:
            self.cholesky_recoveries += 1
            return np.linalg.cholesky(nearest_positive_definite(a))

    def _transform(self, sigmas: FloatArray, mean_fn, residual_fn, noise: FloatArray):  # type: ignore[no-untyped-def]
        mean = mean_fn(sigmas, self.wm)
        y = residual_fn(sigmas, mean[..., None, :])
        cov = np.einsum("k,...ki,...kj->...ij", self.wc, y, y) + noise
        return mean, cov, y

    def process_noise(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> FloatArray:
        p = self.params
        frac = dt / p.step_s
        decay = p.decay(dt)
        _, g = models.motion_jacobians(self.x, u, decay)
        var_d = (p.sigma_d * np.asarray(input_scale)) ** 2 * frac
        var_w = p.sigma_omega**2 * frac
        q = (g[..., :, 0, None] * g[..., None, :, 0]) * np.asarray(var_d)[..., None, None]
        q = q + (g[..., :, 1, None] * g[..., None, :, 1]) * var_w
        q[..., models.BIAS, models.BIAS] += p.sigma_compass_bias**2 * (1.0 - decay**2)
        return q

    def predict(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> None:
        if dt <= 0.0:
            return
        q = self.process_noise(u, dt, input_scale)
        decay = self.params.decay(dt)
        sig = self.sigma_points(self.x, self.p)
        sig_f = models.motion(sig, u[..., None, :], decay)
        x, p, _ = self._transform(sig_f, models.mean_state, models.residual_state, q)
        self.x = x
        self.p = 0.5 * (p + np.swapaxes(p, -1, -2))

    def _update(self, z: FloatArray, r: FloatArray, hx, residual, mean, mask: BoolArray):  # type: ignore[no-untyped-def]
        sig = self.sigma_points(self.x, self.p)
        sig_h = hx(sig)
        zp, s, dz = self._transform(sig_h, mean, residual, r)
        innovation = residual(z, zp)
        s_inv = np.linalg.inv(s)
        d2 = np.einsum("...i,...ij,...j->...", innovation, s_inv, innovation)
        accepted = mask & (d2 <= self._gate[z.shape[-1]])
        dx = models.residual_state(sig, self.x[..., None, :])
        pxz = np.einsum("k,...ki,...kj->...ij", self.wc, dx, dz)
        k = pxz @ s_inv
        x_new = self.x + np.einsum("...ij,...j->...i", k, innovation)
        x_new[..., THETA] = models.wrap_angle(x_new[..., THETA])
        p_new = self.p - k @ s @ np.swapaxes(k, -1, -2)
        p_new = 0.5 * (p_new + np.swapaxes(p_new, -1, -2))
        self.x = np.where(accepted[..., None], x_new, self.x)
        self.p = np.where(accepted[..., None, None], p_new, self.p)
        return accepted, d2

    def update_compass(self, heading: FloatArray, mask: BoolArray | None = None) -> tuple[BoolArray, FloatArray]:
        z = np.asarray(heading, dtype=np.float64)[..., None]
        mask = np.ones(self.runs, bool) if mask is None else mask
        r = np.broadcast_to(np.array([[self.params.sigma_compass**2]]), (self.runs, 1, 1))
        return self._update(z, r, models.compass_h, models.angle_aware_residual((0,)),
                            models.angle_aware_mean((0,)), mask)

    def update_usbl(self, slant: FloatArray, azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                    mask: BoolArray) -> tuple[BoolArray, FloatArray]:
        z = np.stack([slant, azimuth], axis=-1)
        r = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), dz, self.params.usbl)
        bxy = np.asarray(beacon_xy, dtype=np.float64)[..., None, :]
        dzb = np.asarray(dz, dtype=np.float64)

        def hx(sig: FloatArray) -> FloatArray:
            return models.usbl_h(sig, bxy, dzb[..., None] if dzb.ndim else dzb)

        return self._update(z, r, hx, models.angle_aware_residual((1,)), models.angle_aware_mean((1,)), mask)
