"""The planner's predicted error over a run of filter steps between fixes, compiled.

The planner's error model (``prediction``) is the filter's linearised
covariance recursion along the nominal path: predict with the path's
Jacobians, then a scalar compass update, plus the eq. 4 bias the heading
variance left after each update causes. Algorithm 1 (``planning.beacons``)
runs it from each fix to the next, and the coverage target's search runs
Algorithm 1 a dozen times per plan, over a day-long sweep of 10^4 to 10^5
steps each time.

Stepped in numpy, each 5x5 product of a step costs more in call overhead
than in arithmetic (some 15 us a step: ``prediction.ErrorPropagator``, kept
as the reference the tests hold this module to). An earlier version solved
the heading block's time-invariant Riccati recursion in closed form (in the
eigenbasis of its linear fractional map) and the position block by
cumulative sums; it took some 2 us a step in blocks of numpy arrays. The
same recursion compiled (numba) takes a fraction of that, has none of the
closed form's preconditions (it runs without a compass too) and is the
recursion itself rather than a derivation of it.

This module imports numba (0.4 s): the gateway, which reads plans but never
predicts, does not import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from gateway.nav import models
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray

# Radius containing 95 % of a 2-D Gaussian, in units of its largest sigma
# (sqrt of the chi-square 95 % quantile with 2 degrees of freedom).
CONFIDENCE_95_2D = math.sqrt(5.991464547107979)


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


def step_matrices(params: FilterParams, theta: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The filter's state Jacobian ``F`` and process noise ``Q`` of every step of a nominal path
    (headings ``theta``, inputs ``u``): the nominal states are known in advance."""
    s = np.zeros((len(u), models.STATE_DIM))
    s[:, models.THETA] = theta[:-1]
    f, g = models.motion_jacobians(s, u, params.bias_decay)
    q = g @ np.diag([params.sigma_d**2, params.sigma_omega**2]) @ np.swapaxes(g, -1, -2)
    q[:, models.BIAS, models.BIAS] += params.bias_process_var
    return np.ascontiguousarray(f), np.ascontiguousarray(q)


@dataclass(frozen=True, slots=True)
class Segment:
    """Every step of a run: ``index 0`` is the state given, ``i`` the state after ``i`` steps."""

    start: int  # path step of index 0
    p: FloatArray  # (L+1, 5, 5) covariance
    bias: FloatArray  # (L+1, 2) eq. 4 dead-reckoning bias
    radius: FloatArray  # (L+1,)
    steps_since_fix: int  # at index 0

    def state(self, i: int) -> ErrorState:
        return ErrorState(self.p[i].copy(), (float(self.bias[i, 0]), float(self.bias[i, 1])),
                          self.steps_since_fix + i)


class SegmentPredictor:
    """The predicted error along one nominal path (headings ``theta``, inputs ``u``), any run of it.

    ``use_compass=False`` leaves the compass out: the heading error then grows
    as a random walk, and the eq. 4 bias uses ``i sigma_w^2`` for the
    heading variance ``i`` steps after the last fix.
    """

    def __init__(self, params: FilterParams, theta: FloatArray, u: FloatArray, use_compass: bool = True) -> None:
        self.n = len(u)
        self._f, self._q = step_matrices(params, theta, u)
        heading = theta[:-1] + u[:, 1]  # turn first, then step: the heading the step moves along
        self._run = np.ascontiguousarray(np.column_stack([u[:, 0] * np.cos(heading), u[:, 0] * np.sin(heading)]))
        self._r_compass = params.sigma_compass**2
        self._sigma_omega2 = params.sigma_omega**2
        self._use_compass = use_compass

    def segment(self, state: ErrorState, start: int, steps: int) -> Segment:
        """The predicted error over path steps ``start`` to ``start + steps`` from ``state``."""
        if not 0 <= start <= self.n:
            raise ValueError(f"start {start} is not a step of the path (0 to {self.n})")
        steps = max(min(steps, self.n - start), 0)
        p, bias, radius = _run(self._f, self._q, self._run, self._r_compass, self._use_compass,
                               self._sigma_omega2, np.ascontiguousarray(state.p, dtype=np.float64),
                               float(state.bias[0]), float(state.bias[1]), state.steps_since_fix, start, steps)
        return Segment(start, p, bias, radius, state.steps_since_fix)


_TH, _BIAS, _N = models.THETA, models.BIAS, models.STATE_DIM


@numba.njit(cache=True)
def _run(f_all: FloatArray, q_all: FloatArray, run: FloatArray, r_compass: float, use_compass: bool,
         sigma_omega2: float, p0: FloatArray, bias_x: float, bias_y: float, since_fix: int, start: int,
         steps: int) -> tuple[FloatArray, FloatArray, FloatArray]:  # pragma: no cover (compiled)
    """``ErrorPropagator.step`` ``steps`` times from step ``start``: covariance, bias and radius after each."""
    p_out = np.empty((steps + 1, _N, _N))
    bias = np.empty((steps + 1, 2))
    radius = np.empty(steps + 1)
    p = p0.copy()
    fp = np.empty((_N, _N))
    ph = np.empty(_N)
    p_out[0] = p
    bias[0, 0], bias[0, 1] = bias_x, bias_y
    radius[0] = _radius(p, bias_x, bias_y)
    for i in range(steps):
        k = start + i
        predict_step(f_all[k], q_all[k], p, fp)
        if use_compass:
            compass_update(p, ph, r_compass)
            heading_var = p[_TH, _TH]
        else:
            heading_var = (since_fix + i + 1) * sigma_omega2
        shrink = math.exp(-heading_var / 2.0) - 1.0
        bias_x += run[k, 0] * shrink
        bias_y += run[k, 1] * shrink
        p_out[i + 1] = p
        bias[i + 1, 0], bias[i + 1, 1] = bias_x, bias_y
        radius[i + 1] = _radius(p, bias_x, bias_y)
    return p_out, bias, radius


@numba.njit(cache=True)
def predict_step(f: FloatArray, q: FloatArray, p: FloatArray, fp: FloatArray) -> None:  # pragma: no cover
    """``p = f p f^T + q`` in place (``fp`` a 5x5 scratch), written out: through BLAS a 5x5 product
    costs more in the call than in arithmetic."""
    for a in range(_N):
        for b in range(_N):
            acc = 0.0
            for c in range(_N):
                acc += f[a, c] * p[c, b]
            fp[a, b] = acc
    for a in range(_N):
        for b in range(_N):
            acc = q[a, b]
            for c in range(_N):
                acc += fp[a, c] * f[b, c]
            p[a, b] = acc


@numba.njit(cache=True)
def compass_update(p: FloatArray, ph: FloatArray, r_compass: float) -> float:  # pragma: no cover (compiled)
    """The compass's scalar update of ``p`` in place (``h = e_theta + e_bias``); leaves ``P h`` (before
    the update) in ``ph`` and returns the innovation variance, from which the caller has the gain."""
    for a in range(_N):
        ph[a] = p[a, _TH] + p[a, _BIAS]
    s = ph[_TH] + ph[_BIAS] + r_compass
    for a in range(_N):
        for b in range(_N):
            p[a, b] -= ph[a] * (ph[b] / s)
    return float(s)


@numba.njit(cache=True)
def _radius(p: FloatArray, bias_x: float, bias_y: float) -> float:  # pragma: no cover (compiled)
    a, b, c = p[0, 0], p[0, 1], p[1, 1]
    lam = 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)
    return math.hypot(bias_x, bias_y) + CONFIDENCE_95_2D * math.sqrt(max(lam, 0.0))
