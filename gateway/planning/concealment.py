"""Concealment score: how much of the AUV's track an observer reconstructs.

The observer watches the surface. It sees the USV's route and where the USV
stops, cannot tell a drop from a decoy stop, and knows the lane spacing (it
knows the sonar; assuming so errs on the observer's side). From this it draws
three reconstructions of the AUV's lanes, each a set of line segments:

* ``usv_route``: the USV's route as driven, leg by leg;
* ``stop_sequence``: straight lines joining the stops in visiting order;
* ``lawnmower``: the lawnmower that best explains the stops. For every heading
  (``heading_step_deg`` apart) and lane offset, the observer counts the stops
  lying in a band around a lattice of parallel lines one lane spacing apart
  (bands 1/32, 1/16, 1/8 and 1/4 of the spacing wide), and also applies
  Rayleigh's test to the stops' cross-track offsets modulo the spacing (for
  stops spread loosely about the lanes). It keeps the fit least likely to
  arise if the stops were scattered at random (binomial or Rayleigh tail,
  multiplied by the number of distinguishable headings, offsets and tests
  tried); if even that fit would arise by chance more often than
  ``false_alarm``, it draws no lawnmower. Otherwise it refines the heading by
  least squares on the stops in the band and draws every lattice line between
  the outermost stops near the lattice (within 1/8 of a spacing, or the band),
  each spanning those stops along track. The fit never looks at the AUV.

A point of an AUV lane is reconstructed by a reconstruction when one of its
segments passes within ``tolerance`` of the point and runs within
``max_angle_deg`` of the lane's direction (either way). A reconstruction's
share is the length of AUV lane it reconstructs over the total lane length
(measured on samples every ``sample_step``); the score is the largest share:
0 = nothing of the track, 1 = all of it. Lower is better concealment.

Why these tests. Distance alone would not do: the AUV covers the whole area,
so any set of lines at most twice the tolerance apart comes within the
tolerance of every point of it. The direction test rejects lines that merely
cross the lanes, and a tolerance of a quarter of the lane spacing means the
line must sit on the AUV's own lane (three quarters of a spacing from the
next), within half a swath of it: a lattice of the right heading but the
wrong offset scores 0, one at a random offset 1/2 on average. The lawnmower
fit catches what the route hides: beacons on the lanes but visited out of
order, moved along the lane or across it by whole lanes, or diluted among
random decoys (the narrow bands still find the subset that lines up).

The share counts what the observer gets right, never what it gets wrong
(recall, not precision). So a plan cannot lower its score by drawing
misleading lines, only by not drawing the track; but a route that floods the
area with legs in the lanes' direction raises it, even if the observer could
not tell the right legs from the others. Read the score beside the
calibration success rate: a beacon far from the track conceals well and
helps nobody.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt
from scipy.special import betainc

from gateway.nav.models import FloatArray
from gateway.planning.transit import Point2

# The lane offset is resolved in PHASE_BINS steps of the spacing; the bands
# span 1, 2, 4 or 8 of them: tight bands find exact beacons among clutter,
# wide ones find beacons jittered about the lanes.
PHASE_BINS = 32
BAND_BINS = (1, 2, 4, 8)


@dataclass(frozen=True, slots=True)
class Observer:
    """What the observer accepts as a reconstruction; lengths in lane spacings."""

    tolerance: float = 0.25
    max_angle_deg: float = 15.0
    sample_step: float = 0.05
    heading_step_deg: float = 0.1
    false_alarm: float = 0.05


DEFAULT_OBSERVER = Observer()


@dataclass(frozen=True)
class Concealment:
    score: float  # share of the AUV's lane length an observer reconstructs, 0..1
    by_reconstruction: dict[str, float]
    lawnmower_heading_deg: float | None = None  # None: the stops show no lawnmower


@dataclass(frozen=True, slots=True)
class LawnmowerFit:
    heading: float  # radians from north toward east, in [0, pi)
    offset: float  # cross-track position of one lattice line, metres
    band: float  # full width of the band the inliers lie in, metres
    inliers: int
    log_false_alarm: float  # log of the chance that scattered stops fit as well
    segments: FloatArray  # (k, 2, 2): the lanes the observer draws


def concealment_score(auv_lanes: list[tuple[Point2, Point2]], stops: FloatArray, usv_route: FloatArray,
                      lane_spacing: float, observer: Observer = DEFAULT_OBSERVER) -> Concealment:
    """Score a plan: ``stops`` (n, 2) in visiting order, drops and decoys alike; ``usv_route`` (m, 2).

    ``lane_spacing`` is the distance between adjacent AUV lanes as planned
    (not the nominal one if the planner narrowed it to fit the area).
    """
    if not lane_spacing > 0:
        raise ValueError(f"lane_spacing must be positive metres, got {lane_spacing}")
    stop_points = _points(stops, "stops")
    route = _points(usv_route, "usv_route")
    fit = fit_lawnmower(stop_points, lane_spacing, observer)
    reconstructions = {
        "usv_route": polyline_segments(route),
        "stop_sequence": polyline_segments(stop_points),
        "lawnmower": np.zeros((0, 2, 2)) if fit is None else fit.segments,
    }
    shares = {name: reconstructed_share(auv_lanes, segments, lane_spacing, observer)
              for name, segments in reconstructions.items()}
    heading = None if fit is None else math.degrees(fit.heading)
    return Concealment(max(shares.values()), shares, heading)


def naive_usv_route(calibration_points: FloatArray, usv_start: Point2) -> FloatArray:
    """start -> every calibration point in track order -> start, in straight legs."""
    start = np.asarray(usv_start, dtype=np.float64).reshape(1, 2)
    return np.vstack([start, _points(calibration_points, "calibration_points"), start])


def naive_concealment(auv_lanes: list[tuple[Point2, Point2]], calibration_points: FloatArray, usv_start: Point2,
                      lane_spacing: float, observer: Observer = DEFAULT_OBSERVER) -> Concealment:
    """The baseline: beacons on the track at the calibration points, visited in track order."""
    calibration = _points(calibration_points, "calibration_points")
    return concealment_score(auv_lanes, calibration, naive_usv_route(calibration, usv_start), lane_spacing,
                             observer)


def polyline_segments(points: FloatArray) -> FloatArray:
    """(n, 2) vertices -> (n - 1, 2, 2) segments."""
    if len(points) < 2:
        return np.zeros((0, 2, 2))
    return np.stack([points[:-1], points[1:]], axis=1)


def reconstructed_share(auv_lanes: list[tuple[Point2, Point2]], segments: FloatArray, lane_spacing: float,
                        observer: Observer = DEFAULT_OBSERVER) -> float:
    """Share of the AUV's lane length lying near, and parallel to, one of ``segments`` (k, 2, 2)."""
    tolerance = observer.tolerance * lane_spacing
    step = observer.sample_step * lane_spacing
    cos_max = math.cos(math.radians(observer.max_angle_deg))
    a = segments[:, 0, :]
    v = segments[:, 1, :] - a
    seg_len = np.hypot(v[:, 0], v[:, 1])
    # a zero-length segment has no direction, so it cannot agree with a lane
    real = seg_len > 1e-9
    a, v, seg_len = a[real], v[real], seg_len[real]
    lanes = np.asarray(auv_lanes, dtype=np.float64).reshape(-1, 2, 2)
    found, total = _lane_share(lanes[:, 0], lanes[:, 1] - lanes[:, 0], a, v, seg_len, tolerance, step, cos_max)
    if total == 0.0:
        raise ValueError("auv_lanes have no length: the concealment score needs at least one lane")
    return min(1.0, found / total)


