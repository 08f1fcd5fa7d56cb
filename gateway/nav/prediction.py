"""Predicted navigation error along a planned path (paper eq. 4 and its covariance).

Two predictions, chosen by the scenario's ``planner.prediction``:

* ``"filter"`` (the default): the filter's covariance with compass updates plus
  the eq. 4 bias, below.
* ``"eq4"``: the paper's eq. 4 alone, the expected dead-reckoning error of a
  heading random walk without compass (``eq4_bias``), its index restarting at
  every fix, as Algorithm 1 resets ``E_i`` (the paper's figure 5).

The planner knows the path and the sensor grades, not the noise draws, so it
propagates the filter's own linearised error covariance along the nominal
path (the Riccati recursion of the filter with compass updates, or without),
and adds the dead-reckoning bias of eq. 4 that a heading random walk causes:
``E[cos(theta_i + e_i)] = cos(theta_i) exp(-i sigma_w^2 / 2)``, so
``mu_x(n) = sum_i d_i cos(theta_i) (exp(-i sigma_w^2/2) - 1)``, ``mu_y`` with sin
(x north, y east). With compass updates the heading error no longer grows as
a random walk and the bias term stays negligible; it is then computed with the
steady heading variance instead of ``i sigma_w^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.nav import models
from gateway.nav.error_segments import CONFIDENCE_95_2D, ErrorState, SegmentPredictor, StepModel
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray


@dataclass(frozen=True, slots=True)
class NominalPath:
    """The planned path resampled at the filter step: states and inputs per step."""

    xy: FloatArray  # (n+1, 2) positions at step boundaries, xy[0] the start
    theta: FloatArray  # (n+1,) heading after each step (theta[0] initial)
    u: FloatArray  # (n, 2) inputs [d, omega] taking step k to k+1
    time: FloatArray  # (n+1,) seconds from the path start


def sample_path(points: FloatArray, speed: float, step_s: float) -> NominalPath:
    """Resample a polyline at ``speed * step_s`` metres per step (turn, then step)."""
    pts = np.asarray(points, dtype=np.float64)
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 1e-9
    pts = np.vstack([pts[:1], pts[1:][keep]])
    cum = np.concatenate([[0.0], np.cumsum(seg_len[keep])])
    step = speed * step_s
    n = max(math.ceil(cum[-1] / step), 1)
    s = np.minimum(np.arange(n + 1) * step, cum[-1])
    xy = np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
    dxy = np.diff(xy, axis=0)
    d = np.hypot(dxy[:, 0], dxy[:, 1])
    heading = np.arctan2(dxy[:, 1], dxy[:, 0])
    theta = np.concatenate([heading[:1], heading])
    omega = models.wrap_angle(np.diff(theta))
    u = np.column_stack([d, omega])
    return NominalPath(xy=xy, theta=theta, u=u, time=np.arange(n + 1) * step_s)


def fix_covariance(params: FilterParams, slant: float, dz: float) -> FloatArray:
    """Position covariance a USBL fix at ``slant`` range leaves (eq. 9, worst axis both ways)."""
    r = models.usbl_noise(np.asarray(slant), np.asarray(0.0), dz, params.usbl)
    horiz = models.horizontal_range(slant, dz)  # the same as usbl_noise's, or the bearing term is off
    var = max(r[0, 0], r[1, 1] * horiz**2)
    return np.diag([var, var])


@dataclass(frozen=True, slots=True)
class PredictedError:
    bias: FloatArray  # (n+1, 2) expected dead-reckoning error, eq. 4
    covariance: FloatArray  # (n+1, 5, 5)
    radius: FloatArray  # (n+1,) |bias| + CONFIDENCE_95_2D * largest position sigma


class ErrorPropagator:
    """Steps the predicted error along a nominal path; resettable by a USBL fix.

    The reference recursion: the path's Jacobians and input noise are computed
    for every step at once (the nominal states are known in advance), so a step
    is two 5x5 products and a scalar compass update, some 15 us. The planner
    uses ``error_segments`` (the same recursion compiled, a run at a time).
    """

    def __init__(self, params: FilterParams, p0: FloatArray, path: NominalPath,
                 use_compass: bool = True) -> None:
        self.params = params
        self.use_compass = use_compass
        self.p = np.asarray(p0, dtype=np.float64).copy()
        self.bias = (0.0, 0.0)
        self.steps_since_fix = 0
        s = np.zeros((len(path.u), models.STATE_DIM))
        s[:, models.THETA] = path.theta[:-1]
        f, g = models.motion_jacobians(s, path.u, params.bias_decay)
        q = g @ np.diag([params.sigma_d**2, params.sigma_omega**2]) @ np.swapaxes(g, -1, -2)
        q[:, models.BIAS, models.BIAS] += params.bias_process_var
        self._f, self._ft, self._q = f, np.ascontiguousarray(np.swapaxes(f, -1, -2)), q
        theta_after = path.theta[:-1] + path.u[:, 1]
        self._run = list(zip((path.u[:, 0] * np.cos(theta_after)).tolist(),
                             (path.u[:, 0] * np.sin(theta_after)).tolist(), strict=True))
        self._r_compass = params.sigma_compass**2
        self._radius = self._radius_of(self.p.ravel().tolist())

    def step(self, k: int) -> float:
        """Advance over step ``k`` of the path; return the error radius after it."""
        p = self._f[k] @ self.p @ self._ft[k]
        p += self._q[k]
        if self.use_compass:
            ph = p[:, models.THETA] + p[:, models.BIAS]  # P h for h = e_theta + e_bias
            p -= ph[:, None] * (ph / (ph[models.THETA] + ph[models.BIAS] + self._r_compass))
        self.p = p
        flat = p.ravel().tolist()
        self.steps_since_fix += 1
        heading_var = flat[models.THETA * (models.STATE_DIM + 1)] if self.use_compass else (
            self.steps_since_fix * self.params.sigma_omega**2)
        shrink = math.exp(-heading_var / 2.0) - 1.0
        dx, dy = self._run[k]
        self.bias = (self.bias[0] + dx * shrink, self.bias[1] + dy * shrink)
        self._radius = self._radius_of(flat)
        return self._radius

    def _radius_of(self, flat: list[float]) -> float:
        a, b, c = flat[0], flat[1], flat[models.STATE_DIM + 1]
        lam = 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)  # largest eigenvalue of the 2x2 block
        return math.hypot(*self.bias) + CONFIDENCE_95_2D * math.sqrt(max(lam, 0.0))

    def snapshot(self) -> tuple[FloatArray, tuple[float, float], int]:
        return self.p.copy(), self.bias, self.steps_since_fix

    def restore(self, state: tuple[FloatArray, tuple[float, float], int]) -> None:
        p, self.bias, self.steps_since_fix = state
        self.p = p.copy()
        self._radius = self._radius_of(self.p.ravel().tolist())

    def radius(self) -> float:
        return self._radius

    def reset(self, fix_cov: FloatArray, heading_var: float) -> None:
        """What a beacon pass leaves (``after_fix``)."""
        self.p = after_fix(self.p, fix_cov, heading_var)
        self.bias = (0.0, 0.0)
        self.steps_since_fix = 0
        self._radius = self._radius_of(self.p.ravel().tolist())


def after_fix(p: FloatArray, fix_cov: FloatArray, heading_var: float) -> FloatArray:
    """What a beacon pass leaves of covariance ``p``: the position to the fix and the heading
    to what the fixes along the pass resolve, as one Kalman update (so the compass's hold
    on heading + bias is kept)."""
    h = np.zeros((3, models.STATE_DIM))
    h[0, 0] = h[1, 1] = h[2, 2] = 1.0
    r = np.zeros((3, 3))
    r[:2, :2] = fix_cov
    r[2, 2] = heading_var
    ph = p @ h.T
    out = p - ph @ np.linalg.solve(h @ ph + r, ph.T)
    return np.asarray(0.5 * (out + out.T))


def pass_heading_variance(fix_cov: FloatArray, d_max: float, dz: float) -> float:
    """Heading variance left by the fixes of one pass by a beacon.

    The AUV hears the beacon over a chord of ``2 sqrt(d_max^2 - dz^2)`` metres;
    two independent fixes that far apart fix the track direction to
    ``sqrt(2) sigma_fix / chord`` (a conservative reading of many fixes).
    """
    chord = max(2.0 * models.horizontal_reach(d_max, dz), 2.0)  # a beacon heard from overhead only: 2 m
    return 2.0 * float(np.max(np.diag(fix_cov))) / chord**2


def predict_error(path: NominalPath, params: FilterParams, p0: FloatArray,
                  use_compass: bool = True) -> PredictedError:
    """Predicted bias, covariance and error radius at every step, without fixes."""
    seg = SegmentPredictor(params, path.theta, path.u, use_compass).segment(
        ErrorState(np.asarray(p0, dtype=np.float64), (0.0, 0.0), 0), 0, len(path.u), every=1)
    return PredictedError(bias=seg.bias, covariance=seg.covariance, radius=seg.radius)


def predict_radius(path: NominalPath, params: FilterParams, p0: FloatArray,
                   model: StepModel | None = None) -> FloatArray:
    """The error radius alone at every step, without fixes (with compass updates); ``model`` the
    path's ``StepModel``, when the caller has it."""
    return SegmentPredictor(params, path.theta, path.u, model=model).segment(
        ErrorState(np.asarray(p0, dtype=np.float64), (0.0, 0.0), 0), 0, len(path.u)).radius


