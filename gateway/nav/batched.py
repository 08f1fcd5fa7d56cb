"""The online filter's UKF vectorised across Monte Carlo runs.

The same maths as ``gateway.nav.filter.NavFilter`` (filterpy's
``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints`` and our models),
step for step, written over a run axis with no Python loop over runs: the
evaluation runs hundreds of missions with the filter in the loop.
Measurement availability and gating are per run (boolean masks).
``tests/unit/test_batched_filter.py`` holds it equal to filterpy to 1e-9.

Speed comes from the shapes, not from approximations. The state is stored
run-last (``(5, R)`` and ``(5, 5, R)``) so every matrix entry is a contiguous
run vector and the 5x5 algebra is written out entry by entry. The sigma
points of a lower Cholesky factor ``L`` are ``x +- L[:, k]``, and ``L`` is
triangular: only the first three columns move ``x``, ``y`` and heading, so the
heading takes seven distinct values (not eleven) and a USBL fix seven distinct
predictions. The motion maps the bias and scale linearly: their covariances
with each other follow from ``P`` in closed form (the symmetric points, with
weights summing to one, reproduce ``P`` exactly), and with the rest from the
differences of the paired points.

The same maths runs compiled (``batched_kernels``, one loop over runs; numpy
dispatch cost more than the arithmetic) unless ``compiled=False``: the numpy
form stays as the reference the kernels are held to, and as the path that
repairs a covariance that is not positive definite.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from gateway.nav import models
from gateway.nav.filter import FilterParams, nearest_positive_definite
from gateway.nav.models import BIAS, SCALE, STATE_DIM, THETA, FloatArray, X, Y

BoolArray = np.ndarray

# The distinct sigma points of a USBL fix, in this order: the mean, then
# x + L[:, k] and x - L[:, k] for the three columns that move x, y and heading.
_MOVING = 3
_DISTINCT = 1 + 2 * _MOVING


class BatchedNavFilter:
    def __init__(self, x0: FloatArray, p0: FloatArray, params: FilterParams, compiled: bool = True) -> None:
        self.params = params
        self.compiled = compiled
        self.x = x0
        self.p = p0
        n = STATE_DIM
        lam = params.alpha**2 * (n + params.kappa) - n
        self._scale = lam + n
        self._root_scale = float(np.sqrt(self._scale))
        self.wm = np.full(2 * n + 1, 0.5 / (n + lam))
        self.wc = self.wm.copy()
        self.wm[0] = lam / (n + lam)
        self.wc[0] = lam / (n + lam) + (1.0 - params.alpha**2 + params.beta)
        # sigma points 1 + k and n + 1 + k for k >= _MOVING have the mean's x, y and
        # heading, so the mean's prediction of a fix: their weights join its weight
        self._wm_fix = np.concatenate([[self.wm[0] + 2 * (n - _MOVING) * self.wm[1]], self.wm[1:_DISTINCT]])
        self._wc_fix = np.concatenate([[self.wc[0] + 2 * (n - _MOVING) * self.wc[1]], self.wc[1:_DISTINCT]])
        from scipy.stats import chi2

        self._gate = {d: float(chi2.ppf(params.gate_probability, d)) for d in (1, 2)}
        self.cholesky_recoveries = 0
        # kernel calls handed to the numpy form (a covariance without a factor met): a kernel
        # that broke a covariance would hide behind the numpy form's right answer but for this count
        self.kernel_refusals = 0
        self._lower = np.zeros((n, n, self.runs))  # the factor's buffer; its upper triangle stays zero
        self._usbl_constants = params.usbl.vector()

    @property
    def x(self) -> FloatArray:
        """Estimates, ``(R, 5)`` (a view of the run-last store; the filter never writes into it)."""
        return self._x.T

    @x.setter
    def x(self, value: FloatArray) -> None:
        self._x = np.ascontiguousarray(np.asarray(value, dtype=np.float64).T)

    @property
    def p(self) -> FloatArray:
        """Covariances, ``(R, 5, 5)`` (a view, as ``x``)."""
        return np.moveaxis(self._p, -1, 0)

    @p.setter
    def p(self, value: FloatArray) -> None:
        self._p = np.ascontiguousarray(np.moveaxis(np.asarray(value, dtype=np.float64), 0, -1))

    @property
    def runs(self) -> int:
        return int(self._x.shape[-1])

    def _cholesky(self, p: FloatArray) -> FloatArray:
        """Lower factor of ``(lambda + n) P``, ``(5, 5, R)``: column k is filterpy's ``U[k]``.

        LAPACK's batched call costs more in dispatch than in arithmetic at this
        size, and so does a loop over columns of sliced blocks: the recurrence
        is written out for n = 5 on run vectors, the same factor to round-off.
        A matrix that is not positive definite is repaired (and counted)
        instead. The result is a buffer reused by the next call.
        """
        low = self._lower
        sqrt, mul = np.sqrt, np.multiply
        with np.errstate(invalid="ignore", divide="ignore"):
            # a pivot that is not positive leaves a diagonal that is NaN or zero
            l00 = sqrt(p[0, 0], out=low[0, 0])
            r0 = 1.0 / l00
            l10 = mul(p[1, 0], r0, out=low[1, 0])
            l20 = mul(p[2, 0], r0, out=low[2, 0])
            l30 = mul(p[3, 0], r0, out=low[3, 0])
            l40 = mul(p[4, 0], r0, out=low[4, 0])
            l11 = sqrt(p[1, 1] - l10 * l10, out=low[1, 1])
            r1 = 1.0 / l11
            l21 = mul(p[2, 1] - l20 * l10, r1, out=low[2, 1])
            l31 = mul(p[3, 1] - l30 * l10, r1, out=low[3, 1])
            l41 = mul(p[4, 1] - l40 * l10, r1, out=low[4, 1])
            l22 = sqrt(p[2, 2] - l20 * l20 - l21 * l21, out=low[2, 2])
            r2 = 1.0 / l22
            l32 = mul(p[3, 2] - l30 * l20 - l31 * l21, r2, out=low[3, 2])
            l42 = mul(p[4, 2] - l40 * l20 - l41 * l21, r2, out=low[4, 2])
            l33 = sqrt(p[3, 3] - l30 * l30 - l31 * l31 - l32 * l32, out=low[3, 3])
            l43 = mul(p[4, 3] - l40 * l30 - l41 * l31 - l42 * l32, 1.0 / l33, out=low[4, 3])
            sqrt(p[4, 4] - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43, out=low[4, 4])
        if not (low.reshape(STATE_DIM * STATE_DIM, -1)[:: STATE_DIM + 1] > 0.0).all():
            self.cholesky_recoveries += 1
            a = np.moveaxis(self._scale * p, -1, 0)
            low[...] = np.moveaxis(np.linalg.cholesky(nearest_positive_definite(a)), 0, -1)
            return low
        low *= self._root_scale
        return low

    def _process_noise(self, cos: FloatArray, sin: FloatArray, u: FloatArray, dt: float,
                       input_scale: FloatArray | float) -> tuple[FloatArray, float]:
        """``G Q_u G^T`` over (x, y, heading), ``(3, 3, R)``, and the bias drive, written out.

        ``cos`` and ``sin`` are of the turned heading, shared with the motion.
        """
        p = self.params
        frac = dt / p.step_s
        decay = p.decay(dt)
        m = 1.0 + self._x[SCALE]
        d = u[..., 0] * m
        var_d = (p.sigma_d * np.asarray(input_scale) * m) ** 2 * frac
        var_w = p.sigma_omega**2 * frac
        dw = var_w * d
        dwd = dw * d
        cc, ss = cos * cos, sin * sin
        q = np.empty((3, 3, self.runs))
        q[X, X] = var_d * cc + dwd * ss
        q[Y, Y] = var_d * ss + dwd * cc
        q[X, Y] = q[Y, X] = (var_d - dwd) * cos * sin
        q[X, THETA] = q[THETA, X] = -dw * sin
        q[Y, THETA] = q[THETA, Y] = dw * cos
        q[THETA, THETA] = var_w
        return q, p.sigma_compass_bias**2 * (1.0 - decay**2)

    def process_noise(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> FloatArray:
        """``G Q_u G^T`` plus the bias drive, ``(R, 5, 5)``, as ``NavFilter.process_noise``."""
        theta = self._x[THETA] + u[..., 1]
        block, bias = self._process_noise(np.cos(theta), np.sin(theta), u, dt, input_scale)
        q = np.zeros((STATE_DIM, STATE_DIM, self.runs))
        q[:3, :3] = block
        q[BIAS, BIAS] = bias
        return np.moveaxis(q, -1, 0)

    def predict(self, u: FloatArray, dt: float, input_scale: FloatArray | float = 1.0) -> None:
        if dt <= 0.0:
            return
        u = np.asarray(u, dtype=np.float64)
        if self.compiled:
            from gateway.nav import batched_kernels as kernels  # numba: see batched_kernels' docstring

            prm = self.params
            decay = prm.decay(dt)
            inputs = np.broadcast_to(u, (self.runs, 2))
            scale = np.ascontiguousarray(np.broadcast_to(np.asarray(input_scale, dtype=np.float64), (self.runs,)))
            x_new, p_new = np.empty_like(self._x), np.empty_like(self._p)
            if kernels.predict(self._x, self._p, np.ascontiguousarray(inputs[:, 0]),
                               np.ascontiguousarray(inputs[:, 1]), scale, self.wm, self.wc, self._root_scale,
                               decay, dt / prm.step_s, prm.sigma_d, prm.sigma_omega,
                               prm.sigma_compass_bias**2 * (1.0 - decay**2), x_new, p_new):
                self._x, self._p = x_new, p_new
                return
            self.kernel_refusals += 1
        self._predict(u, dt, input_scale)

    def _predict(self, u: FloatArray, dt: float, input_scale: FloatArray | float) -> None:
        """The numpy form of ``predict`` (``dt`` positive)."""
        x, p = self._x, self._p
        decay = self.params.decay(dt)
        turned = x[THETA] + u[..., 1]
        cos_c, sin_c = np.cos(turned), np.sin(turned)
        q, q_bias = self._process_noise(cos_c, sin_c, u, dt, input_scale)
        low = self._cholesky(p)

        # Sigma points in filterpy's order: mean, x + L[:, k], x - L[:, k]. Their
        # turned headings are turned +- L[THETA, k], nonzero for k < 3: sines and
        # cosines by the angle-sum rule cost three pairs (wrapping changes neither).
        spread = low[THETA, :_MOVING]
        cos_d, sin_d = np.cos(spread), np.sin(spread)
        cc, ss = cos_c * cos_d, sin_c * sin_d
        sc, cs = sin_c * cos_d, cos_c * sin_d
        cos = np.empty((11, self.runs))
        sin = np.empty((11, self.runs))
        for out, centre in ((cos, cos_c), (sin, sin_c)):
            out[0] = centre
            out[4:6] = centre
            out[9:] = centre
        np.subtract(cc, ss, out=cos[1:4])
        np.add(cc, ss, out=cos[6:9])
        np.add(sc, cs, out=sin[1:4])
        np.subtract(sc, cs, out=sin[6:9])

        scale = np.empty((11, self.runs))
        scale[0] = x[SCALE]
        np.add(x[SCALE], low[SCALE], out=scale[1:6])
        np.subtract(x[SCALE], low[SCALE], out=scale[6:])
        step = u[..., 0] * (1.0 + scale)
        fx = step * cos
        fx += x[X]
        fx[1] += low[X, 0]
        fx[6] -= low[X, 0]
        fy = step * sin
        fy += x[Y]
        fy[1:3] += low[Y, :2]
        fy[6:8] -= low[Y, :2]

        x_new = np.empty_like(x)
        x_new[X] = self.wm @ fx
        x_new[Y] = self.wm @ fy
        x_new[THETA] = np.arctan2(self.wm @ sin, self.wm @ cos)
        x_new[BIAS] = x[BIAS] * decay
        x_new[SCALE] = x[SCALE]

        res = np.empty((3, 11, self.runs))  # residuals of x, y, heading
        np.subtract(fx, x_new[X], out=res[X])
        np.subtract(fy, x_new[Y], out=res[Y])
        headings = np.empty((_DISTINCT, self.runs))  # the distinct ones: mean, + and - spread
        np.subtract(turned, x_new[THETA], out=headings[0])
        np.add(headings[0], spread, out=headings[1:4])
        np.subtract(headings[0], spread, out=headings[4:])
        headings = models.wrap_angle(headings)
        res[THETA, 0] = res[THETA, 4:6] = res[THETA, 9:] = headings[0]
        res[THETA, 1:4] = headings[1:4]
        res[THETA, 6:9] = headings[4:]

        p_new = np.empty_like(p)
        for i in range(3):
            p_new[i, i:3] = self.wc @ (res[i] * res[i:])
            p_new[i + 1:3, i] = p_new[i, i + 1:3]
        p_new[:3, :3] += q
        # Bias and scale residuals are decay * (+-L[BIAS, k]) and +-L[SCALE, k].
        halves = res[:, 1:6] - res[:, 6:]
        w = self.wc[1]
        p_new[:3, BIAS] = p_new[BIAS, :3] = (w * decay) * np.einsum("ikr,kr->ir", halves, low[BIAS])
        p_new[:3, SCALE] = p_new[SCALE, :3] = w * np.einsum("ikr,kr->ir", halves, low[SCALE])
        p_new[BIAS, BIAS] = decay * decay * p[BIAS, BIAS] + q_bias
        p_new[BIAS, SCALE] = p_new[SCALE, BIAS] = decay * p[BIAS, SCALE]
        p_new[SCALE, SCALE] = p[SCALE, SCALE]
        self._x = x_new
        self._p = p_new

    def _commit(self, x_new: FloatArray, p_new: FloatArray, accepted: BoolArray) -> None:
        x_new[THETA] = models.wrap_angle(x_new[THETA])
        p_new = 0.5 * (p_new + np.swapaxes(p_new, 0, 1))
        self._x = np.where(accepted, x_new, self._x)
        self._p = np.where(accepted, p_new, self._p)

    def update_compass(self, heading: FloatArray, mask: BoolArray | None = None) -> tuple[BoolArray, FloatArray]:
        """The compass update in closed form.

        The compass is linear in the state (``theta + b``) and the sigma points are
        symmetric about the mean, so the unscented update equals the Kalman update
        exactly (to round-off; the equality test holds it to 1e-9), at a third of
        the cost: no factorisation, no sigma points.
        """
        mask = np.ones(self.runs, bool) if mask is None else mask
        if self.compiled:  # into copies: ``x`` and ``p`` handed out views of the store
            from gateway.nav import batched_kernels as kernels

            x_new, p_new = self._x.copy(), self._p.copy()
            accepted, d2 = np.empty(self.runs, dtype=bool), np.empty(self.runs)
            kernels.update_compass(x_new, p_new, np.ascontiguousarray(np.broadcast_to(heading, (self.runs,)),
                                                                       dtype=np.float64),
                                   np.ascontiguousarray(np.broadcast_to(mask, (self.runs,))),
                                   self.params.sigma_compass**2, self._gate[1], accepted, d2)
            self._x, self._p = x_new, p_new
            return accepted, d2
        x, p = self._x, self._p
        ph = p[:, THETA] + p[:, BIAS]  # P h^T, h = [0, 0, 1, 1, 0]
        s = ph[THETA] + ph[BIAS] + self.params.sigma_compass**2
        innovation = models.wrap_angle(np.asarray(heading) - x[THETA] - x[BIAS])
        d2 = innovation * innovation / s
        accepted = mask & (d2 <= self._gate[1])
        x_new = x + ph / s * innovation
        x_new[THETA] = models.wrap_angle(x_new[THETA])
        self._x = np.where(accepted, x_new, x)
        # K S K^T = P h^T h P / s, symmetric as written; a rejected run subtracts zeros
        self._p = p - ph[:, None] * ph * np.where(accepted, 1.0 / s, 0.0)
        return accepted, d2

    def _measure(self, low: FloatArray, hx: Callable[[FloatArray], FloatArray],
                 mean: Callable[[FloatArray, FloatArray], FloatArray],
                 residual: Callable[[FloatArray, FloatArray], FloatArray],
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The unscented transform of a fix over the distinct sigma points.

        Returns the predicted measurement ``(R, m)``, the sigma points' residuals
        ``(7, R, m)``, their covariance ``(m, m, R)`` (without noise) and the state
        residuals of the non-central points ``(5, 6, R)``.
        """
        x = self._x
        offsets = np.empty((STATE_DIM, _DISTINCT - 1, self.runs))
        offsets[:, :_MOVING] = low[:, :_MOVING]
        np.negative(offsets[:, :_MOVING], out=offsets[:, _MOVING:])
        sig = np.empty((3, _DISTINCT, self.runs))
        sig[:, 0] = x[:3]
        np.add(x[:3, None], offsets[:3], out=sig[:, 1:])
        sig[THETA, 1:] = models.wrap_angle(sig[THETA, 1:])
        offsets[THETA] = models.wrap_angle(sig[THETA, 1:] - x[THETA])  # filterpy's residual_x
        h = hx(sig.transpose(1, 2, 0))
        zp = mean(h.transpose(1, 0, 2), self._wm_fix)
        dz = residual(h, zp)
        m = dz.shape[-1]
        cov = np.empty((m, m, self.runs))
        for a in range(m):
            for b in range(a, m):
                cov[a, b] = cov[b, a] = self._wc_fix @ (dz[..., a] * dz[..., b])
        return zp, dz, cov, offsets

    def _update(self, z: FloatArray, r: FloatArray, hx: Callable[[FloatArray], FloatArray],
                residual: Callable[[FloatArray, FloatArray], FloatArray],
                mean: Callable[[FloatArray, FloatArray], FloatArray], mask: BoolArray,
                progressive: bool = True) -> tuple[BoolArray, FloatArray]:
        """A gated (and progressive, unless told) unscented update; ``z`` is ``(R, m)``, ``r`` is ``(m, m, R)``."""
        m = z.shape[-1]
        zp, dz, cov, offsets = self._measure(self._cholesky(self._p), hx, mean, residual)
        innovation = residual(z, zp).T
        d2 = _quadratic(_inverse(cov + r), innovation)
        accepted = mask & (d2 <= self._gate[m])
        if not accepted.any():
            return accepted, d2
        splits = np.where(accepted, _update_splits(cov, r) if progressive else 1, 0)
        r_step = r * np.maximum(splits, 1)
        for step in range(int(splits.max())):
            if step:
                zp, dz, cov, offsets = self._measure(self._cholesky(self._p), hx, mean, residual)
                innovation = residual(z, zp).T
            s_inv = _inverse(cov + r_step)
            # columns of Pxz and K; the central point's state residual is zero
            pxz = [self.wc[1] * np.einsum("ikr,kr->ir", offsets, dz[1:, :, a]) for a in range(m)]
            gain = [sum(pxz[b] * s_inv[b, a] for b in range(m)) for a in range(m)]
            x_new = self._x + sum(gain[a] * innovation[a] for a in range(m))
            p_new = self._p - sum(gain[a][:, None] * pxz[a] for a in range(m))  # K S K^T = K Pxz^T
            self._commit(np.asarray(x_new), np.asarray(p_new), splits > step)
        return accepted, d2

    def update_usbl(self, slant: FloatArray, azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                    mask: BoolArray, noise_scale: FloatArray | float = 1.0) -> tuple[BoolArray, FloatArray]:
        if self.compiled:
            done = self._update_usbl_compiled(np.arange(self.runs), mask, slant, azimuth, beacon_xy, dz, noise_scale)
            if done is not None:
                return done
        return self._update_usbl(slant, azimuth, beacon_xy, dz, mask, noise_scale)

    def update_usbl_runs(self, who: npt.NDArray[np.int64], slant: FloatArray, azimuth: FloatArray,
                         beacon_xy: FloatArray, dz: FloatArray, noise_scale: FloatArray) -> BoolArray:
        """``update_usbl`` of runs ``who`` alone (the other arguments are theirs); returns their acceptance.

        The same as ``update_usbl`` on a filter of those runs (a covariance repair,
        which spans the filter's runs, spans ``who``), at no cost for the others.
        """
        accepted = self.try_update_usbl_runs(who, slant, azimuth, beacon_xy, dz, noise_scale)
        if accepted is not None:
            return accepted
        every = np.ones(len(who), dtype=bool)
        sub = BatchedNavFilter(self.x[who], self.p[who], self.params, compiled=False)
        accepted, _ = sub.update_usbl(slant, azimuth, beacon_xy, dz, every, noise_scale)
        self.cholesky_recoveries += sub.cholesky_recoveries
        x_all, p_all = self._x.copy(), self._p.copy()
        x_all[:, who], p_all[..., who] = sub._x, sub._p
        self._x, self._p = x_all, p_all
        return accepted

    def try_update_usbl_runs(self, who: npt.NDArray[np.int64], slant: FloatArray, azimuth: FloatArray,
                             beacon_xy: FloatArray, dz: FloatArray, noise_scale: FloatArray) -> BoolArray | None:
        """``update_usbl_runs`` compiled, or None (the state untouched) if a covariance needs repair or
        the filter is not compiled: the repair spans its batch, which the caller chooses."""
        if not self.compiled:
            return None
        done = self._update_usbl_compiled(np.asarray(who, dtype=np.int64), np.ones(len(who), dtype=bool), slant,
                                          azimuth, beacon_xy, dz, noise_scale)
        return None if done is None else done[0]

    def _update_usbl_compiled(self, who: npt.NDArray[np.int64], mask: BoolArray, slant: FloatArray,
                              azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                              noise_scale: FloatArray | float) -> tuple[BoolArray, FloatArray] | None:
        """The kernel's update of runs ``who``, or None (the state untouched) if a covariance needs repair."""
        from gateway.nav import batched_kernels as kernels

        n = len(who)

        def each(a: FloatArray | float, *shape: int) -> FloatArray:
            a = np.asarray(a, dtype=np.float64)
            return np.ascontiguousarray(a if a.shape == (n, *shape) else np.broadcast_to(a, (n, *shape)))

        x_new, p_new = self._x.copy(), self._p.copy()
        accepted, d2 = np.zeros(n, dtype=bool), np.zeros(n)
        prm = self.params
        if not kernels.update_usbl(x_new, p_new, who, np.ascontiguousarray(np.broadcast_to(mask, (n,)), dtype=bool),
                                   each(slant), each(azimuth), each(beacon_xy, 2), each(dz), each(noise_scale),
                                   self._usbl_constants, prm.max_bearing_elevation_rad, prm.polar_min_sigmas,
                                   self._gate[1], self._gate[2], self._wm_fix, self._wc_fix, self._root_scale,
                                   accepted, d2):
            self.kernel_refusals += 1
            return None
        self._x, self._p = x_new, p_new
        return accepted, d2

    def _update_usbl(self, slant: FloatArray, azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray,
                     mask: BoolArray, noise_scale: FloatArray | float) -> tuple[BoolArray, FloatArray]:
        """The numpy form of ``update_usbl``."""
        slant, azimuth = np.asarray(slant, dtype=np.float64), np.asarray(azimuth, dtype=np.float64)
        z = np.stack(np.broadcast_arrays(slant, azimuth), axis=-1)
        bxy = np.asarray(beacon_xy, dtype=np.float64)
        dzb = np.asarray(dz, dtype=np.float64)
        horiz = models.horizontal_range(slant, dzb)
        r = _usbl_noise(slant, azimuth, dzb, horiz, self.params.usbl, np.asarray(noise_scale, dtype=np.float64))
        bearing = np.arctan2(np.abs(dzb), horiz) <= self.params.max_bearing_elevation_rad  # models.bearing_usable
        predicted = np.hypot(bxy[..., 0] - self._x[X], bxy[..., 1] - self._x[Y])
        # models.polar_usable on the run-last block
        a, b, c = self._p[X, X], self._p[X, Y], self._p[Y, Y]
        half = 0.5 * (a - c)
        spread = self.params.polar_min_sigmas * np.sqrt(0.5 * (a + c) + np.sqrt(half * half + b * b))
        polar = bearing & (np.minimum(horiz, predicted) > spread)

        def hx(sig: FloatArray) -> FloatArray:
            return models.usbl_h(sig, bxy, dzb)

        def hx_range(sig: FloatArray) -> FloatArray:
            return models.usbl_range_h(sig, bxy, dzb)

        # the filterpy filter's order of decision: steep -> range, near -> offset, else polar
        accepted, d2 = self._update(z, r, hx, models.USBL_RESIDUAL, models.USBL_MEAN, mask & polar)
        near = mask & bearing & ~polar
        if near.any():
            z_offset, r_offset = models.usbl_offset(slant, azimuth, dzb, np.moveaxis(r, -1, 0))
            theta_ref = self._x[THETA].copy()

            def hx_offset(sig: FloatArray) -> FloatArray:
                return models.usbl_offset_h(sig, bxy, theta_ref, z_offset)

            acc_o, d2_o = self._update(z_offset, np.moveaxis(r_offset, 0, -1), hx_offset, np.subtract,
                                       models.OFFSET_MEAN, near, progressive=False)
            accepted = np.where(near, acc_o, accepted)
            d2 = np.where(near, d2_o, d2)
        steep = mask & ~bearing
        if steep.any():
            acc_r, d2_r = self._update(z[..., :1], r[:1, :1], hx_range, np.subtract, models.RANGE_MEAN, steep)
            accepted = np.where(steep, acc_r, accepted)
            d2 = np.where(steep, d2_r, d2)
        return accepted, d2



