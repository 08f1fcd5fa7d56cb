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
from gateway.nav.usbl_kernel import polar_noise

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


@dataclass(frozen=True, slots=True)
class StepModel:
    """What the filter's ``F`` and ``Q`` of each step of a nominal path come from (``predict_step``):
    the nominal states are known in advance, so a compiled recursion builds them as it goes
    instead of holding two 5x5 matrices a step (100 MB for a week-long sweep)."""

    # (n,) cosine and sine of the heading each step moves along (turn first, then step), once per
    # path: a planner runs the recursions a dozen times on one path, and they were a third of a step
    cos: FloatArray
    sin: FloatArray
    distance: FloatArray  # (n,)
    noise: FloatArray  # [bias_decay, sigma_d^2, sigma_omega^2, bias_process_var]

    @staticmethod
    def of(params: FilterParams, theta: FloatArray, u: FloatArray) -> StepModel:
        heading = np.ascontiguousarray(theta[:-1] + u[:, 1])
        return StepModel(*cos_sin(heading), np.ascontiguousarray(u[:, 0], dtype=np.float64),
                         np.array([params.bias_decay, params.sigma_d**2, params.sigma_omega**2,
                                   params.bias_process_var]))


@dataclass(frozen=True, slots=True)
class Segment:
    """Every step of a run: ``index 0`` is the state given, ``i`` the state after ``i`` steps.

    The covariance is kept every ``every`` steps (``covariance[c]`` at index ``c * every``):
    Algorithm 1 needs the radius of every step but the covariance of one, and writing 25
    numbers a step cost more than computing them. ``state(i)`` runs the steps again from
    the checkpoint before ``i``: the same recursion from the same state, so the same numbers.
    """

    start: int  # path step of index 0
    bias: FloatArray  # (L+1, 2) eq. 4 dead-reckoning bias
    radius: FloatArray  # (L+1,)
    first: ErrorState  # index 0
    last: FloatArray  # (5, 5) the covariance at index L
    covariance: FloatArray  # (L // every + 1, 5, 5) the covariance at every ``every``-th index
    every: int
    predictor: SegmentPredictor

    def state(self, i: int) -> ErrorState:
        if not 0 <= i < len(self.radius):
            raise IndexError(f"step {i} of a run of {len(self.radius) - 1}")
        bias = (float(self.bias[i, 0]), float(self.bias[i, 1]))
        c, rest = divmod(i, self.every)
        if i == len(self.radius) - 1:
            p = self.last
        elif rest == 0:
            p = self.covariance[c]
        else:  # the covariance alone is read, and it depends on neither the bias nor the steps since the fix
            checkpoint = ErrorState(self.covariance[c], (0.0, 0.0), 0)
            p = self.predictor.segment(checkpoint, self.start + c * self.every, rest).last
        return ErrorState(p.copy(), bias, self.first.steps_since_fix + i)


# Steps between the covariances a run keeps: ``Segment.state`` runs at most this many again.
CHECKPOINT_STEPS = 64


class SegmentPredictor:
    """The predicted error along one nominal path (headings ``theta``, inputs ``u``), any run of it.

    ``use_compass=False`` leaves the compass out: the heading error then grows
    as a random walk, and the eq. 4 bias uses ``i sigma_w^2`` for the
    heading variance ``i`` steps after the last fix. ``model`` is the path's ``StepModel``
    when the caller has it (a planner walks one path a dozen times).
    """

    def __init__(self, params: FilterParams, theta: FloatArray, u: FloatArray, use_compass: bool = True,
                 model: StepModel | None = None) -> None:
        self.n = len(u)
        self._steps = StepModel.of(params, theta, u) if model is None else model
        self._r_compass = params.sigma_compass**2
        self._sigma_omega2 = params.sigma_omega**2
        self._use_compass = use_compass

    def segment(self, state: ErrorState, start: int, steps: int, every: int = CHECKPOINT_STEPS,
                stop_at: float = math.inf) -> Segment:
        """The predicted error over path steps ``start`` to ``start + steps`` from ``state``, the
        covariance kept every ``every`` steps; it stops early after the first step whose radius
        reaches ``stop_at``."""
        if not 0 <= start <= self.n:
            raise ValueError(f"start {start} is not a step of the path (0 to {self.n})")
        if every < 1:
            raise ValueError(f"every is {every}, must be at least 1")
        steps = max(min(steps, self.n - start), 0)
        m = self._steps
        p, last, bias, radius = _run(m.cos, m.sin, m.distance, m.noise, self._r_compass, self._use_compass,
                                     self._sigma_omega2, np.ascontiguousarray(state.p, dtype=np.float64),
                                     float(state.bias[0]), float(state.bias[1]), state.steps_since_fix, start,
                                     steps, every, stop_at)
        return Segment(start, bias, radius, state, last, p, every, self)


_X, _Y, _TH, _BIAS, _SCALE, _N = models.X, models.Y, models.THETA, models.BIAS, models.SCALE, models.STATE_DIM