def eq4_bias(path: NominalPath, sigma_omega: float, start: int = 0, stop: int | None = None) -> FloatArray:
    """Paper eq. 4 from step ``start`` (a fix, or the launch) to ``stop``: ``(stop - start + 1, 2)``.

    ``mu(k) = sum_{i=1}^{k} d_i [cos, sin](theta_i) (exp(-i sigma_omega^2 / 2) - 1)`` (x north, y
    east), ``i`` counted from ``start``, ``theta_i`` the heading of step i's move (turn, then
    step). Row 0 is zero: the error at ``start`` itself.
    """
    stop = len(path.u) if stop is None else stop
    u = path.u[start:stop]
    heading = path.theta[start:stop] + u[:, 1]
    i = np.arange(1, len(u) + 1, dtype=np.float64)
    shrink = np.exp(-i * sigma_omega**2 / 2.0) - 1.0
    out = np.zeros((len(u) + 1, 2))
    out[1:, 0] = np.cumsum(u[:, 0] * np.cos(heading) * shrink)
    out[1:, 1] = np.cumsum(u[:, 0] * np.sin(heading) * shrink)
    return out


def eq4_radius(path: NominalPath, sigma_omega: float, start: int = 0, stop: int | None = None) -> FloatArray:
    """``|eq4_bias|``: Algorithm 1's ``E`` under ``planner.prediction = "eq4"``."""
    b = eq4_bias(path, sigma_omega, start, stop)
    return np.asarray(np.hypot(b[:, 0], b[:, 1]))