def _usbl_noise(slant: FloatArray, azimuth: FloatArray, dz: FloatArray, horiz: FloatArray,
                k: models.UsblConstants, noise_scale: FloatArray) -> FloatArray:
    """``models.usbl_noise`` times ``noise_scale``, run-last ``(2, 2, R)``, the sums written out."""
    ca = horiz * np.cos(azimuth) / slant
    cb = horiz * np.sin(azimuth) / slant
    cg = dz / slant
    travel_time = slant / k.sound_speed
    rel2 = (2.0 * k.rel_sound_speed_error) ** 2 + (k.timing_error_s / travel_time) ** 2 + k.rel_phase_error**2
    floor2 = k.angle_floor_rad**2
    scale = (1.0 + k.random_to_constant**2) * slant * slant
    vx = scale * (ca * ca * rel2 + floor2)
    vy = scale * (cb * cb * rel2 + floor2)
    vz = scale * (cg * cg * rel2 + floor2)
    px, py = -np.sin(azimuth), np.cos(azimuth)
    r = np.empty((2, 2, *np.shape(slant)))
    r[0, 0] = (vx * ca * ca + vy * cb * cb + vz * cg * cg) * noise_scale
    r[1, 1] = (vx * px * px + vy * py * py) / (horiz * horiz) * noise_scale
    r[0, 1] = r[1, 0] = (vx * ca * px + vy * cb * py) / horiz * noise_scale
    return r

