"""``BatchedNavFilter``'s predict and updates compiled, one loop over runs.

The numpy form of the batched filter (``gateway.nav.batched``) spends more
in dispatch than in arithmetic: a step of 500 runs makes some hundred numpy
calls on 5x5 blocks, a progressive fix up to eight times that, and a 40-beacon
mission takes a fix per run and step. Compiled, each run's 5x5 algebra is a
few hundred flops in registers. The maths is ``batched``'s, written for one
run and in the same order of operations, so the two agree to round-off (the
tests hold both to filterpy to 1e-9 and to each other).

What the kernels do not do is repair a covariance that is not positive
definite: ``batched`` repairs every run of the call's batch at once (LAPACK's
eigen-decomposition) and counts it once per factorisation. A kernel writes
into copies and reports any factor it could not take; the caller then runs
the numpy form on the untouched state, so the repair and its count are
exactly the numpy form's. A kernel checks every covariance a run passes
through, a superset of what the numpy form factorises: a false alarm only
costs the numpy form's time.

This module imports numba (0.4 s), and ``batched`` imports it only where it
runs a kernel: the command line's parser imports the Monte Carlo (for its
bounds), and the gateway, which never evaluates, does not load numba.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from gateway.nav import models
from gateway.nav.models import FloatArray
from gateway.nav.usbl_kernel import polar_noise

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

_X, _Y, _TH, _BIAS, _SCALE, _N = models.X, models.Y, models.THETA, models.BIAS, models.SCALE, models.STATE_DIM
_TWO_PI = models.TWO_PI
_MOVING = 3  # the Cholesky columns that move x, y and heading (batched's)
_MAX_SPLITS = models.MAX_UPDATE_SPLITS

# The forms of a USBL fix (batched.update_usbl's order of decision).
POLAR, OFFSET, RANGE = 0, 1, 2


@numba.njit(cache=True)
def _wrap(a: float) -> float:  # pragma: no cover
    """``models.wrap_angle`` for one angle."""
    return a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)


@numba.njit(cache=True, error_model="numpy")
def factor(p: FloatArray, low: FloatArray, root_scale: float) -> bool:  # pragma: no cover
    """Lower factor of ``root_scale^2 P`` into ``low`` (5x5, upper triangle left alone): ``batched._cholesky``'s
    recurrence. False when a pivot is not positive (``low`` is then partial)."""
    for j in range(_N):
        pivot = p[j, j]
        for k in range(j):
            pivot -= low[j, k] * low[j, k]
        if not pivot > 0.0:
            return False
        d = math.sqrt(pivot)
        low[j, j] = d
        r = 1.0 / d
        for i in range(j + 1, _N):
            v = p[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v * r
    for j in range(_N):
        for i in range(j, _N):
            low[i, j] *= root_scale
    return True


@numba.njit(cache=True, error_model="numpy")
def predict(x: FloatArray, p: FloatArray, d_in: FloatArray, omega: FloatArray, input_scale: FloatArray,
            wm: FloatArray, wc: FloatArray, root_scale: float, decay: float, frac: float, sigma_d: float,
            sigma_omega: float, q_bias: float, x_out: FloatArray, p_out: FloatArray) -> bool:  # pragma: no cover
    """``BatchedNavFilter.predict`` on run-last ``x (5, R)`` and ``p (5, 5, R)`` into ``x_out``, ``p_out``.

    False if a covariance has no factor (the outputs are then incomplete)."""
    low = np.zeros((_N, _N))
    pr = np.empty((_N, _N))
    fx = np.empty(11)
    fy = np.empty(11)
    cs = np.empty(11)
    sn = np.empty(11)
    res = np.empty((3, 11))
    head = np.empty(2 * _MOVING + 1)
    var_w = sigma_omega * sigma_omega * frac
    w = wc[1]
    for r in range(x.shape[1]):
        for i in range(_N):
            for j in range(_N):
                pr[i, j] = p[i, j, r]
        if not factor(pr, low, root_scale):
            return False
        xx, xy, xt, xb, xk = x[_X, r], x[_Y, r], x[_TH, r], x[_BIAS, r], x[_SCALE, r]
        u0 = d_in[r]
        turned = xt + omega[r]
        cos_c, sin_c = math.cos(turned), math.sin(turned)
        # sigma points in filterpy's order: mean, x + L[:, k], x - L[:, k]; only k < 3 turn the heading
        cs[0], sn[0] = cos_c, sin_c
        for k in range(_MOVING, _N):
            cs[1 + k] = cs[6 + k] = cos_c
            sn[1 + k] = sn[6 + k] = sin_c
        for k in range(_MOVING):
            cos_d, sin_d = math.cos(low[_TH, k]), math.sin(low[_TH, k])
            cc, ss = cos_c * cos_d, sin_c * sin_d
            sc, cs_ = sin_c * cos_d, cos_c * sin_d
            cs[1 + k] = cc - ss
            cs[6 + k] = cc + ss
            sn[1 + k] = sc + cs_
            sn[6 + k] = sc - cs_
        fx[0] = u0 * (1.0 + xk) * cs[0] + xx
        fy[0] = u0 * (1.0 + xk) * sn[0] + xy
        for k in range(_N):
            plus = u0 * (1.0 + (xk + low[_SCALE, k]))
            minus = u0 * (1.0 + (xk - low[_SCALE, k]))
            fx[1 + k] = plus * cs[1 + k] + xx
            fy[1 + k] = plus * sn[1 + k] + xy
            fx[6 + k] = minus * cs[6 + k] + xx
            fy[6 + k] = minus * sn[6 + k] + xy
        fx[1] += low[_X, 0]
        fx[6] -= low[_X, 0]
        for k in range(2):
            fy[1 + k] += low[_Y, k]
            fy[6 + k] -= low[_Y, k]
        mx = my = mc = ms = 0.0
        for s in range(11):
            mx += wm[s] * fx[s]
            my += wm[s] * fy[s]
            mc += wm[s] * cs[s]
            ms += wm[s] * sn[s]
        theta = math.atan2(ms, mc)
        x_out[_X, r], x_out[_Y, r], x_out[_TH, r] = mx, my, theta
        x_out[_BIAS, r] = xb * decay
        x_out[_SCALE, r] = xk
        for s in range(11):
            res[_X, s] = fx[s] - mx
            res[_Y, s] = fy[s] - my
        h0 = turned - theta
        head[0] = _wrap(h0)
        for k in range(_MOVING):
            head[1 + k] = _wrap(h0 + low[_TH, k])
            head[1 + _MOVING + k] = _wrap(h0 - low[_TH, k])
        res[_TH, 0] = res[_TH, 4] = res[_TH, 5] = res[_TH, 9] = res[_TH, 10] = head[0]
        for k in range(_MOVING):
            res[_TH, 1 + k] = head[1 + k]
            res[_TH, 6 + k] = head[1 + _MOVING + k]
        # G Q_u G^T (batched._process_noise) on the turned heading
        m = 1.0 + xk
        dd = u0 * m
        sd = sigma_d * input_scale[r] * m
        var_d = sd * sd * frac
        dw = var_w * dd
        dwd = dw * dd
        q_xx = var_d * (cos_c * cos_c) + dwd * (sin_c * sin_c)
        q_yy = var_d * (sin_c * sin_c) + dwd * (cos_c * cos_c)
        q_xy = (var_d - dwd) * cos_c * sin_c
        q_xt = -dw * sin_c
        q_yt = dw * cos_c
        for i in range(3):
            for j in range(i, 3):
                acc = 0.0
                for s in range(11):
                    acc += wc[s] * (res[i, s] * res[j, s])
                p_out[i, j, r] = acc
        p_out[_X, _X, r] += q_xx
        p_out[_X, _Y, r] += q_xy
        p_out[_X, _TH, r] += q_xt
        p_out[_Y, _Y, r] += q_yy
        p_out[_Y, _TH, r] += q_yt
        p_out[_TH, _TH, r] += var_w
        for i in range(3):
            for j in range(i + 1, 3):
                p_out[j, i, r] = p_out[i, j, r]
        # bias and scale residuals are decay * (+-L[BIAS, k]) and +-L[SCALE, k]
        for i in range(3):
            cb = ck = 0.0
            for k in range(_N):
                half = res[i, 1 + k] - res[i, 6 + k]
                cb += half * low[_BIAS, k]
                ck += half * low[_SCALE, k]
            p_out[i, _BIAS, r] = p_out[_BIAS, i, r] = (w * decay) * cb
            p_out[i, _SCALE, r] = p_out[_SCALE, i, r] = w * ck
        p_out[_BIAS, _BIAS, r] = decay * decay * p[_BIAS, _BIAS, r] + q_bias
        p_out[_BIAS, _SCALE, r] = p_out[_SCALE, _BIAS, r] = decay * p[_BIAS, _SCALE, r]
        p_out[_SCALE, _SCALE, r] = p[_SCALE, _SCALE, r]
    return True


@numba.njit(cache=True)
def update_compass(x: FloatArray, p: FloatArray, heading: FloatArray, mask: BoolArray, r_compass: float,
                   gate: float, accepted: BoolArray, d2: FloatArray) -> None:  # pragma: no cover
    """``BatchedNavFilter.update_compass`` in place: the Kalman update of ``theta + b``."""
    ph = np.empty(_N)
    for r in range(x.shape[1]):
        for i in range(_N):
            ph[i] = p[i, _TH, r] + p[i, _BIAS, r]
        s = ph[_TH] + ph[_BIAS] + r_compass
        innovation = _wrap(heading[r] - x[_TH, r] - x[_BIAS, r])
        d2[r] = innovation * innovation / s
        ok = mask[r] and d2[r] <= gate
        accepted[r] = ok
        if not ok:
            continue
        for i in range(_N):
            x[i, r] = x[i, r] + ph[i] / s * innovation
        x[_TH, r] = _wrap(x[_TH, r])
        rs = 1.0 / s
        for i in range(_N):
            for j in range(_N):
                p[i, j, r] = p[i, j, r] - ph[i] * ph[j] * rs


@numba.njit(cache=True, error_model="numpy", inline="always")
def _measure(x: FloatArray, p: FloatArray, low: FloatArray, root_scale: float, form: int, bx: float, by: float,
             dz: float, theta_ref: float, ref0: float, ref1: float, wm_fix: FloatArray, wc_fix: FloatArray,
             h: FloatArray, zp: FloatArray, dzs: FloatArray, cov: FloatArray,
             offsets: FloatArray) -> bool:  # pragma: no cover
    """``batched._measure`` of one run: the unscented transform over the seven distinct sigma points.

    Fills ``zp``, the residuals ``dzs (7, m)``, ``cov (m, m)`` (without noise) and the state residuals
    of the non-central points ``offsets (5, 6)``. False if ``p`` has no factor."""
    if not factor(p, low, root_scale):
        return False
    m = 1 if form == RANGE else 2
    for k in range(_MOVING):
        for i in range(_N):
            offsets[i, k] = low[i, k]
            offsets[i, _MOVING + k] = -low[i, k]
    for s in range(7):
        if s == 0:
            sx, sy, st = x[_X], x[_Y], x[_TH]
        else:
            sx = x[_X] + offsets[_X, s - 1]
            sy = x[_Y] + offsets[_Y, s - 1]
            st = _wrap(x[_TH] + offsets[_TH, s - 1])
            offsets[_TH, s - 1] = _wrap(st - x[_TH])  # filterpy's residual_x
        ddx = bx - sx
        ddy = by - sy
        if form == OFFSET:  # models.usbl_offset_h
            c, sn = math.cos(theta_ref), math.sin(theta_ref)
            turn = _wrap(st - theta_ref)
            h[s, 0] = c * ddx + sn * ddy + ref1 * turn
            h[s, 1] = c * ddy - sn * ddx - ref0 * turn
        else:  # models.usbl_h (its range alone for RANGE)
            h[s, 0] = math.sqrt(ddx * ddx + ddy * ddy + dz * dz)
            h[s, 1] = _wrap(math.atan2(ddy, ddx) - st)
    for a in range(m):
        acc = 0.0
        for s in range(7):
            acc += wm_fix[s] * h[s, a]
        zp[a] = acc
    if form == POLAR:  # the azimuth's mean is circular, its residuals wrapped
        sa = ca = 0.0
        for s in range(7):
            sa += math.sin(h[s, 1]) * wm_fix[s]
            ca += math.cos(h[s, 1]) * wm_fix[s]
        zp[1] = math.atan2(sa, ca)
    for s in range(7):
        for a in range(m):
            dzs[s, a] = h[s, a] - zp[a]
        if form == POLAR:
            dzs[s, 1] = _wrap(dzs[s, 1])
    for a in range(m):
        for b in range(a, m):
            acc = 0.0
            for s in range(7):
                acc += wc_fix[s] * (dzs[s, a] * dzs[s, b])
            cov[a, b] = cov[b, a] = acc
    return True


@numba.njit(cache=True, error_model="numpy", inline="always")
def _inverse(s: FloatArray, m: int, inv: FloatArray) -> None:  # pragma: no cover
    """``batched._inverse`` of one 1x1 or 2x2 matrix."""
    if m == 1:
        inv[0, 0] = 1.0 / s[0, 0]
        return
    rdet = 1.0 / (s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0])
    inv[0, 0] = s[1, 1] * rdet
    inv[1, 1] = s[0, 0] * rdet
    inv[0, 1] = s[0, 1] * -rdet
    inv[1, 0] = s[1, 0] * -rdet


@numba.njit(cache=True, error_model="numpy", inline="always")
def _innovation(z: FloatArray, zp: FloatArray, form: int, v: FloatArray) -> None:  # pragma: no cover
    v[0] = z[0] - zp[0]
    v[1] = z[1] - zp[1]
    if form == POLAR:
        v[1] = _wrap(v[1])


@numba.njit(cache=True, error_model="numpy", inline="always")
def _quadratic(inv: FloatArray, v: FloatArray, m: int) -> float:  # pragma: no cover
    if m == 1:
        return float(v[0] * inv[0, 0] * v[0])
    return float(v[0] * (inv[0, 0] * v[0] + inv[0, 1] * v[1]) + v[1] * (inv[1, 0] * v[0] + inv[1, 1] * v[1]))


@numba.njit(cache=True, error_model="numpy")
def _update(x: FloatArray, p: FloatArray, z: FloatArray, noise: FloatArray, form: int, progressive: bool,
            gate: float, bx: float, by: float, dz: float, theta_ref: float, wm_fix: FloatArray,
            wc_fix: FloatArray, root_scale: float, work: FloatArray) -> tuple[bool, float, bool]:  # pragma: no cover
    """``batched._update`` of one run in place on ``x (5,)``, ``p (5, 5)``: (accepted, d2, every factor taken)."""
    m = 1 if form == RANGE else 2
    low = work[0:5, 0:5]
    h = work[5:12, 0:2]
    dzs = work[5:12, 2:4]
    offsets = work[0:5, 5:11]
    cov = work[12:14, 0:2]
    s_mat = work[12:14, 2:4]
    inv = work[14:16, 0:2]
    r_step = work[14:16, 2:4]
    pxz = work[16:18, 0:5]
    gain = work[18:20, 0:5]
    zp = work[20, 0:2]
    v = work[20, 2:4]
    if not _measure(x, p, low, root_scale, form, bx, by, dz, theta_ref, z[0], z[1], wm_fix, wc_fix, h, zp, dzs,
                    cov, offsets):
        return False, 0.0, False
    _innovation(z, zp, form, v)
    for a in range(m):
        for b in range(m):
            s_mat[a, b] = cov[a, b] + noise[a, b]
    _inverse(s_mat, m, inv)
    d2 = _quadratic(inv, v, m)
    if not d2 <= gate:
        return False, d2, True
    splits = 1
    if progressive:  # batched._update_splits
        _inverse(noise, m, inv)
        ratio = 0.0
        for a in range(m):
            for b in range(m):
                ratio += cov[a, b] * inv[b, a]
        ratio /= m
        splits = int(min(max(math.ceil(math.log2(max(ratio, 1.0))), 1.0), _MAX_SPLITS))
    for a in range(m):
        for b in range(m):
            r_step[a, b] = noise[a, b] * splits
    wc1 = wc_fix[1]
    for step in range(splits):
        if step:
            if not _measure(x, p, low, root_scale, form, bx, by, dz, theta_ref, z[0], z[1], wm_fix, wc_fix, h, zp,
                            dzs, cov, offsets):
                return True, d2, False
            _innovation(z, zp, form, v)
        for a in range(m):
            for b in range(m):
                s_mat[a, b] = cov[a, b] + r_step[a, b]
        _inverse(s_mat, m, inv)
        # columns of Pxz and K; the central point's state residual is zero
        for a in range(m):
            for i in range(_N):
                acc = 0.0
                for k in range(2 * _MOVING):
                    acc += offsets[i, k] * dzs[1 + k, a]
                pxz[a, i] = wc1 * acc
        for a in range(m):
            for i in range(_N):
                acc = 0.0
                for b in range(m):
                    acc += pxz[b, i] * inv[b, a]
                gain[a, i] = acc
        for i in range(_N):
            acc = 0.0
            for a in range(m):
                acc += gain[a, i] * v[a]
            x[i] = x[i] + acc
        x[_TH] = _wrap(x[_TH])
        for i in range(_N):
            for j in range(_N):
                acc = 0.0
                for a in range(m):
                    acc += gain[a, i] * pxz[a, j]
                p[i, j] = p[i, j] - acc  # K S K^T = K Pxz^T
        for i in range(_N):
            for j in range(i + 1, _N):
                p[i, j] = p[j, i] = 0.5 * (p[i, j] + p[j, i])
    # the numpy form may factor the result again (a later step of its batch, or the next predict)
    if not factor(p, low, root_scale):
        return True, d2, False
    return True, d2, True


@numba.njit(cache=True, error_model="numpy")
def update_usbl(x: FloatArray, p: FloatArray, runs: IntArray, mask: BoolArray, slant: FloatArray,
                azimuth: FloatArray, beacon_xy: FloatArray, dz: FloatArray, noise_scale: FloatArray,
                usbl: FloatArray, max_elevation: float, polar_min_sigmas: float, gate1: float, gate2: float,
                wm_fix: FloatArray, wc_fix: FloatArray, root_scale: float, accepted: BoolArray,
                d2: FloatArray) -> bool:  # pragma: no cover
    """``BatchedNavFilter.update_usbl`` in place on runs ``runs`` of ``x (5, R)``, ``p (5, 5, R)``.

    Entry ``i`` of the other arrays is run ``runs[i]``'s; ``usbl`` holds ``models.UsblConstants``'
    fields in order. False if a covariance had no factor (``x`` and ``p`` then partly updated:
    pass copies)."""
    xs = np.empty(_N)
    ps = np.empty((_N, _N))
    z = np.empty(2)
    noise = np.empty((2, 2))
    work = np.zeros((21, 11))
    for i in range(runs.shape[0]):
        r = runs[i]
        for a in range(_N):
            xs[a] = x[a, r]
            for b in range(_N):
                ps[a, b] = p[a, b, r]
        s, az, dzb, bx, by = slant[i], azimuth[i], dz[i], beacon_xy[i, 0], beacon_xy[i, 1]
        # batched._usbl_noise: eq. 9 in polar form, times the pass's inflation
        horiz = polar_noise(s, az, dzb, usbl, noise)
        ns = noise_scale[i]
        noise[0, 0] *= ns
        noise[1, 1] *= ns
        noise[0, 1] *= ns
        noise[1, 0] *= ns
        bearing = math.atan2(abs(dzb), horiz) <= max_elevation  # models.bearing_usable
        predicted = math.hypot(bx - xs[_X], by - xs[_Y])
        # models.polar_usable
        pa, pb, pc = ps[_X, _X], ps[_X, _Y], ps[_Y, _Y]
        half = 0.5 * (pa - pc)
        spread = polar_min_sigmas * math.sqrt(0.5 * (pa + pc) + math.sqrt(half * half + pb * pb))
        polar = bearing and min(horiz, predicted) > spread
        if not mask[i] or polar:
            z[0], z[1] = s, az
            # a run outside the mask has its d2 only: a gate nothing passes keeps its state
            gate = gate2 if mask[i] else -math.inf
            acc, d2[i], ok = _update(xs, ps, z, noise, POLAR, True, gate, bx, by, dzb, 0.0, wm_fix, wc_fix,
                                     root_scale, work)
            accepted[i] = acc
        elif bearing:  # the beacon inside the spread: its body-frame offset (models.usbl_offset)
            stretch = s / horiz
            c, sn = math.cos(az), math.sin(az)
            z[0], z[1] = horiz * c, horiz * sn
            j00, j01, j10, j11 = stretch * c, -horiz * sn, stretch * sn, horiz * c
            # J R J^T, symmetrised
            a00 = j00 * noise[0, 0] + j01 * noise[1, 0]
            a01 = j00 * noise[0, 1] + j01 * noise[1, 1]
            a10 = j10 * noise[0, 0] + j11 * noise[1, 0]
            a11 = j10 * noise[0, 1] + j11 * noise[1, 1]
            r00 = a00 * j00 + a01 * j01
            r01 = a00 * j10 + a01 * j11
            r10 = a10 * j00 + a11 * j01
            r11 = a10 * j10 + a11 * j11
            noise[0, 0] = 0.5 * (r00 + r00)
            noise[1, 1] = 0.5 * (r11 + r11)
            noise[0, 1] = noise[1, 0] = 0.5 * (r01 + r10)
            acc, d2[i], ok = _update(xs, ps, z, noise, OFFSET, False, gate2, bx, by, dzb, xs[_TH], wm_fix, wc_fix,
                                     root_scale, work)
            accepted[i] = acc
        else:  # steep: the range alone
            z[0] = s
            acc, d2[i], ok = _update(xs, ps, z, noise, RANGE, True, gate1, bx, by, dzb, 0.0, wm_fix, wc_fix,
                                     root_scale, work)
            accepted[i] = acc
        if not ok:
            return False
        for a in range(_N):
            x[a, r] = xs[a]
            for b in range(_N):
                p[a, b, r] = ps[a, b]
    return True


@numba.njit(cache=True)
def first_arrivals(x: FloatArray, y: FloatArray, active: BoolArray, bx: FloatArray, by: FloatArray, dz: FloatArray,
                   on_seabed: BoolArray, d_max2: float, count: IntArray, choice: IntArray, dx: FloatArray,
                   dy: FloatArray, slant2: FloatArray) -> None:  # pragma: no cover
    """Per run: the beacons on the seabed in slant range of its true pose (``count``), and the nearest
    (``choice``, its offsets and squared slant), the first on a tie (``argmin``'s).

    The Monte Carlo's hearing (``monte_carlo._Receiver.hear``): the runs x beacons of a 40-beacon
    mission, masked, sorted and counted in numpy, cost more than the filter's update of their fixes."""
    for r in range(x.shape[0]):
        n, best, pick, best_dx, best_dy = 0, math.inf, -1, 0.0, 0.0
        if active[r]:
            for b in range(bx.shape[0]):
                if not on_seabed[b]:
                    continue
                ddx, ddy = bx[b] - x[r], by[b] - y[r]
                s2 = ddx * ddx + ddy * ddy + dz[b] * dz[b]
                if s2 <= d_max2:
                    n += 1
                    if s2 < best:
                        best, pick, best_dx, best_dy = s2, b, ddx, ddy
        count[r], choice[r], dx[r], dy[r], slant2[r] = n, pick, best_dx, best_dy, best