@numba.njit(cache=True)
def _lane_share(start: FloatArray, d: FloatArray, a: FloatArray, v: FloatArray, seg_len: FloatArray,
                tolerance: float, step: float, cos_max: float) -> tuple[float, float]:
    """(lane length near a parallel segment, all lane length): each lane ``start + t d`` sampled every
    ``step`` at most, against the segments ``a + t v`` that run within ``cos_max`` of its direction and
    whose box grown by ``tolerance`` meets its own (compiled: a plan scores hundreds of lanes six times)."""
    lo = np.minimum(a, a + v) - tolerance
    hi = np.maximum(a, a + v) + tolerance
    total = 0.0
    found = 0.0
    for m in range(len(start)):
        length = math.hypot(d[m, 0], d[m, 1])
        if length == 0.0:
            continue
        total += length
        ux, uy = d[m, 0] / length, d[m, 1] / length
        x0, x1 = min(start[m, 0], start[m, 0] + d[m, 0]), max(start[m, 0], start[m, 0] + d[m, 0])
        y0, y1 = min(start[m, 1], start[m, 1] + d[m, 1]), max(start[m, 1], start[m, 1] + d[m, 1])
        near = np.zeros(len(a), dtype=np.bool_)
        for k in range(len(a)):
            near[k] = (abs(v[k, 0] * ux + v[k, 1] * uy) >= cos_max * seg_len[k] and lo[k, 0] <= x1
                       and lo[k, 1] <= y1 and hi[k, 0] >= x0 and hi[k, 1] >= y0)
        if not near.any():
            continue
        n = max(1, math.ceil(length / step))
        piece = length / n
        samples = np.empty((n, 2))
        for i in range(n):
            samples[i, 0] = start[m, 0] + (i + 0.5) * piece * ux
            samples[i, 1] = start[m, 1] + (i + 0.5) * piece * uy
        found += piece * _within(samples, a[near], v[near], tolerance).sum()
    return found, total