@numba.njit(cache=True)
def _run(cos: FloatArray, sin: FloatArray, distance: FloatArray, noise: FloatArray, r_compass: float, use_compass: bool,
         sigma_omega2: float, p0: FloatArray, bias_x: float, bias_y: float, since_fix: int, start: int, steps: int,
         every: int, stop_at: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:  # pragma: no cover
    """``ErrorPropagator.step`` ``steps`` times from step ``start``, or until the radius reaches
    ``stop_at``: the covariance at every ``every``-th index, the covariance after the last step,
    and the bias and radius after each."""
    p_out = np.empty((steps // every + 1, _N, _N))
    bias = np.empty((steps + 1, 2))
    radius = np.empty(steps + 1)
    p = p0.copy()
    ph = np.empty(_N)
    p_out[0] = p
    bias[0, 0], bias[0, 1] = bias_x, bias_y
    radius[0] = _radius(p, bias_x, bias_y)
    done = steps
    for i in range(steps):
        k = start + i
        predict_step(cos[k], sin[k], distance[k], noise, p)
        if use_compass:
            compass_update(p, ph, r_compass)
            heading_var = p[_TH, _TH]
        else:
            heading_var = (since_fix + i + 1) * sigma_omega2
        shrink = math.exp(-heading_var / 2.0) - 1.0
        bias_x += distance[k] * cos[k] * shrink
        bias_y += distance[k] * sin[k] * shrink
        if (i + 1) % every == 0:
            p_out[(i + 1) // every] = p
        bias[i + 1, 0], bias[i + 1, 1] = bias_x, bias_y
        radius[i + 1] = _radius(p, bias_x, bias_y)
        if radius[i + 1] >= stop_at:
            done = i + 1
            break
    return p_out[:done // every + 1], p, bias[:done + 1], radius[:done + 1]


@numba.njit(cache=True)
def cos_sin(heading: FloatArray) -> tuple[FloatArray, FloatArray]:  # pragma: no cover (compiled)
    """The cosine and sine of each heading, by the compiled code's own ``math.cos`` (numpy's may differ
    in the last bit: the recursions stay what they were when they took them step by step)."""
    c, s = np.empty_like(heading), np.empty_like(heading)
    for k in range(heading.shape[0]):
        c[k], s[k] = math.cos(heading[k]), math.sin(heading[k])
    return c, s


@numba.njit(cache=True, inline="always")
def position_terms(c: float, sn: float, d: float) -> tuple[float, float, float, float]:  # pragma: no cover
    """``F``'s position rows' heading and scale terms for a step of distance ``d`` along heading cosine
    ``c``, sine ``sn``: ``(x, theta)``, ``(y, theta)``, ``(x, scale)``, ``(y, scale)``."""
    return -d * sn, d * c, d * c, d * sn


@numba.njit(cache=True)
def predict_step(c: float, sn: float, d: float, noise: FloatArray, p: FloatArray) -> None:  # pragma: no cover
    """``p = F p F^T + Q`` in place for one step at the nominal state (heading cosine ``c``, sine ``sn``,
    distance ``d``): ``models.motion_jacobians`` with no scale error, and ``Q = G diag(sigma_d^2,
    sigma_w^2) G^T`` plus the bias's process noise.

    ``F`` is the identity but for the position rows' heading and scale columns and the bias's decay,
    so only those terms are summed; and ``p`` is symmetric, so its upper triangle is computed from
    its upper triangle and mirrored: a small part of a full product's work, for a step the planner
    takes millions of times a plan (a full product also left ``p`` asymmetric in its last bits).
    """
    decay, sd2, so2, bias_q = noise[0], noise[1], noise[2], noise[3]
    xt, yt, xs, ys = position_terms(c, sn, d)
    # (F p)'s position rows, from p's upper triangle; its heading and scale rows are p's, its bias
    # row p's times the decay
    x_x = (p[_X, _X] + xt * p[_X, _TH]) + xs * p[_X, _SCALE]
    x_y = (p[_X, _Y] + xt * p[_Y, _TH]) + xs * p[_Y, _SCALE]
    x_th = (p[_X, _TH] + xt * p[_TH, _TH]) + xs * p[_TH, _SCALE]
    x_bias = (p[_X, _BIAS] + xt * p[_TH, _BIAS]) + xs * p[_BIAS, _SCALE]
    x_scale = (p[_X, _SCALE] + xt * p[_TH, _SCALE]) + xs * p[_SCALE, _SCALE]
    y_y = (p[_Y, _Y] + yt * p[_Y, _TH]) + ys * p[_Y, _SCALE]
    y_th = (p[_Y, _TH] + yt * p[_TH, _TH]) + ys * p[_TH, _SCALE]
    y_bias = (p[_Y, _BIAS] + yt * p[_TH, _BIAS]) + ys * p[_BIAS, _SCALE]
    y_scale = (p[_Y, _SCALE] + yt * p[_TH, _SCALE]) + ys * p[_SCALE, _SCALE]
    # G's columns: the distance noise along the heading, the turn noise across it (and on the heading)
    turn = so2 * d * d
    p[_X, _X] = ((sd2 * c * c + turn * sn * sn + x_x) + x_th * xt) + x_scale * xs
    p[_X, _Y] = (((sd2 - turn) * c * sn + x_y) + x_th * yt) + x_scale * ys
    p[_Y, _Y] = ((sd2 * sn * sn + turn * c * c + y_y) + y_th * yt) + y_scale * ys
    p[_X, _TH] = -so2 * d * sn + x_th
    p[_Y, _TH] = so2 * d * c + y_th
    p[_X, _BIAS], p[_Y, _BIAS] = x_bias * decay, y_bias * decay
    p[_X, _SCALE], p[_Y, _SCALE] = x_scale, y_scale
    p[_TH, _TH] += so2
    p[_TH, _BIAS] *= decay
    p[_BIAS, _BIAS] = bias_q + (decay * p[_BIAS, _BIAS]) * decay
    p[_BIAS, _SCALE] *= decay
    _mirror(p)


@numba.njit(cache=True, inline="always")
def _mirror(p: FloatArray) -> None:  # pragma: no cover (compiled)
    """``p``'s upper triangle copied below its diagonal."""
    for a in range(_N):
        for b in range(a + 1, _N):
            p[b, a] = p[a, b]


@numba.njit(cache=True)
def compass_update(p: FloatArray, ph: FloatArray, r_compass: float) -> float:  # pragma: no cover (compiled)
    """The compass's scalar update of ``p`` (symmetric) in place (``h = e_theta + e_bias``); leaves
    ``P h`` (before the update) in ``ph`` and returns the innovation variance, from which the
    caller has the gain. The upper triangle is updated and mirrored."""
    for a in range(_N):
        ph[a] = p[a, _TH] + p[a, _BIAS]
    s = ph[_TH] + ph[_BIAS] + r_compass
    for b in range(_N):
        gain = ph[b] / s
        for a in range(b + 1):
            p[a, b] -= ph[a] * gain
    _mirror(p)
    return float(s)


def fix_reset(p: FloatArray, slant: float, dz: float, d_max: float, params: FilterParams) -> FloatArray:
    """What a beacon pass at ``slant`` range leaves of ``p``: ``prediction.after_fix`` of
    ``fix_covariance`` and ``pass_heading_variance`` (the numpy reference), compiled. Algorithm 1
    takes one at every beacon it places, and the reference's small numpy calls were a quarter
    of its walk."""
    chord = max(2.0 * models.horizontal_reach(d_max, dz), 2.0)
    return _fix_reset(np.ascontiguousarray(p, dtype=np.float64), float(slant), float(dz), chord,
                      params.usbl.vector())


@numba.njit(cache=True)
def _fix_reset(p: FloatArray, slant: float, dz: float, chord: float,
               usbl: FloatArray) -> FloatArray:  # pragma: no cover (compiled)
    """``P - P H^T (H P H^T + R)^-1 H P`` with ``H`` the position and heading rows and ``R`` the fix's
    worst-axis variance on both position axes (``prediction.fix_covariance``: eq. 9 at azimuth 0) and
    the pass's heading variance; ``H P H^T + R`` factored as ``L D L^T``, so the update is a sum of
    three symmetric rank-one terms."""
    r = np.empty((2, 2))
    horiz = polar_noise(slant, 0.0, dz, usbl, r)
    var = max(r[0, 0], r[1, 1] * horiz * horiz)
    heading_var = 2.0 * var / (chord * chord)
    s00, s10, s20 = p[_X, _X] + var, p[_Y, _X], p[_TH, _X]
    s11, s21, s22 = p[_Y, _Y] + var, p[_TH, _Y], p[_TH, _TH] + heading_var
    d0 = s00
    l10, l20 = s10 / d0, s20 / d0
    d1 = s11 - l10 * s10
    l21 = (s21 - l20 * s10) / d1
    d2 = s22 - l20 * s20 - l21 * (s21 - l20 * s10)
    w = np.empty((3, _N))  # L^-1 H P
    for j in range(_N):
        w[0, j] = p[_X, j]
        w[1, j] = p[_Y, j] - l10 * w[0, j]
        w[2, j] = p[_TH, j] - l20 * w[0, j] - l21 * w[1, j]
    out = np.empty((_N, _N))
    for i in range(_N):
        for j in range(i, _N):
            out[i, j] = p[i, j] - (w[0, i] * w[0, j] / d0 + w[1, i] * w[1, j] / d1 + w[2, i] * w[2, j] / d2)
    _mirror(out)
    return out


@numba.njit(cache=True)
def _radius(p: FloatArray, bias_x: float, bias_y: float) -> float:  # pragma: no cover (compiled)
    a, b, c = p[0, 0], p[0, 1], p[1, 1]
    half = 0.5 * (a - c)
    lam = 0.5 * (a + c) + math.sqrt(half * half + b * b)
    return math.sqrt(bias_x * bias_x + bias_y * bias_y) + CONFIDENCE_95_2D * math.sqrt(max(lam, 0.0))
