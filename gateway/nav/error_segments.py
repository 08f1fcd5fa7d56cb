"""The planner's predicted error over a run of filter steps, in closed form.

The planner's error model (``prediction``) is the filter's linearised
covariance recursion along the nominal path: predict with the path's
Jacobians, then a scalar compass update. Stepping it in Python costs about
15 us a step, seconds for a day-long sweep. Its structure gives it away:

* The heading, compass bias and scale errors (``z``) do not depend on the
  position, and the compass sees only ``theta + b``. Their 3x3 block obeys a
  *time-invariant* Riccati recursion, the same on every leg of every path.
  A time-invariant Riccati recursion is a linear fractional map of a 6x6
  matrix ``M`` (predict: ``[[F, Q F^-T], [0, F^-T]]``; update:
  ``[[I, 0], [H, I]]``), so ``P_k = N_k D_k^-1`` with ``[N_k; D_k] = M^k [P_0; I]``.
  In ``M``'s eigenbasis the powers are scalar powers; dividing the dominant
  modes out of ``[N_k; D_k]`` (which leaves ``N D^-1`` unchanged) leaves only
  decaying ratios, so every step's ``P_k`` comes out at once, without
  overflow and without stepping.
* Given that block, the position-to-``z`` cross-covariance follows a linear
  recursion ``X_{k+1} = X_k B_k + C_k``, whose transition ``B_k`` is ``D_k``'s
  own (``D_{k+1} = B_k^-1 D_k``): in the eigenbasis it becomes a first-order
  filter per mode with a pole inside the unit circle (``scipy.signal.lfilter``).
* The position block and the eq. 4 bias are then plain cumulative sums.

``SegmentPredictor.segment`` gives every step of a run from any state;
Algorithm 1 (``planning.beacons``) calls it between fixes. Where the model
leaves the closed form's assumptions (no compass, a heading block that does
not settle), ``closed_form`` is false and the caller steps instead
(``prediction.ErrorPropagator``), which is also the reference the tests hold
this module to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter

from gateway.nav import models
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray

# Radius containing 95 % of a 2-D Gaussian, in units of its largest sigma
# (sqrt of the chi-square 95 % quantile with 2 degrees of freedom).
CONFIDENCE_95_2D = math.sqrt(5.991464547107979)

# The eigenbasis is trusted while its condition number keeps ~1e-6 of
# relative precision in the covariance; beyond that the caller steps.
MAX_EIGENBASIS_CONDITION = 1e10
# Steps computed at once (memory: some hundred bytes a step).
MAX_SEGMENT_STEPS = 1 << 16

_Z = slice(models.THETA, models.STATE_DIM)  # theta, compass bias, scale
_P = slice(models.X, models.Y + 1)


@dataclass(frozen=True, slots=True)
class ErrorState:
    """The predicted error at one step: covariance, eq. 4 bias, steps since the last fix."""

    p: FloatArray  # (5, 5)
    bias: tuple[float, float]
    steps_since_fix: int


def radius_of(ppp: FloatArray, bias: FloatArray) -> FloatArray:
    """|bias| + 95 % of the largest position sigma, for stacks of 2x2 blocks and biases."""
    a, b, c = ppp[..., 0, 0], ppp[..., 0, 1], ppp[..., 1, 1]
    lam = 0.5 * (a + c) + np.hypot(0.5 * (a - c), b)  # largest eigenvalue of the 2x2 block
    return np.asarray(np.hypot(bias[..., 0], bias[..., 1]) + CONFIDENCE_95_2D * np.sqrt(np.maximum(lam, 0.0)))


@dataclass(frozen=True, slots=True)
class Segment:
    """Every step of a run: ``index 0`` is the state given, ``i`` the state after ``i`` steps."""

    start: int  # path step of index 0
    ppp: FloatArray  # (L+1, 2, 2) position covariance
    pxz: FloatArray  # (L+1, 2, 3) position to (theta, bias, scale)
    pzz: FloatArray  # (L+1, 3, 3)
    bias: FloatArray  # (L+1, 2) eq. 4 dead-reckoning bias
    radius: FloatArray  # (L+1,)
    steps_since_fix: int  # at index 0

    def state(self, i: int) -> ErrorState:
        p = np.empty((models.STATE_DIM, models.STATE_DIM))
        p[_P, _P] = self.ppp[i]
        p[_P, _Z] = self.pxz[i]
        p[_Z, _P] = self.pxz[i].T
        p[_Z, _Z] = self.pzz[i]
        return ErrorState(p, (float(self.bias[i, 0]), float(self.bias[i, 1])), self.steps_since_fix + i)

    def covariance(self) -> FloatArray:
        """(L+1, 5, 5): the full covariance at every step."""
        n = len(self.radius)
        p = np.empty((n, models.STATE_DIM, models.STATE_DIM))
        p[:, _P, _P] = self.ppp
        p[:, _P, _Z] = self.pxz
        p[:, _Z, _P] = np.swapaxes(self.pxz, 1, 2)
        p[:, _Z, _Z] = self.pzz
        return p


class SegmentPredictor:
    """The predicted error along one nominal path (headings ``theta``, inputs ``u``), any run at once."""

    def __init__(self, params: FilterParams, theta: FloatArray, u: FloatArray) -> None:
        self.n = len(u)
        d = u[:, 0]
        heading = theta[:-1] + u[:, 1]  # turn first, then step: the heading the step moves along
        c, s = np.cos(heading), np.sin(heading)
        sd2, so2 = params.sigma_d**2, params.sigma_omega**2
        # d position / d (theta, bias, scale) per step (the scale enters as d(1 + s))
        g = np.zeros((self.n, 2, 3))
        g[:, 0, 0], g[:, 1, 0] = -d * s, d * c
        g[:, 0, 2], g[:, 1, 2] = d * c, d * s
        along = np.stack([c, s], axis=1)
        across = np.stack([-s, c], axis=1)
        qpp = (sd2 * along[:, :, None] * along[:, None, :]
               + (so2 * d * d)[:, None, None] * across[:, :, None] * across[:, None, :])
        qpz = np.zeros((self.n, 2, 3))
        qpz[:, :, 0] = (so2 * d)[:, None] * across  # the turn's noise moves the step sideways
        self._g, self._qpp, self._qpz = g, qpp, qpz
        self._run = np.stack([d * c, d * s], axis=1)
        decay = params.bias_decay
        self._fz = np.array([1.0, decay, 1.0])  # diagonal
        self._qz = np.diag([so2, params.bias_process_var, 0.0])
        self._h = np.array([1.0, 1.0, 0.0])
        self._r = params.sigma_compass**2
        self.closed_form = self._eigenbasis(decay, so2, params.bias_process_var)

    def _eigenbasis(self, decay: float, q_theta: float, q_bias: float) -> bool:
        """Eigen-decomposition of the heading block's Riccati map; false if it does not settle."""
        if self._r <= 0.0 or q_theta <= 0.0 or q_bias <= 0.0 or decay <= 0.0:
            return False
        f = np.diag([1.0, decay])
        f_inv_t = np.diag([1.0, 1.0 / decay])
        h = np.outer([1.0, 1.0], [1.0, 1.0]) / self._r
        predict = np.block([[f, np.diag([q_theta, q_bias]) @ f_inv_t], [np.zeros((2, 2)), f_inv_t]])
        update = np.block([[np.eye(2), np.zeros((2, 2))], [h, np.eye(2)]])
        lam, vec = np.linalg.eig(update @ predict)
        order = np.argsort(-np.abs(lam))
        lam, vec = lam[order], vec[:, order]
        # a stabilisable, detectable pair: two modes grow, their reciprocals decay
        if not (np.all(np.abs(lam[:2]) > 1.0 + 1e-12) and np.all(np.abs(lam[2:]) < 1.0 - 1e-12)):
            return False
        if np.linalg.cond(vec) > MAX_EIGENBASIS_CONDITION:
            return False
        # The scale error is neither driven nor observed: its two modes (top and bottom
        # coordinate of M's identity block) have eigenvalue 1; the bottom one joins the
        # dominant set, so that D keeps its identity part.
        # real arithmetic where the modes are real (the usual case: 5 times faster)
        real = bool(np.all(np.abs(lam.imag) <= 1e-12 * np.abs(lam)))
        dtype = np.float64 if real else np.complex128
        if real:
            lam, vec = lam.real, vec.real
        v = np.zeros((6, 6), dtype=dtype)
        top = [0, 1]
        bottom = [3, 4]
        v[np.ix_(top, [0, 1, 3, 4])] = vec[:2]
        v[np.ix_(bottom, [0, 1, 3, 4])] = vec[2:]
        v[5, 2] = 1.0  # dominant: bottom scale coordinate
        v[2, 5] = 1.0  # sub-dominant: top scale coordinate
        self._dtype = dtype
        self._lam_dom = np.array([lam[0], lam[1], 1.0], dtype=dtype)
        self._lam_sub = np.array([lam[2], lam[3], 1.0], dtype=dtype)
        # E_k = Lambda_sub^k Y Lambda_dom^-k: entry (i, j) is Y_ij times this ratio to the k
        self._ratio = self._lam_sub[:, None] / self._lam_dom[None, :]
        self._v_inv = np.linalg.inv(v)
        self._vt_dom, self._vb_dom = v[:3, :3], v[3:, :3]
        self._vt_sub, self._vb_sub = v[:3, 3:], v[3:, 3:]
        return True

    def segment(self, state: ErrorState, start: int, steps: int) -> Segment:
        """The predicted error over path steps ``start`` to ``start + steps`` from ``state``."""
        if not self.closed_form:
            raise ValueError("the heading block has no closed form here: step the propagator instead")
        steps = min(steps, self.n - start)
        parts = []
        while True:
            part = self._block(state, start, min(steps, MAX_SEGMENT_STEPS))
            parts.append(part)
            steps -= len(part.radius) - 1
            start += len(part.radius) - 1
            if steps <= 0:
                break
            state = part.state(len(part.radius) - 1)
        if len(parts) == 1:
            return parts[0]
        return Segment(
            start=parts[0].start, steps_since_fix=parts[0].steps_since_fix,
            **{name: np.concatenate([getattr(parts[0], name)] + [getattr(p, name)[1:] for p in parts[1:]])
               for name in ("ppp", "pxz", "pzz", "bias", "radius")})

    def _block(self, state: ErrorState, start: int, steps: int) -> Segment:
        p0 = state.p
        # heading block: P_k = N_k D_k^-1 with the dominant modes divided out
        w = self._v_inv @ np.vstack([p0[_Z, _Z], np.eye(3)])
        w_dom = w[:3]
        y = w[3:] @ np.linalg.inv(w_dom)
        e = _powers(self._ratio, steps + 1) * y[None]
        n_k = self._vt_dom[None] + self._vt_sub[None] @ e
        d_k = self._vb_dom[None] + self._vb_sub[None] @ e
        d_inv = _inv3(d_k)
        pzz = np.asarray((n_k @ d_inv).real, dtype=np.float64)
        pzz = 0.5 * (pzz + np.swapaxes(pzz, 1, 2))
        # the compass update after each step's predict
        fz = self._fz
        pred = pzz[:-1] * fz[None, :, None] * fz[None, None, :] + self._qz[None]
        ph = pred @ self._h  # (L, 3)
        s_k = ph @ self._h + self._r
        a_k = np.eye(3)[None] - self._h[None, :, None] * (ph / s_k[:, None])[:, None, :]
        idx = slice(start, start + steps)
        g, qpz = self._g[idx], self._qpz[idx]
        gp = g @ pzz[:-1]
        c_k = ((gp * fz[None, None, :]) + qpz) @ a_k
        # cross-covariance: Y_{k+1} = Y_k Lambda_dom^-1 + C_k D~_{k+1}, X_k = Y_k D~_k^-1
        u_k = c_k @ d_k[1:]
        y_k = np.empty((steps + 1, 2, 3), dtype=self._dtype)
        y_k[0] = p0[_P, _Z] @ d_k[0]
        for m in range(3):
            pole = 1.0 / self._lam_dom[m]
            out, _ = lfilter([1.0], [1.0, -pole], u_k[:, :, m], axis=0, zi=(pole * y_k[0, :, m])[None, :])
            y_k[1:, :, m] = out
        pxz = np.asarray((y_k @ d_inv).real, dtype=np.float64)
        # position block and eq. 4 bias: sums over the steps
        x_prev = pxz[:-1]
        m_vec = ((x_prev + gp) * fz[None, None, :] + qpz) @ self._h  # (L, 2): P^- h, position rows
        gx = g @ np.swapaxes(x_prev, 1, 2)
        dppp = (gx + np.swapaxes(gx, 1, 2) + gp @ np.swapaxes(g, 1, 2) + self._qpp[idx]
                - m_vec[:, :, None] * m_vec[:, None, :] / s_k[:, None, None])
        ppp = np.empty((steps + 1, 2, 2))
        ppp[0] = p0[_P, _P]
        np.cumsum(dppp, axis=0, out=ppp[1:])
        ppp[1:] += p0[_P, _P]
        shrink = np.exp(-pzz[1:, 0, 0] / 2.0) - 1.0  # heading variance after each step's update
        bias = np.empty((steps + 1, 2))
        bias[0] = state.bias
        np.cumsum(self._run[idx] * shrink[:, None], axis=0, out=bias[1:])
        bias[1:] += bias[0]
        return Segment(start=start, ppp=ppp, pxz=pxz, pzz=pzz, bias=bias, radius=radius_of(ppp, bias),
                       steps_since_fix=state.steps_since_fix)