def _inverse(s: FloatArray) -> FloatArray:
    """Inverse of 1x1 or 2x2 matrices, ``(m, m, R)``, in closed form."""
    if s.shape[0] == 1:
        return 1.0 / s
    inv = np.empty_like(s)
    rdet = 1.0 / (s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0])
    np.multiply(s[1, 1], rdet, out=inv[0, 0])
    np.multiply(s[0, 0], rdet, out=inv[1, 1])
    np.multiply(s[0, 1], -rdet, out=inv[0, 1])
    np.multiply(s[1, 0], -rdet, out=inv[1, 0])
    return inv


def _quadratic(s_inv: FloatArray, v: FloatArray) -> FloatArray:
    """``v^T S^-1 v`` for ``v`` of shape ``(m, R)``."""
    if v.shape[0] == 1:
        return np.asarray(v[0] * s_inv[0, 0] * v[0])
    return np.asarray(v[0] * (s_inv[0, 0] * v[0] + s_inv[0, 1] * v[1])
                      + v[1] * (s_inv[1, 0] * v[0] + s_inv[1, 1] * v[1]))


def _update_splits(spread: FloatArray, noise: FloatArray) -> FloatArray:
    """``models.update_splits`` with its 1x1 or 2x2 inverse in closed form, over ``(m, m, R)``."""
    m = noise.shape[0]
    inv = _inverse(noise)
    ratio = sum(spread[a, b] * inv[b, a] for a in range(m) for b in range(m)) / m
    return np.asarray(np.clip(np.ceil(np.log2(np.maximum(ratio, 1.0))), 1, models.MAX_UPDATE_SPLITS))
