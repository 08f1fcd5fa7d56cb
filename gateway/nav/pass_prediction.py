"""The predicted error at the passes over the target and between them: the coverage model's input.

The planner asks, for a candidate set of beacons, how far apart the passes
that sweep neighbouring strips drift (``planning.coverage_model``). That is
the filter's linearised error recursion along the nominal path with its
compass updates (``error_segments``'s) and the USBL fixes the vehicle would
hear, and the cross-covariance between any two steps carried along with it.
It runs once per candidate set of beacons, a dozen times per plan, so it is
compiled (numba) like ``error_segments``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from gateway.nav import models
from gateway.nav.error_segments import StepModel, compass_update, cos_sin, position_terms, predict_step
from gateway.nav.filter import FilterParams
from gateway.nav.fusion import PASS_GAP_S
from gateway.nav.models import FloatArray
from gateway.nav.prediction import NominalPath
from gateway.nav.usbl_kernel import polar_noise_cs

IntArray = npt.NDArray[np.int64]
_X, _Y, _TH, _BIAS, _SCALE, _N = models.X, models.Y, models.THETA, models.BIAS, models.SCALE, models.STATE_DIM


@dataclass(frozen=True, slots=True)
class PassCovariances:
    """What the coverage model needs of the predicted error at the passes over the target."""

    position: FloatArray  # (S, 2, 2) position covariance at each requested step
    cross: FloatArray  # (Q, 2, 2) Cov(position error at the later step, at the earlier step) per pair


@dataclass(frozen=True, slots=True)
class BeaconField:
    """Beacons on the seabed as the coverage model hears them along the nominal path."""

    xy: FloatArray  # (B, 2)
    dz: float  # beacon depth less the AUV's
    from_step: FloatArray  # (B,) path step from which each is on the seabed
    d_max: float


_NO_BEACONS = BeaconField(np.zeros((0, 2)), 0.0, np.zeros(0), 0.0)


def heard_beacons(path: NominalPath, beacons: BeaconField) -> IntArray:
    """Per pose 1..n of the path: the beacon heard (the nearest in slant range, on the seabed), or -1.

    The Monte Carlo's rule (``monte_carlo``: one fix a ping cycle, the first arrival).
    """
    return _nearest_heard(np.ascontiguousarray(path.xy[1:]), np.ascontiguousarray(beacons.xy, dtype=np.float64),
                          beacons.dz**2, beacons.d_max**2, np.asarray(beacons.from_step, dtype=np.float64))


# The beacons are binned in square cells at least the horizontal reach wide, so a pose hears only
# beacons of its own cell and the eight around it; at most this many cells (beacons spread far
# apart with a short reach get wider cells).
MAX_BINS = 1 << 20


@numba.njit(cache=True)
def _bins(bxy: FloatArray, horizontal2: float) -> tuple[float, float, float, int, int, IntArray,
                                                         IntArray]:  # pragma: no cover (compiled)
    """The beacons ``bxy`` (B >= 1, 2) binned for a reach of ``sqrt(horizontal2)``: the grid's origin, cell,
    size (nx, ny) and the beacons by bin (bin ``gx * ny + gy`` holds ``order[begin[c]:begin[c + 1]]``). A pose
    looks in its own bin and the eight around it, clipped to the grid: none, more than a bin outside it."""
    x0, y0 = bxy[:, 0].min(), bxy[:, 1].min()
    span = max(bxy[:, 0].max() - x0, bxy[:, 1].max() - y0)
    cell = max(math.sqrt(horizontal2), span / math.sqrt(MAX_BINS), 1e-3)
    nx = int((bxy[:, 0].max() - x0) / cell) + 1
    ny = int((bxy[:, 1].max() - y0) / cell) + 1
    bin_of = np.empty(bxy.shape[0], dtype=np.int64)
    for b in range(bxy.shape[0]):
        bin_of[b] = int((bxy[b, 0] - x0) / cell) * ny + int((bxy[b, 1] - y0) / cell)
    order = np.argsort(bin_of, kind="mergesort")
    begin = np.zeros(nx * ny + 1, dtype=np.int64)
    for b in range(bxy.shape[0]):
        begin[bin_of[b] + 1] += 1
    for c in range(nx * ny):
        begin[c + 1] += begin[c]
    return x0, y0, cell, nx, ny, order, begin


@numba.njit(cache=True)
def _gather(cx: int, cy: int, nx: int, ny: int, order: IntArray, begin: IntArray,
            near: IntArray) -> int:  # pragma: no cover (compiled)
    """The beacons of bin ``(cx, cy)`` and the eight around it, clipped to the grid (``_bins``'), into
    ``near``; returns how many. A path crosses a bin in hundreds of poses, so the kernels below gather
    a pose's neighbourhood only when it enters another bin: looked up at every pose, it was most of
    their cost."""
    count = 0
    for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
        for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
            c = gx * ny + gy
            for t in range(begin[c], begin[c + 1]):
                near[count] = order[t]
                count += 1
    return count


@numba.njit(cache=True)
def _nearest_heard(xy: FloatArray, bxy: FloatArray, dz2: float, reach2: float,
                   from_step: FloatArray) -> IntArray:  # pragma: no cover (compiled)
    heard = np.full(xy.shape[0], -1, dtype=np.int64)
    horizontal2 = reach2 - dz2
    if bxy.shape[0] == 0 or horizontal2 < 0.0:
        return heard
    x0, y0, cell, nx, ny, order, begin = _bins(bxy, horizontal2)
    near = np.empty(bxy.shape[0], dtype=np.int64)
    n_near = at_x = at_y = 0
    for i in range(xy.shape[0]):
        cx = math.floor((xy[i, 0] - x0) / cell)
        cy = math.floor((xy[i, 1] - y0) / cell)
        if i == 0 or cx != at_x or cy != at_y:
            at_x, at_y = cx, cy
            n_near = _gather(cx, cy, nx, ny, order, begin, near)
        best = np.inf
        for t in range(n_near):
            b = near[t]
            d2 = (xy[i, 0] - bxy[b, 0]) ** 2 + (xy[i, 1] - bxy[b, 1]) ** 2 + dz2
            # the nearest; of equally near ones the first (the beacons' own order)
            if d2 <= reach2 and i + 1 >= from_step[b] and (d2 < best or (d2 == best and b < heard[i])):
                best, heard[i] = d2, b
    return heard


def first_in_reach(path: NominalPath, xy: FloatArray, dz: float, d_max: float) -> IntArray:
    """Per point of ``xy`` (B, 2): the first pose 0..n of the path within slant range ``d_max`` of a
    beacon there (``dz`` below the AUV), or -1: from then on a beacon there would be heard."""
    return _first_in_reach(np.ascontiguousarray(path.xy), np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2),
                           d_max**2 - dz**2)


@numba.njit(cache=True)
def _first_in_reach(xy: FloatArray, bxy: FloatArray, horizontal2: float) -> IntArray:  # pragma: no cover
    """The poses in order, each against the beacons of its own and the neighbouring bins, until every
    beacon has been reached (a beacon checked against every pose cost a pass of the path each)."""
    first = np.full(bxy.shape[0], -1, dtype=np.int64)
    if bxy.shape[0] == 0 or horizontal2 < 0.0:
        return first
    x0, y0, cell, nx, ny, order, begin = _bins(bxy, horizontal2)
    near = np.empty(bxy.shape[0], dtype=np.int64)
    n_near = at_x = at_y = 0
    left = bxy.shape[0]
    for i in range(xy.shape[0]):
        cx = math.floor((xy[i, 0] - x0) / cell)
        cy = math.floor((xy[i, 1] - y0) / cell)
        if i == 0 or cx != at_x or cy != at_y:
            at_x, at_y = cx, cy
            n_near = _gather(cx, cy, nx, ny, order, begin, near)
        for t in range(n_near):
            b = near[t]
            if first[b] < 0 and (xy[i, 0] - bxy[b, 0]) ** 2 + (xy[i, 1] - bxy[b, 1]) ** 2 <= horizontal2:
                first[b] = i
                left -= 1
        if left <= 0:
            break
    return first


@dataclass(frozen=True, slots=True)
class _Fixes:
    """The fixes heard along the path, in step order: what the kernel needs to build each one's
    ``H`` and ``R`` as it comes (held per fix, they were 112 bytes each: half a gigabyte for a
    week-long sweep's four million fixes)."""

    step: IntArray  # (U,) pose of each fix
    beacon: IntArray  # (U,) the beacon it hears
    scale: FloatArray  # (U,) eq. 9's R inflated by this for the k-th fix of its pass


class PassPredictor:
    """The predicted position covariance at ``steps`` of a path and the cross-covariance of each pair
    of ``pairs`` (earlier step, later step), for any set of beacons.

    The filter's linearised error recursion with compass updates (``prediction.ErrorPropagator``'s)
    and the fixes the vehicle hears from the beacons (``heard_beacons``): every
    step in range of a beacon a linearised ``[slant, azimuth]`` update (range
    alone when steep) at the nominal pose, eq. 9's noise inflated by
    ``models.pass_inflation`` for the k-th fix of a pass, as the filter takes them.

    Two passes over neighbouring strips are correlated: the later error is the
    earlier one carried by the error dynamics (``A = (I - K h) F`` a step,
    ``I - K H`` at a fix) plus noise drawn since, so
    ``Cov(e_late, e_early) = (prod A) P_early``.

    What does not depend on the beacons (the path's Jacobians and noise, the
    order of the steps) is computed once: the planner tries many beacon sets
    on one path. Beacon sets heard alike give the same covariances, which are
    kept (the last ``CACHED`` sets): a routed plan hears what its unrouted trial
    did, and a set heard nowhere is the no-fix case.
    """

    CACHED = 16  # a plan's unrouted trials (planner: 1 + TARGET_TRIALS + OTHER_DRAWS = 15) and the no-fix case

    def __init__(self, path: NominalPath, params: FilterParams, p0: FloatArray, steps: npt.ArrayLike,
                 pairs: npt.ArrayLike, model: StepModel | None = None) -> None:
        steps = np.asarray(steps, dtype=np.int64).reshape(-1)
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        n = len(path.u)
        if pairs.size and np.any(pairs[:, 0] > pairs[:, 1]):
            raise ValueError("each pair is (earlier step, later step)")
        if np.any((steps < 0) | (steps > n)) or np.any((pairs < 0) | (pairs > n)):
            raise ValueError(f"steps and pairs must lie on the path, in [0, {n}]")
        self.path, self.params = path, params
        self._p0 = np.ascontiguousarray(p0, dtype=np.float64)
        self._model = StepModel.of(params, path.theta, path.u) if model is None else model
        self._xy = np.ascontiguousarray(path.xy, dtype=np.float64)
        self._cos_theta, self._sin_theta = cos_sin(np.ascontiguousarray(path.theta, dtype=np.float64))
        self._usbl = params.usbl.vector()
        self._step_order = np.argsort(steps, kind="stable")
        self._steps = steps[self._step_order]
        self._pair_order = np.argsort(pairs[:, 0], kind="stable")
        early, late = pairs[self._pair_order, 0], pairs[self._pair_order, 1]
        self._event_step = np.unique(np.concatenate([early, late]))
        self._early_event = np.searchsorted(self._event_step, early).astype(np.int64)
        self._late_event = np.searchsorted(self._event_step, late).astype(np.int64)
        # pairs in flight after each event: started at or before it, ending after it
        started = np.cumsum(np.bincount(self._early_event, minlength=len(self._event_step)))
        ended = np.cumsum(np.bincount(self._late_event, minlength=len(self._event_step)))
        self._in_flight_after = (started - ended).astype(np.int64)
        self._cache: dict[bytes, PassCovariances] = {}

    def covariances(self, beacons: BeaconField | None = None) -> PassCovariances:
        """The covariances with the fixes heard from ``beacons`` (None: none); read-only arrays."""
        field = beacons if beacons is not None else _NO_BEACONS
        heard = heard_beacons(self.path, field)
        # what the fixes depend on: the beacon each pose hears (if any), where that beacon is
        key = b"" if not np.any(heard >= 0) else (
            heard.tobytes() + np.ascontiguousarray(field.xy, dtype=np.float64).tobytes()
            + np.float64(field.dz).tobytes())
        if key not in self._cache:
            if len(self._cache) >= self.CACHED:
                del self._cache[next(iter(self._cache))]
            self._cache[key] = self._compute(_heard_fixes(self.path, self.params, field, heard), field)
        return self._cache[key]

    def _compute(self, fixes: _Fixes, beacons: BeaconField) -> PassCovariances:
        m, params = self._model, self.params
        position, cross = _recursion(m.cos, m.sin, m.distance, m.noise, params.sigma_compass**2, self._p0,
                                     self._xy, self._cos_theta, self._sin_theta, fixes.step, fixes.beacon,
                                     fixes.scale, np.ascontiguousarray(beacons.xy, dtype=np.float64).reshape(-1, 2),
                                     float(beacons.dz), self._usbl,
                                     _steep_below(float(beacons.dz), params.max_bearing_elevation_rad),
                                     self._steps, self._event_step, self._early_event, self._late_event,
                                     self._in_flight_after)
        out_position = np.empty_like(position)
        out_position[self._step_order] = position
        out_cross = np.empty_like(cross)
        out_cross[self._pair_order] = cross
        out_position.setflags(write=False)
        out_cross.setflags(write=False)
        return PassCovariances(out_position, out_cross)


def _heard_fixes(path: NominalPath, params: FilterParams, beacons: BeaconField, heard: IntArray) -> _Fixes:
    """Per pose with a fix (``heard``: ``heard_beacons``'): the beacon and eq. 9's inflation for
    the k-th fix of its pass."""
    poses, which, count = _fix_of_pass(heard, len(beacons.xy), PASS_GAP_S / params.step_s)
    return _Fixes(poses, which, np.asarray(models.pass_inflation(count, params.usbl.random_to_constant),
                                           dtype=np.float64))


@numba.njit(cache=True, inline="always")
def _fix_model(x: float, y: float, cos_theta: float, sin_theta: float, bx: float, by: float, dz: float,
               usbl: FloatArray, scale: float, steep_below: float, h: FloatArray,
               r: FloatArray) -> int:  # pragma: no cover (compiled)
    """A fix at the nominal pose ``(x, y)``, heading cosine and sine ``cos_theta``, ``sin_theta``, hearing
    the beacon at ``(bx, by)``: the Jacobian of ``[slant, azimuth]`` into ``h`` (its position columns,
    and the azimuth's heading one: the slant does not depend on the heading), eq. 9's noise times
    ``scale`` into ``r`` (``usbl_kernel.polar_noise_cs``); returns the rows to fuse, 1 where the beacon is
    too steep for its azimuth: nearer in horizontal range than ``steep_below`` (``_steep_below``).

    The azimuth's cosine and sine come from the line of sight and the heading's by the angle
    difference identities: this runs at nearly every step of a trial, and the angle itself, its
    cosine and sine, and the elevation's angle were a quarter of a fix's cost."""
    dx, dy = bx - x, by - y
    flat2 = dx * dx + dy * dy
    horiz2 = max(flat2, 1e-6)
    s = math.sqrt(horiz2 + dz * dz)
    if flat2 == 0.0:  # straight overhead: atan2's zero direction, as the angle was taken
        cos_az, sin_az = cos_theta, -sin_theta
    else:
        flat = math.sqrt(flat2)
        cos_az = (dx * cos_theta + dy * sin_theta) / flat
        sin_az = (dy * cos_theta - dx * sin_theta) / flat
    horiz = polar_noise_cs(s, cos_az, sin_az, dz, usbl, r)  # models.horizontal_range of the slant
    for c in range(2):
        for d in range(2):
            r[c, d] *= scale
    h[0, _X], h[0, _Y] = -dx / s, -dy / s
    h[1, _X], h[1, _Y], h[1, _TH] = dy / horiz2, -dx / horiz2, -1.0
    return 2 if horiz >= steep_below else 1


def _steep_below(dz: float, max_elevation: float) -> float:
    """The horizontal range below which a beacon ``dz`` below is steeper than ``max_elevation`` (in
    [0, pi/2]) and its azimuth is not fused: ``models.bearing_usable``'s ``atan2(|dz|, horiz) <= max``
    as ``horiz >= |dz| / tan(max)``."""
    if dz == 0.0:
        return 0.0
    return math.inf if max_elevation <= 0.0 else abs(dz) / math.tan(max_elevation)


@numba.njit(cache=True)
def _recursion(cos: FloatArray, sin: FloatArray, distance: FloatArray, noise: FloatArray, r_compass: float,
               p0: FloatArray, xy: FloatArray, cos_theta: FloatArray, sin_theta: FloatArray, fix_step: IntArray,
               fix_beacon: IntArray, fix_scale: FloatArray, bxy: FloatArray, dz: float, usbl: FloatArray,
               steep_below: float,
               steps: IntArray, event_step: IntArray, early_event: IntArray, late_event: IntArray,
               in_flight_after: IntArray) -> tuple[FloatArray, FloatArray]:  # pragma: no cover (compiled)
    """The recursion of ``PassPredictor.covariances``; ``steps`` sorted; ``event_step`` the sorted steps
    where a pair starts or ends, ``early_event``/``late_event`` each pair's events (pairs sorted by
    their start), ``in_flight_after[e]`` the pairs in flight after event ``e``.

    ``Cov(e_late, e_early)`` is ``(prod A) P_early``, the error dynamics multiplied from the earlier
    step to the later. Carrying that product for every pair in flight costs a 5x5 by 5x2 product
    per pair at every event (a lane's worth of pairs at every sample: most of the recursion).
    Instead the product between consecutive events is kept as a leaf of a product tree (a node
    is its right child times its left), and each pair's product is assembled from the tree's
    nodes over its events, about twice the logarithm of the events in number.
    """
    n = distance.shape[0]
    pairs = early_event.shape[0]
    events = event_step.shape[0]
    position = np.zeros((steps.shape[0], 2, 2))
    size = 1
    while size < max(events, 1):
        size *= 2
    # every event writes its leaf and every inner node is a product of its children, so only the
    # leaves past the last event are set here (the identity: no dynamics)
    tree = np.empty((2 * size, _N, _N))
    for node in range(size + events, 2 * size):
        for i in range(_N):
            for j in range(_N):
                tree[node, i, j] = 1.0 if i == j else 0.0
    early_p = np.zeros((pairs, _N, 2))
    p = p0.copy()
    m = np.eye(_N)
    ph = np.zeros(_N)
    work = np.zeros((2, _N, 2))
    h = np.zeros((2, _N))  # its bias and scale columns, and the slant's heading term, stay zero
    r = np.zeros((2, 2))
    in_flight = False
    started = next_fix = next_step = next_event = 0
    for k in range(n + 1):
        if next_fix < fix_step.shape[0] and fix_step[next_fix] == k:
            b = fix_beacon[next_fix]
            dim = _fix_model(xy[k, 0], xy[k, 1], cos_theta[k], sin_theta[k], bxy[b, 0], bxy[b, 1], dz, usbl,
                             fix_scale[next_fix], steep_below, h, r)
            _fuse(p, m, h, r, dim, work)
            next_fix += 1
        while next_step < steps.shape[0] and steps[next_step] == k:
            position[next_step] = p[:2, :2]
            next_step += 1
        if next_event < events and event_step[next_event] == k:
            tree[size + next_event] = m  # the dynamics since the previous event
            for i in range(_N):
                for j in range(_N):
                    m[i, j] = 1.0 if i == j else 0.0
            while started < pairs and early_event[started] == next_event:
                early_p[started] = p[:, :2]
                started += 1
            in_flight = in_flight_after[next_event] > 0
            next_event += 1
        if k == n:
            break
        predict_step(cos[k], sin[k], distance[k], noise, p)
        s = compass_update(p, ph, r_compass)
        if in_flight:  # outside every pair the dynamics are never asked for
            _carry(cos[k], sin[k], distance[k], noise[0], ph, s, m)
    for node in range(size - 1, 0, -1):
        _product(tree[2 * node + 1], tree[2 * node], tree[node])
    cross = np.zeros((pairs, 2, 2))
    later = np.zeros(64, dtype=np.int64)  # the right-hand nodes of a range, latest first (one a level)
    v = np.zeros((_N, 2))
    for pair in range(pairs):
        v[:, :] = early_p[pair]
        lo, hi, n_later = size + early_event[pair] + 1, size + late_event[pair] + 1, 0
        while lo < hi:
            if lo & 1:
                _apply(tree[lo], v)
                lo += 1
            if hi & 1:
                hi -= 1
                later[n_later] = hi
                n_later += 1
            lo //= 2
            hi //= 2
        for t in range(n_later - 1, -1, -1):
            _apply(tree[later[t]], v)
        cross[pair] = v[:2, :]
    return position, cross


@numba.njit(cache=True)
def _product(a: FloatArray, b: FloatArray, out: FloatArray) -> None:  # pragma: no cover (compiled)
    """``out = a @ b`` (5x5)."""
    for i in range(_N):
        for j in range(_N):
            acc = 0.0
            for c in range(_N):
                acc += a[i, c] * b[c, j]
            out[i, j] = acc


@numba.njit(cache=True)
def _apply(a: FloatArray, v: FloatArray) -> None:  # pragma: no cover (compiled)
    """``v = a @ v`` in place (5x5 by 5x2)."""
    for c in range(2):
        v0, v1, v2, v3, v4 = v[0, c], v[1, c], v[2, c], v[3, c], v[4, c]
        for i in range(_N):
            v[i, c] = a[i, 0] * v0 + a[i, 1] * v1 + a[i, 2] * v2 + a[i, 3] * v3 + a[i, 4] * v4


@numba.njit(cache=True)
def _carry(c: float, sn: float, d: float, decay: float, ph: FloatArray, s: float,
           m: FloatArray) -> None:  # pragma: no cover (compiled)
    """``m = A m`` in place, for one step's error dynamics ``A = F - g (e_theta + e_bias)^T F`` with the
    compass gain ``g = ph / s`` and ``F`` of ``error_segments.predict_step``'s step (heading cosine
    ``c``, sine ``sn``, distance ``d``, the bias's ``decay``): the identity but for the position rows'
    heading and scale columns, ``-d sn``, ``d c`` and ``d c``, ``d sn``, and the decay.

    ``(e_theta + e_bias)^T F`` is ``[0, 0, 1, decay, 0]``, so each row of ``A`` has at most four
    terms besides zeros; they are summed in the order a full product sums them (a zero term
    adds nothing, a unit one is exact), so ``m`` is a full product's to the bit.
    """
    xt, yt, xs, ys = position_terms(c, sn, d)
    # A's heading and bias columns, row by row
    th_x, bias_x = xt - ph[_X] / s, 0.0 - ph[_X] / s * decay
    th_y, bias_y = yt - ph[_Y] / s, 0.0 - ph[_Y] / s * decay
    th_th, bias_th = 1.0 - ph[_TH] / s, 0.0 - ph[_TH] / s * decay
    th_b, bias_b = 0.0 - ph[_BIAS] / s, decay - ph[_BIAS] / s * decay
    th_s, bias_s = 0.0 - ph[_SCALE] / s, 0.0 - ph[_SCALE] / s * decay
    for j in range(_N):
        m_x, m_y, m_th, m_bias, m_scale = m[_X, j], m[_Y, j], m[_TH, j], m[_BIAS, j], m[_SCALE, j]
        m[_X, j] = ((m_x + th_x * m_th) + bias_x * m_bias) + xs * m_scale
        m[_Y, j] = ((m_y + th_y * m_th) + bias_y * m_bias) + ys * m_scale
        m[_TH, j] = th_th * m_th + bias_th * m_bias
        m[_BIAS, j] = th_b * m_th + bias_b * m_bias
        m[_SCALE, j] = (th_s * m_th + bias_s * m_bias) + m_scale


@numba.njit(cache=True)
def _fuse(p: FloatArray, m: FloatArray, h: FloatArray, r: FloatArray, dim: int,
          work: FloatArray) -> None:  # pragma: no cover (compiled)
    """One fix's Kalman update of ``p`` (5x5, symmetric) and of the carried dynamics ``m``, in place:
    ``K = P H^T S^-1``, ``P -= K H P`` (its upper triangle, mirrored), ``m -= K H m``; ``dim`` rows
    of ``h`` and ``r``; ``work`` a (2, 5, 2) scratch (allocated per fix it cost 6 % of the recursion).

    A fix sees the position and the heading: ``h``'s bias and scale columns are zero, and so is
    the slant range's heading term (``_fix_model``), and the products skip them. This runs at
    nearly every step of a plan's trial (470 000 times in the concave benchmark), so ``h``'s
    entries and each column of ``m`` are read once into locals."""
    ph, gain = work[0], work[1]  # P H^T and K
    hx0, hy0 = h[0, _X], h[0, _Y]
    hx1, hy1, ht1 = h[1, _X], h[1, _Y], h[1, _TH]
    for i in range(_N):
        ph[i, 0] = p[i, _X] * hx0 + p[i, _Y] * hy0
        ph[i, 1] = (p[i, _X] * hx1 + p[i, _Y] * hy1) + p[i, _TH] * ht1
    s00 = (r[0, 0] + hx0 * ph[_X, 0]) + hy0 * ph[_Y, 0]
    if dim == 2:
        s01 = (r[0, 1] + hx0 * ph[_X, 1]) + hy0 * ph[_Y, 1]
        s10 = ((r[1, 0] + hx1 * ph[_X, 0]) + hy1 * ph[_Y, 0]) + ht1 * ph[_TH, 0]
        s11 = ((r[1, 1] + hx1 * ph[_X, 1]) + hy1 * ph[_Y, 1]) + ht1 * ph[_TH, 1]
        inverse = 1.0 / (s00 * s11 - s01 * s10)
        i00, i01, i10, i11 = s11 * inverse, -s01 * inverse, -s10 * inverse, s00 * inverse
        for i in range(_N):
            gain[i, 0] = ph[i, 0] * i00 + ph[i, 1] * i10
            gain[i, 1] = ph[i, 0] * i01 + ph[i, 1] * i11
    else:  # range alone: the second row's terms vanish
        for i in range(_N):
            gain[i, 0], gain[i, 1] = ph[i, 0] / s00, 0.0
    for i in range(_N):
        g0, g1 = gain[i, 0], gain[i, 1]
        for j in range(i, _N):
            p[i, j] -= g0 * ph[j, 0] + g1 * ph[j, 1]
            p[j, i] = p[i, j]
    for j in range(_N):
        m_x, m_y, m_th = m[_X, j], m[_Y, j], m[_TH, j]
        hm0 = hx0 * m_x + hy0 * m_y
        hm1 = (hx1 * m_x + hy1 * m_y) + ht1 * m_th
        for i in range(_N):
            m[i, j] -= gain[i, 0] * hm0 + gain[i, 1] * hm1


@numba.njit(cache=True)
def _fix_of_pass(heard: IntArray, beacons: int,
                 gap_steps: float) -> tuple[IntArray, IntArray, FloatArray]:  # pragma: no cover (compiled)
    """The fixes of ``heard`` (per pose 1..n, ``heard_beacons``'): their poses, beacons and the k of each,
    the k-th of its pass by its beacon: a pass restarts after ``gap_steps`` without that beacon."""
    last = np.zeros(beacons, dtype=np.int64)  # a beacon's count is 0 before its first fix: reset or not, it is 1
    count = np.zeros(beacons)
    fixes = 0
    for i in range(heard.shape[0]):
        fixes += heard[i] >= 0
    poses = np.empty(fixes, dtype=np.int64)
    which = np.empty(fixes, dtype=np.int64)
    out = np.empty(fixes)
    f = 0
    for i in range(heard.shape[0]):
        b = heard[i]
        if b < 0:
            continue
        pose = i + 1
        count[b] = 1.0 if pose - last[b] > gap_steps else count[b] + 1.0
        last[b] = pose
        poses[f], which[f], out[f] = pose, b, count[b]
        f += 1
    return poses, which, out