def fit_lawnmower(stops: FloatArray, lane_spacing: float,
                  observer: Observer = DEFAULT_OBSERVER) -> LawnmowerFit | None:
    """The observer's best lawnmower through the stops, or None if the stops show none."""
    if len(stops) < 2:
        return None
    log_fa, heading, centre, half = _best_lattice(stops / lane_spacing, observer.heading_step_deg)
    if log_fa > math.log(observer.false_alarm):
        return None
    heading, centre = _refine(stops / lane_spacing, heading, centre, half)
    u = np.array([math.cos(heading), math.sin(heading)])
    normal = np.array([-math.sin(heading), math.cos(heading)])
    cross = _along(stops, normal) / lane_spacing
    rel = _wrap(cross - centre)
    inlier = np.abs(rel) <= half
    # the lattice line through the inliers' mean offset, not the band's centre
    offset = centre + float(rel[inlier].mean())
    # the lawnmower spans every stop near its lanes, not only those in the narrow band
    near = inlier | (np.abs(_wrap(cross - offset)) <= max(half, 0.125))
    along = _along(stops[near], u)
    lanes = np.round(cross[near] - offset)
    crosses = (offset + np.arange(lanes.min(), lanes.max() + 1)) * lane_spacing
    starts = along.min() * u + crosses[:, None] * normal
    ends = along.max() * u + crosses[:, None] * normal
    heading %= math.pi
    if math.pi - heading < 1e-9:  # a refinement just below 0 wraps to pi
        heading = 0.0
    return LawnmowerFit(heading, offset * lane_spacing, 2 * half * lane_spacing, int(inlier.sum()), log_fa,
                        np.stack([starts, ends], axis=1))


def _log_binomial_tail(k: FloatArray, n: int, p: float) -> FloatArray:
    """``log P(X >= k)`` for ``X ~ Binomial(n, p)``, ``1 <= k <= n``: the regularised incomplete beta
    ``I_p(k, n - k + 1)``, as ``scipy.stats.binom.logsf(k - 1, n, p)`` takes it (both boost's ``ibeta``:
    the same bits), without importing scipy.stats (0.5 s, a seventh of a paper plan's command line)."""
    with np.errstate(divide="ignore"):  # a tail below the smallest float: log 0, as binom.logsf gives
        return np.asarray(np.log(betainc(k, n - k + 1, p)), dtype=np.float64)


