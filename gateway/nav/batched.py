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
        self.x = np.array(x0, dtype=np.float64)  # (R, 5)
        self.p = np.array(p0, dtype=np.float64)  # (R, 5, 5)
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
        offsets = self._upper_cholesky(self._scale * p)  # row k is filterpy's U[k]
        n = STATE_DIM
        sig = np.empty((*x.shape[:-1], 2 * n + 1, n))
        sig[..., 0, :] = x
        plus = x[..., None, :] + offsets
        minus = x[..., None, :] - offsets
        plus[..., THETA] = models.wrap_angle(plus[..., THETA])
        minus[..., THETA] = models.wrap_angle(minus[..., THETA])
        sig[..., 1:n + 1, :] = plus
        sig[..., n + 1:, :] = minus
        return sig

    def _upper_cholesky(self, a: FloatArray) -> FloatArray:
        """Upper Cholesky factors (scipy's convention) of small covariances, column by column.

        LAPACK's batched call costs more in dispatch than in arithmetic at this
        size; the same recurrence on whole-batch vectors gives the same factor to
        round-off. A matrix that is not positive definite is repaired (and
        counted) instead.
        """
        n = a.shape[-1]
        lower: list[list[FloatArray]] = [[] for _ in range(n)]  # lower[i][k]: column k of row i
        ok = np.ones(a.shape[:-2], bool)
        with np.errstate(invalid="ignore", divide="ignore"):
            for j in range(n):
                diag = a[..., j, j].copy()
                for k in range(j):
                    diag -= lower[j][k] * lower[j][k]
                ok &= diag > 0.0
                root = np.sqrt(diag)
                lower[j].append(root)
                for i in range(j + 1, n):
                    off = a[..., i, j].copy()
                    for k in range(j):
                        off -= lower[i][k] * lower[j][k]
                    lower[i].append(off / root)
        if not np.all(ok):
            self.cholesky_recoveries += 1
            return np.swapaxes(np.linalg.cholesky(nearest_positive_definite(a)), -1, -2)
        u = np.zeros(a.shape)
        for i in range(n):
            for k in range(i + 1):
                u[..., k, i] = lower[i][k]
        return u

    def _transform(self, sigmas: FloatArray, mean_fn, residual_fn, noise: FloatArray):  # type: ignore[no-untyped-def]
        mean = mean_fn(sigmas, self.wm)
        y = residual_fn(sigmas, mean[..., None, :])
        cov = np.swapaxes(y, -1, -2) @ (self.wc[:, None] * y) + noise
        return mean, cov, y

    def process_noise(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> FloatArray:
        """``G Q_u G^T`` plus the bias drive, as ``NavFilter.process_noise``, written out."""
        p = self.params
        frac = dt / p.step_s
        decay = p.decay(dt)
        theta = self.x[..., THETA] + u[..., 1]
        c, s = np.cos(theta), np.sin(theta)
        m = 1.0 + self.x[..., models.SCALE]
        d = u[..., 0] * m
        var_d = (p.sigma_d * np.asarray(input_scale) * m) ** 2 * frac
        var_w = p.sigma_omega**2 * frac
        dw = var_w * d
        q = np.zeros((*self.x.shape[:-1], STATE_DIM, STATE_DIM))
        q[..., 0, 0] = var_d * c * c + dw * d * s * s
        q[..., 1, 1] = var_d * s * s + dw * d * c * c
        q[..., 0, 1] = q[..., 1, 0] = (var_d - dw * d) * c * s
        q[..., 0, 2] = q[..., 2, 0] = -dw * s
        q[..., 1, 2] = q[..., 2, 1] = dw * c
        q[..., 2, 2] = var_w
        q[..., models.BIAS, models.BIAS] = p.sigma_compass_bias**2 * (1.0 - decay**2)
        return q

    def predict(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> None:
        if dt <= 0.0:
            return
        q = self.process_noise(u, dt, input_scale)
        decay = self.params.decay(dt)
        sig = self.sigma_points(self.x, self.p)
        # models.motion and models.mean_state fused: the turned headings' sines and
        # cosines serve both the step and the circular mean (wrapping changes neither).
        theta = sig[..., THETA] + u[..., 1, None]
        cos, sin = np.cos(theta), np.sin(theta)
        d = u[..., 0, None] * (1.0 + sig[..., models.SCALE])
        sig_f = np.empty_like(sig)
        sig_f[..., models.X] = sig[..., models.X] + d * cos
        sig_f[..., models.Y] = sig[..., models.Y] + d * sin
        sig_f[..., THETA] = models.wrap_angle(theta)
        sig_f[..., models.BIAS] = sig[..., models.BIAS] * decay
        sig_f[..., models.SCALE] = sig[..., models.SCALE]
        x = np.asarray(self.wm @ sig_f)
        x[..., THETA] = np.arctan2(sin @ self.wm, cos @ self.wm)
        y = models.residual_state(sig_f, x[..., None, :])
        p = np.swapaxes(y, -1, -2) @ (self.wc[:, None] * y) + q
        self.x = x
        self.p = 0.5 * (p + np.swapaxes(p, -1, -2))

    def _update(self, z: FloatArray, r: FloatArray, hx, residual, mean, mask: BoolArray):  # type: ignore[no-untyped-def]
        sig = self.sigma_points(self.x, self.p)
        zp, s, _ = self._transform(hx(sig), mean, residual, r)
        innovation = residual(z, zp)
        d2 = np.sum((np.linalg.inv(s) @ innovation[..., None])[..., 0] * innovation, axis=-1)
        accepted = mask & (d2 <= self._gate[z.shape[-1]])
        splits = np.where(accepted, models.update_splits(s - r, r), 0)
        for step in range(int(splits.max(initial=0))):
            active = splits > step
            if step:
                sig = self.sigma_points(self.x, self.p)
            r_step = r * np.maximum(splits, 1)[..., None, None]
            zp, s, dz = self._transform(hx(sig), mean, residual, r_step)
            innovation = residual(z, zp)
            s_inv = np.linalg.inv(s)
            dx = models.residual_state(sig, self.x[..., None, :])
            pxz = np.swapaxes(dx, -1, -2) @ (self.wc[:, None] * dz)
            k = pxz @ s_inv
            x_new = self.x + (k @ innovation[..., None])[..., 0]
            x_new[..., THETA] = models.wrap_angle(x_new[..., THETA])
            p_new = self.p - k @ s @ np.swapaxes(k, -1, -2)
            p_new = 0.5 * (p_new + np.swapaxes(p_new, -1, -2))
            self.x = np.where(active[..., None], x_new, self.x)
            self.p = np.where(active[..., None, None], p_new, self.p)
        return accepted, d2

    def update_compass(self, heading: FloatArray, mask: BoolArray | None = None) -> tuple[BoolArray, FloatArray]:
        """The compass update in closed form.

        The compass is linear in the state (``theta + b``) and the sigma points are
        symmetric about the mean, so the unscented update equals the Kalman update
        exactly (to round-off; the equality test holds it to 1e-9), at a third of
        the cost: no factorisation, no sigma points.
        """
        mask = np.ones(self.runs, bool) if mask is None else mask
        p = self.p
        ph = p[..., :, models.THETA] + p[..., :, models.BIAS]  # P h^T, h = [0, 0, 1, 1, 0]
        s = ph[..., models.THETA] + ph[..., models.BIAS] + self.params.sigma_compass**2
        innovation = models.wrap_angle(np.asarray(heading) - self.x[..., models.THETA] - self.x[..., models.BIAS])
        d2 = innovation * innovation / s
        accepted = mask & (d2 <= self._gate[1])
        k = ph / s[..., None]
        x_new = self.x + k * innovation[..., None]
        x_new[..., THETA] = models.wrap_angle(x_new[..., THETA])
        p_new = p - k[..., :, None] * ph[..., None, :]
        p_new = 0.5 * (p_new + np.swapaxes(p_new, -1, -2))
        self.x = np.where(accepted[..., None], x_new, self.x)
        self.p = np.where(accepted[..., None, None], p_new, self.p)
        return accepted, d2

    def update_usbl(self, slant: FloatArray, azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                    mask: BoolArray, noise_scale: FloatArray | float = 1.0) -> tuple[BoolArray, FloatArray]:
        z = np.stack([slant, azimuth], axis=-1)
        r = models.usbl_noise(np.asarray(slant), np.asarray(azimuth), dz, self.params.usbl)
        r = r * np.asarray(noise_scale)[..., None, None]
        bxy = np.asarray(beacon_xy, dtype=np.float64)[..., None, :]
        dzb = np.asarray(dz, dtype=np.float64)
        dzs = dzb[..., None] if dzb.ndim else dzb
        bearing = models.bearing_usable(slant, dz, self.params.max_bearing_elevation_rad)

        def hx(sig: FloatArray) -> FloatArray:
            return models.usbl_h(sig, bxy, dzs)

        def hx_range(sig: FloatArray) -> FloatArray:
            return models.usbl_range_h(sig, bxy, dzs)

        accepted, d2 = self._update(z, r, hx, models.USBL_RESIDUAL, models.USBL_MEAN, mask & bearing)
        steep = mask & ~bearing
        if steep.any():
            acc_r, d2_r = self._update(z[..., :1], r[..., :1, :1], hx_range, np.subtract, models.RANGE_MEAN, steep)
            accepted = np.where(steep, acc_r, accepted)
            d2 = np.where(steep, d2_r, d2)
        return accepted, d2