@dataclass(frozen=True, slots=True)
class DeadReckoningMoments:
    bias: FloatArray  # (n+1, 2) E[error]
    covariance: FloatArray  # (n+1, 2, 2) Cov[error]


def dead_reckoning_moments(path: NominalPath, sigma_d: float, sigma_omega: float,
                           sigma_theta0: float = 0.0, block: int = 512) -> DeadReckoningMoments:
    """Exact mean and covariance of pure dead reckoning (no compass) along ``path``.

    The paper's model: ``d_i + N(0, sigma_d^2)``, ``omega_i + N(0, sigma_omega^2)``,
    so the heading error before step i's move is ``e_i ~ N(0, v_i)`` with
    ``v_i = sigma_theta0^2 + i sigma_omega^2`` (turn first, then step). With
    ``A_i = theta_i + e_i``: ``E cos A_i = cos theta_i exp(-v_i/2)`` (eq. 4), and
    for the second moments ``A_i - A_j ~ N(theta_i - theta_j, |i-j| s^2)``,
    ``A_i + A_j ~ N(theta_i + theta_j, 4 v_min + |i-j| s^2)``, which give
    ``E[cos A_i cos A_j]`` and the others in closed form. The double sums are
    accumulated over steps in blocks, O(n^2) work in O(block * n) memory.
    """
    d = path.u[:, 0]
    theta = path.theta[1:]  # heading used by each step's move
    n = len(d)
    i = np.arange(1, n + 1, dtype=np.float64)
    v = sigma_theta0**2 + i * sigma_omega**2
    c, s = np.cos(theta), np.sin(theta)
    damp = np.exp(-v / 2.0)
    mean_x = np.concatenate([[0.0], np.cumsum(d * c * (damp - 1.0))])
    mean_y = np.concatenate([[0.0], np.cumsum(d * s * (damp - 1.0))])
    ex = d * c * damp  # E of each step's x move
    ey = d * s * damp
    # Row sums R[i] = sum_{j<=i} M_ij for the three second-moment kernels; then
    # S(n) = sum_{i,j<=n} M_ij = S(n-1) + 2 R[n] - M_nn.
    rows = np.zeros((n, 3))
    diag = np.zeros((n, 3))
    for start in range(0, n, block):
        idx = np.arange(start, min(start + block, n))
        jj = np.arange(n)
        lag = np.abs(idx[:, None] - jj[None, :]) * sigma_omega**2
        vmin = np.minimum(v[idx][:, None], v[None, :])
        e_minus = np.exp(-lag / 2.0)
        e_plus = np.exp(-(4.0 * vmin + lag) / 2.0)
        dm = theta[idx][:, None] - theta[None, :]
        dp = theta[idx][:, None] + theta[None, :]
        aa = d[idx][:, None] * d[None, :] + np.where(idx[:, None] == jj[None, :], sigma_d**2, 0.0)
        cc = 0.5 * aa * (np.cos(dm) * e_minus + np.cos(dp) * e_plus)
        ss = 0.5 * aa * (np.cos(dm) * e_minus - np.cos(dp) * e_plus)
        cs = 0.5 * aa * (np.sin(dp) * e_plus - np.sin(dm) * e_minus)  # E[cos A_i sin A_j]
        sc = 0.5 * aa * (np.sin(dp) * e_plus + np.sin(dm) * e_minus)  # E[sin A_i cos A_j]
        lower = jj[None, :] <= idx[:, None]
        rows[idx, 0] = np.sum(np.where(lower, cc, 0.0), axis=1)
        rows[idx, 1] = np.sum(np.where(lower, ss, 0.0), axis=1)
        rows[idx, 2] = np.sum(np.where(lower, cs + sc, 0.0), axis=1)  # both orders of the pair
        local = idx - start
        diag[idx, 0] = cc[local, idx]
        diag[idx, 1] = ss[local, idx]
        diag[idx, 2] = cs[local, idx] + sc[local, idx]
    second = np.cumsum(2.0 * rows - diag, axis=0)
    exx = second[:, 0]
    eyy = second[:, 1]
    exy = 0.5 * second[:, 2]
    mx, my = np.cumsum(ex), np.cumsum(ey)
    cov = np.zeros((n + 1, 2, 2))
    cov[1:, 0, 0] = exx - mx * mx
    cov[1:, 1, 1] = eyy - my * my
    cov[1:, 0, 1] = cov[1:, 1, 0] = exy - mx * my
    return DeadReckoningMoments(np.column_stack([mean_x, mean_y]), cov)