def _best_lattice(points: FloatArray, heading_step_deg: float) -> tuple[float, float, float, float]:
    """The lattice (unit spacing) that ``points`` fit least likely by chance.

    Returns (log false alarm, heading in radians, phase of a lattice line, band
    half-width), phases in spacings.
    """
    n = len(points)
    headings = np.radians(np.arange(0.0, 180.0, heading_step_deg))
    normals = np.stack([-np.sin(headings), np.cos(headings)], axis=1)
    phase = np.mod(_along(points, normals), 1.0)  # (n, headings)
    extent = np.ptp(points, axis=0)
    diameter = float(np.hypot(extent[0], extent[1]))  # the bounding box's, within sqrt(2) of the true one
    tests = len(BAND_BINS) + 1

    def log_tries(band: float, offsets: float) -> float:
        # headings closer than band / diameter put the points in the same bands: not separate tries
        distinct = min(len(headings), max(1.0, math.pi * diameter / band))
        return math.log(distinct * offsets * tests)

    candidates: list[tuple[float, float, float, float]] = []
    bins = np.minimum((phase * PHASE_BINS).astype(np.int64), PHASE_BINS - 1)
    hist = np.zeros((len(headings), PHASE_BINS))
    np.add.at(hist, (np.broadcast_to(np.arange(len(headings)), bins.shape), bins), 1.0)
    for width in BAND_BINS:
        counts = hist.copy()  # counts[h, b]: points in bins b .. b + width - 1
        for j in range(1, width):
            counts += np.roll(hist, -j, axis=1)
        k = counts.max(axis=1)
        first = counts.argmax(axis=1)
        band = width / PHASE_BINS
        log_fa = _log_binomial_tail(k, n, band) + log_tries(band, PHASE_BINS / width)
        h = int(np.argmin(log_fa))
        candidates.append((float(log_fa[h]), float(headings[h]), (first[h] + width / 2) / PHASE_BINS, band / 2))
    # Rayleigh's test (tail ~ exp(-n R^2)) finds points spread about the lanes, too loosely for any band.
    resultant = np.exp(2j * np.pi * phase).mean(axis=0)
    log_fa = -n * np.abs(resultant) ** 2 + log_tries(0.5, 1.0)
    h = int(np.argmin(log_fa))
    candidates.append((float(log_fa[h]), float(headings[h]),
                       float(np.mod(np.angle(resultant[h]) / (2 * np.pi), 1.0)), 0.25))
    return min(candidates)


def _refine(points: FloatArray, heading: float, centre: float, half: float) -> tuple[float, float]:
    """Heading and phase fitted by least squares to the points in the band (unit spacing).

    The heading grid leaves up to half a step of error, which over a large area
    moves the far points out of the band; a heading error tilts the points'
    cross-track residuals against their along-track position.
    """
    u = np.array([math.cos(heading), math.sin(heading)])
    normal = np.array([-math.sin(heading), math.cos(heading)])
    rel = _wrap(_along(points, normal) - centre)
    inlier = np.abs(rel) <= half
    along = _along(points[inlier], u)
    if np.ptp(along) == 0.0:
        return heading, centre
    slope, intercept = np.polyfit(along, rel[inlier], 1)
    refined = (heading + float(slope), centre + float(intercept))
    normal = np.array([-math.sin(refined[0]), math.cos(refined[0])])
    # keep the refinement only if it loses no point from the band
    if int((np.abs(_wrap(_along(points, normal) - refined[1])) <= half).sum()) < int(inlier.sum()):
        return heading, centre
    return refined


def _along(points: FloatArray, directions: FloatArray) -> FloatArray:
    """``points @ directions.T``: each point's coordinate along each direction, ``(n,)`` or ``(n, m)``.

    Summed by einsum's own loops, not BLAS: OpenBLAS runs a product this size on every core
    and its threads then spin for a while, taking the second core from whatever else runs
    (a busy machine, the other workers of a sweep) for no gain with two terms a sum.
    """
    return np.asarray(np.einsum("ij,...j->i...", points, directions))


def _wrap(phase: FloatArray) -> FloatArray:
    """Phases (in spacings) to the nearest lattice line, in [-1/2, 1/2)."""
    return np.mod(phase + 0.5, 1.0) - 0.5


@numba.njit(cache=True)
def _within(samples: FloatArray, a: FloatArray, v: FloatArray, tolerance: float) -> npt.NDArray[np.bool_]:
    """For each sample, whether some segment a + t v (0 <= t <= 1) is within ``tolerance``."""
    covered = np.zeros(len(samples), dtype=np.bool_)
    tol2 = tolerance * tolerance
    for i in range(len(samples)):
        for k in range(len(a)):
            qx = samples[i, 0] - a[k, 0]
            qy = samples[i, 1] - a[k, 1]
            t = min(max((qx * v[k, 0] + qy * v[k, 1]) / (v[k, 0] * v[k, 0] + v[k, 1] * v[k, 1]), 0.0), 1.0)
            rx = qx - t * v[k, 0]
            ry = qy - t * v[k, 1]
            if rx * rx + ry * ry <= tol2:
                covered[i] = True
                break
    return covered


def _points(points: FloatArray, name: str) -> FloatArray:
    array = np.asarray(points, dtype=np.float64)
    if array.size == 0:
        return np.zeros((0, 2))
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name} must be an (n, 2) array of local metres (x north, y east), got shape {array.shape}")
    return array