def _powers(ratio: npt.NDArray[np.inexact[Any]], count: int, block: int = 256) -> npt.NDArray[np.inexact[Any]]:
    """``ratio ** k`` elementwise for k = 0 .. count-1, as products of two table look-ups
    (a power per element would cost most of a segment)."""
    with np.errstate(under="ignore"):
        low = np.power(ratio[None], np.arange(block)[:, None, None])
        high = np.power((ratio**block)[None], np.arange(-(-count // block))[:, None, None])
        out = high[:, None] * low[None]
    return np.asarray(out.reshape(-1, *ratio.shape)[:count])


def _inv3(a: npt.NDArray[np.inexact[Any]]) -> npt.NDArray[np.inexact[Any]]:
    """Inverses of a stack of 3x3 matrices by cofactors (numpy's batched inverse is 20 times slower)."""
    c00 = a[:, 1, 1] * a[:, 2, 2] - a[:, 1, 2] * a[:, 2, 1]
    c01 = a[:, 1, 2] * a[:, 2, 0] - a[:, 1, 0] * a[:, 2, 2]
    c02 = a[:, 1, 0] * a[:, 2, 1] - a[:, 1, 1] * a[:, 2, 0]
    det = a[:, 0, 0] * c00 + a[:, 0, 1] * c01 + a[:, 0, 2] * c02
    out = np.empty_like(a)
    out[:, 0, 0] = c00
    out[:, 1, 0] = c01
    out[:, 2, 0] = c02
    out[:, 0, 1] = a[:, 0, 2] * a[:, 2, 1] - a[:, 0, 1] * a[:, 2, 2]
    out[:, 1, 1] = a[:, 0, 0] * a[:, 2, 2] - a[:, 0, 2] * a[:, 2, 0]
    out[:, 2, 1] = a[:, 0, 1] * a[:, 2, 0] - a[:, 0, 0] * a[:, 2, 1]
    out[:, 0, 2] = a[:, 0, 1] * a[:, 1, 2] - a[:, 0, 2] * a[:, 1, 1]
    out[:, 1, 2] = a[:, 0, 2] * a[:, 1, 0] - a[:, 0, 0] * a[:, 1, 2]
    out[:, 2, 2] = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    out /= det[:, None, None]
    return out
