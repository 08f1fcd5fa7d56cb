"""Predicted side-scan coverage of a plan from its predicted error (issue 12, parts 1 and 2).

The sonar sees ``swath`` metres either side of the **true** track, and the
AUV steers its **estimate** onto the lanes, so a lane is swept where the
navigation error puts it. Coverage is lost in three ways, each from the
predicted error covariance along the path (``pass_prediction.PassPredictor``, with the fixes
the vehicle hears from the plan's beacons, ``pass_prediction.heard_beacons``):

* **Between neighbouring lanes** (a *strip*): lanes ``g`` apart with swaths
  overlapping by ``o = 2 swath - g`` leave a gap wherever their relative
  cross-track offset ``D`` (the later pass's error less the earlier's, across
  the lanes) exceeds ``o``. ``D`` is Gaussian with variance
  ``s1 + s2 - 2 c12``: the two passes' cross-track variances less twice their
  cross-covariance. Two passes minutes apart with no fix between share most
  of their error (it drifts slowly), so the relative error, not the absolute
  one, decides; a fix between them decorrelates them. The strip is covered
  with probability ``Phi(o / sd(D))`` and loses ``E[max(D - o, 0)]`` metres of
  width.
* **At the target's edges along the lanes**: an outer lane ``a`` metres inside
  the boundary leaves it dark when it drifts inward by more than
  ``swath - a`` (drifting outward sweeps water outside the target). Edges of
  keep-outs are not counted: drifting either way there trades swept margin
  for swept margin.
* **At the lane ends on the boundary**: the sonar starts and stops where the
  estimate passes the lane's ends, so an along-track error shifts the swept
  length: over the lane's width, ``E[max(X - m, 0)]`` metres lost per end,
  ``m`` how far in from the end the target begins (five offsets across the
  width: a lane on a slanted edge runs past the target on one side of its
  strip; 0 where the edge is square to the lane, ``sd_along / sqrt(2 pi)``).

The expected covered fraction is what the plan flown exactly covers (its
nominal track painted on the evaluation's 10 m grid) less the expected
losses over the target's area. For eq. 10's ``P(C >= 1 - delta)`` the
covered fraction is taken as Gaussian with the losses' spread, each lane
pair's (and each edge's) samples fully correlated with each other and the
pairs independent.

The samples are taken along every lane every ``sample_m`` metres; each looks
``1.6`` lane spacings across (``+n``, one fixed side for parallel lanes) for
its neighbour, so each strip is counted once, from the lane on its ``-n``
side. Assumptions: the filter's predicted covariance is the error the
vehicle has (a consistent filter), its mean is zero (the eq. 4 bias is
negligible with a compass), and the guidance follows the estimate exactly.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.special import ndtr
from shapely.geometry import Polygon

from gateway.evaluation.coverage import BoolArray, coverage_counts, target_grid
from gateway.nav.error_segments import StepModel
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray
from gateway.nav.pass_prediction import PassCovariances, PassPredictor
from gateway.nav.prediction import NominalPath
from gateway.planning.lanes import Lane
from gateway.planning.plan import is_swept

SAMPLE_M = 50.0
END_OFFSETS = 5  # across a lane's width at an end on the boundary: where the target begins
LOOK_ACROSS = 1.6  # lane spacings: how far across a sample looks for its neighbour
_MIN_ACROSS = 0.3  # lane spacings: nearer than this is the same pass (a contour chain's joint)
_SQRT_2PI = math.sqrt(2.0 * math.pi)

IntArray = np.ndarray


@dataclass(frozen=True)
class CoverageGeometry:
    """Where coverage can be lost, from the lanes and the target (independent of the beacons)."""

    strip_steps: IntArray  # (S, 2) path steps of the two passes (earlier, later)
    strip_normal: FloatArray  # (S, 2) unit vector across the lanes
    strip_overlap: FloatArray  # (S,) metres the nominal swaths overlap (2 swath - gap)
    strip_length: FloatArray  # (S,) metres of lane the sample stands for
    strip_group: IntArray  # (S,) lane pair
    edge_steps: IntArray  # (E,)
    edge_normal: FloatArray  # (E, 2) unit vector from the lane towards the boundary
    edge_margin: FloatArray  # (E,) swath - distance to the boundary
    edge_length: FloatArray  # (E,)
    edge_group: IntArray  # (E,)
    end_steps: IntArray  # (N,)
    end_along: FloatArray  # (N, 2) unit vector along the lane
    end_width: FloatArray  # (N,) metres of target the end stands for
    end_margin: FloatArray  # (N, END_OFFSETS) across the width: how far in the target begins
    target_area_m2: float
    planned_fraction: float  # the nominal track painted on the grid

    @property
    def samples(self) -> int:
        return len(self.strip_steps) + len(self.edge_steps) + len(self.end_steps)


@dataclass(frozen=True)
class CoveragePrediction:
    covered_fraction: float  # expected share of the target covered at least once
    planned_fraction: float  # the plan flown exactly
    covered_sd: float  # spread of the covered fraction over missions (the model's)
    p_coverage: float  # eq. 10: P(C >= 1 - delta)
    delta: float
    strip_probability: FloatArray  # (S,) each strip covered
    edge_probability: FloatArray  # (E,) each edge strip covered
    loss_by_kind: dict[str, float]  # share of the target lost: strips, edges, ends

    @property
    def share_of_planned(self) -> float:
        """The expected coverage as a fraction of what the plan flown exactly covers."""
        return self.covered_fraction / self.planned_fraction if self.planned_fraction > 0 else 0.0


def lane_start_distances(route: list[tuple[float, float, str]], lanes: list[Lane]) -> FloatArray:
    """Distance along the route at which each lane (in visiting order) starts."""
    pts = np.array([(x, y) for x, y, _ in route])
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    out = np.zeros(len(lanes))
    m = 0
    for w, (x, y, kind) in enumerate(route):
        if m < len(lanes) and kind in ("lane_start", "lane") and math.dist((x, y), lanes[m].start) < 1e-6:
            out[m] = cum[w]
            m += 1
    if m != len(lanes):
        raise ValueError(f"the route passes {m} of the {len(lanes)} lanes' starts in order")
    return out


def nominal_sonar(route: list[tuple[float, float, str]], path: NominalPath, speed: float,
                  step_s: float) -> BoolArray:
    """Per pose of ``path``: whether it lies on a swept leg (``monte_carlo.nominal_track``'s rule)."""
    pts = np.array([(x, y) for x, y, _ in route])
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    kinds = [k for _, _, k in route]
    swept = np.array([is_swept(a, b) for a, b in itertools.pairwise(kinds)] + [False])
    s = np.minimum(np.arange(len(path.xy)) * speed * step_s, cum[-1])
    after = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(swept) - 1)
    before = np.clip(np.searchsorted(cum, s, side="left") - 1, 0, len(swept) - 1)
    return np.asarray(swept[after] | swept[before])


def coverage_geometry(route: list[tuple[float, float, str]], lanes: list[Lane], path: NominalPath,
                      target: Polygon, swath: float, spacing: float, direction: float, speed: float,
                      step_s: float, sample_m: float = SAMPLE_M, cell_m: float = 10.0) -> CoverageGeometry:
    n_steps = len(path.u)
    starts = lane_start_distances(route, lanes)
    step_len = speed * step_s
    a = np.array([lane.start for lane in lanes], dtype=np.float64)
    b = np.array([lane.end for lane in lanes], dtype=np.float64)
    v = b - a
    length = np.hypot(v[:, 0], v[:, 1])
    u = v / np.maximum(length, 1e-9)[:, None]
    across = np.array([-math.sin(direction), math.cos(direction)])
    normal = np.column_stack([-u[:, 1], u[:, 0]])
    normal *= np.where(normal @ across >= 0.0, 1.0, -1.0)[:, None]

    # samples along every lane
    counts = np.maximum(np.ceil(length / sample_m).astype(int), 1)
    lane_of = np.repeat(np.arange(len(lanes)), counts)
    index = np.arange(len(lane_of)) - np.repeat(np.cumsum(counts) - counts, counts)
    piece = length[lane_of] / counts[lane_of]
    along = (index + 0.5) * piece
    p = a[lane_of] + along[:, None] * u[lane_of]
    n = normal[lane_of]
    step = np.clip(np.round((starts[lane_of] + along) / step_len).astype(np.int64), 0, n_steps)

    # candidate lanes for a sample's ray: the lanes whose bounding box, in the sweep's frame (where lanes
    # and rays run along the axes and boxes are thin), meets its own lane's box grown by the ray's reach.
    # A superset of the lanes any of its rays can meet; the exact test below decides.
    c, s_ = math.cos(direction), math.sin(direction)
    turn = np.array([[c, -s_], [s_, c]])  # row vectors times this: turned by -direction
    ar, br = a @ turn, b @ turn
    lo_r, hi_r = np.minimum(ar, br), np.maximum(ar, br)
    reach = LOOK_ACROSS * spacing
    grow = reach + 1e-6 * max(spacing, 1.0)
    lane_tree = shapely.STRtree(shapely.box(lo_r[:, 0], lo_r[:, 1], hi_r[:, 0], hi_r[:, 1]))
    near_of, near = lane_tree.query(shapely.box(lo_r[:, 0] - grow, lo_r[:, 1] - grow,
                                                hi_r[:, 0] + grow, hi_r[:, 1] + grow))
    keep = near_of != near  # a lane is not its own neighbour
    by_lane = np.argsort(near_of[keep], kind="stable")
    near_of, near = near_of[keep][by_lane], near[keep][by_lane]
    # every (sample, candidate) pair: each sample of lane i against each lane near i
    first = np.searchsorted(near_of, lane_of, side="left")
    reps = np.searchsorted(near_of, lane_of, side="right") - first
    cand_s = np.repeat(np.arange(len(lane_of)), reps)
    cand_j = near[np.arange(len(cand_s)) + np.repeat(first - (np.cumsum(reps) - reps), reps)]

    def neighbour(sign: float) -> tuple[FloatArray, IntArray, FloatArray]:
        """Distance across to the nearest other lane on the ``sign * n`` side, that lane, where on it."""
        d = sign * n  # (S, 2) ray directions
        s, j = cand_s, cand_j
        # p + t d = a_j + lam v_j  ->  [d, -v_j] [t, lam]^T = a_j - p
        ds, vj = d[s], v[j]
        det = ds[:, 0] * (-vj[:, 1]) - ds[:, 1] * (-vj[:, 0])
        rx = a[j, 0] - p[s, 0]
        ry = a[j, 1] - p[s, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (rx * (-vj[:, 1]) - ry * (-vj[:, 0])) / det
            lam = (ds[:, 0] * ry - ds[:, 1] * rx) / det
        ok = (np.abs(det) > 1e-9) & (lam >= 0.0) & (lam <= 1.0) & (t > _MIN_ACROSS * spacing) & (t <= reach)
        s, j, t, lam = s[ok], j[ok], t[ok], lam[ok]
        # per sample the nearest, ties to the lower lane index
        order = np.lexsort((j, t, s))
        first = order[np.r_[True, s[order][1:] != s[order][:-1]]] if order.size else order
        gap = np.full(len(p), np.inf)
        other = np.zeros(len(p), dtype=np.int64)
        other_along = np.full(len(p), np.nan)
        gap[s[first]] = t[first]
        other[s[first]] = j[first]
        other_along[s[first]] = lam[first] * length[j[first]]
        return gap, other, other_along

    gap, other, other_along = neighbour(1.0)
    has = np.isfinite(gap)
    other_step = np.clip(np.round((starts[other] + np.where(has, other_along, 0.0)) / step_len).astype(np.int64),
                         0, n_steps)
    pair = np.column_stack([np.minimum(step, other_step), np.maximum(step, other_step)])[has]
    strip_group = (lane_of * len(lanes) + other)[has]

    # edges: a side with no neighbour lane, the target's boundary within the swath
    back, _, _ = neighbour(-1.0)
    boundary = target.exterior
    edge_rows, edge_dirs, edge_dist, edge_group = [], [], [], []
    for sign, free in ((1.0, ~has), (-1.0, ~np.isfinite(back))):
        rows = np.flatnonzero(free)
        if not rows.size:
            continue
        tips = p[rows] + sign * swath * n[rows]
        rays = shapely.linestrings(np.stack([p[rows], tips], axis=1))
        hits = shapely.intersection(rays, boundary)
        dist = shapely.distance(shapely.points(p[rows]), hits)
        near = ~shapely.is_empty(hits) & (dist <= swath)
        edge_rows.append(rows[near])
        edge_dirs.append(sign * n[rows[near]])
        edge_dist.append(dist[near])
        edge_group.append(lane_of[rows[near]] * 2 + (sign > 0))
    er = np.concatenate(edge_rows) if edge_rows else np.zeros(0, dtype=np.int64)

    # lane ends on the boundary: a lane's first start and last end (not a chain's joints)
    chained = np.hypot(*(a[1:] - b[:-1]).T) < 1e-6  # lane m + 1 starts where lane m ends
    # in visiting order: lane m's start (2 m) unless lane m - 1 chains into it, its end (2 m + 1) unless it chains on
    end_id = np.flatnonzero(np.column_stack([~np.r_[False, chained], ~np.r_[chained, False]]).ravel())
    end_lane, at_end = end_id // 2, end_id % 2 == 1
    point = np.where(at_end[:, None], b[end_lane], a[end_lane])
    on_boundary = shapely.distance(boundary, shapely.points(point)) <= swath
    end_lane, at_end, point = end_lane[on_boundary], at_end[on_boundary], point[on_boundary]
    end_distance = starts[end_lane] + np.where(at_end, length[end_lane], 0.0)
    end_steps = np.clip(np.round(end_distance / step_len), 0, n_steps).astype(np.int64)
    end_along = u[end_lane] * np.where(at_end, -1.0, 1.0)[:, None]  # inward
    end_margin = _target_begins(target, boundary, point, end_along, normal[end_lane], spacing, length[end_lane])

    grid = target_grid(target, cell_m)
    sonar = nominal_sonar(route, path, speed, step_s)
    poses = np.column_stack([path.xy, path.theta])[None]
    planned = coverage_counts(grid, poses, swath, sonar[None])
    inside = grid.inside
    planned_fraction = float(np.mean(planned[0][inside] > 0))
    return CoverageGeometry(
        strip_steps=pair, strip_normal=n[has], strip_overlap=2.0 * swath - gap[has], strip_length=piece[has],
        strip_group=strip_group,
        edge_steps=step[er], edge_normal=np.concatenate(edge_dirs) if edge_dirs else np.zeros((0, 2)),
        edge_margin=swath - (np.concatenate(edge_dist) if edge_dist else np.zeros(0)),
        edge_length=piece[lane_of[er]] if er.size else np.zeros(0),
        edge_group=np.concatenate(edge_group) if edge_group else np.zeros(0, dtype=np.int64),
        end_steps=end_steps, end_along=end_along, end_width=np.full(len(end_steps), spacing),
        end_margin=end_margin,
        target_area_m2=float(inside.sum()) * cell_m * cell_m, planned_fraction=planned_fraction)


def _target_begins(target: Polygon, boundary: shapely.LinearRing, end: FloatArray, inward: FloatArray,
                   normal: FloatArray, width: float, reach: FloatArray) -> FloatArray:
    """At ``END_OFFSETS`` offsets across the width of each lane end (N, 2) (its lane ``inward`` and
    ``reach`` long): how far in from the end the target begins: 0 where the target reaches the end,
    the lane's length where the lane misses it there. (N, END_OFFSETS)."""
    offsets = ((np.arange(END_OFFSETS) + 0.5) / END_OFFSETS - 0.5) * width
    q = end[:, None, :] + offsets[None, :, None] * normal[:, None, :]  # (N, END_OFFSETS, 2)
    tip = q + reach[:, None, None] * inward[:, None, :]
    flat_q, flat_tip = q.reshape(-1, 2), tip.reshape(-1, 2)
    out = np.zeros(len(flat_q))
    outside = np.flatnonzero(~shapely.contains_xy(target, flat_q[:, 0], flat_q[:, 1]))
    hits = shapely.intersection(shapely.linestrings(np.stack([flat_q[outside], flat_tip[outside]], axis=1)), boundary)
    missed = shapely.is_empty(hits)
    out[outside] = np.where(missed, np.repeat(reach, END_OFFSETS)[outside],
                            shapely.distance(shapely.points(flat_q[outside]), hits))
    return out.reshape(-1, END_OFFSETS)


def expected_excess(sd: FloatArray, threshold: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Mean and variance of ``max(X - threshold, 0)`` for ``X ~ N(0, sd^2)`` (elementwise)."""
    sd = np.maximum(np.asarray(sd, dtype=np.float64), 1e-12)
    z = -np.asarray(threshold, dtype=np.float64) / sd
    cdf = ndtr(z)
    pdf = np.exp(-0.5 * z * z) / _SQRT_2PI
    mean = sd * (z * cdf + pdf)
    second = sd * sd * ((z * z + 1.0) * cdf + z * pdf)
    return mean, np.maximum(second - mean * mean, 0.0)


def _project(cov: FloatArray, d: FloatArray) -> FloatArray:
    """``d^T C d`` for stacks of 2x2 ``C`` and unit vectors ``d``."""
    return np.asarray(np.einsum("si,sij,sj->s", d, cov, d))


def sample_steps(geom: CoverageGeometry) -> tuple[IntArray, IntArray]:
    """The steps whose covariance the model reads (strips' earlier, later, edges, ends) and the strip pairs."""
    s_steps = geom.strip_steps
    return np.concatenate([s_steps[:, 0], s_steps[:, 1], geom.edge_steps, geom.end_steps]), s_steps


def pass_predictor(geom: CoverageGeometry, path: NominalPath, params: FilterParams, p0: FloatArray,
                   model: StepModel | None = None) -> PassPredictor:
    """The error prediction at the steps and pairs the model reads, for any set of beacons (``model``:
    the path's ``StepModel``, when the caller has it)."""
    return PassPredictor(path, params, p0, *sample_steps(geom), model)


def predict_coverage(geom: CoverageGeometry, cov: PassCovariances, delta: float = 0.1) -> CoveragePrediction:
    """The coverage the predicted error ``cov`` at ``sample_steps(geom)`` gives (see the module's docstring)."""
    s_steps = geom.strip_steps
    ns = len(s_steps)
    ne = len(geom.edge_steps)
    p_first, p_second = cov.position[:ns], cov.position[ns:2 * ns]
    p_edge, p_end = cov.position[2 * ns:2 * ns + ne], cov.position[2 * ns + ne:]
    n = geom.strip_normal
    rel_var = _project(p_first, n) + _project(p_second, n) - 2.0 * _project(cov.cross, n)
    rel_sd = np.sqrt(np.maximum(rel_var, 0.0))
    strip_mean, strip_var = expected_excess(rel_sd, geom.strip_overlap)
    edge_sd = np.sqrt(np.maximum(_project(p_edge, geom.edge_normal), 0.0))
    edge_mean, edge_var = expected_excess(edge_sd, geom.edge_margin)
    end_sd = np.sqrt(np.maximum(_project(p_end, geom.end_along), 0.0))
    part_mean, part_var = expected_excess(np.repeat(end_sd[:, None], END_OFFSETS, axis=1), geom.end_margin)
    # each end's offsets move together: the mean and the spread of the sum of its parts
    end_mean = part_mean.mean(axis=1)
    end_var = np.sqrt(part_var).mean(axis=1) ** 2

    area = geom.target_area_m2
    losses = {"strips": float(np.sum(strip_mean * geom.strip_length)) / area,
              "edges": float(np.sum(edge_mean * geom.edge_length)) / area,
              "ends": float(np.sum(end_mean * geom.end_width)) / area}
    covered = max(geom.planned_fraction - sum(losses.values()), 0.0)
    # spread: a group's samples move together, groups independently
    spread = 0.0
    for sd, length, group in ((np.sqrt(strip_var), geom.strip_length, geom.strip_group),
                              (np.sqrt(edge_var), geom.edge_length, geom.edge_group)):
        if len(group):
            spread += float(np.sum(np.bincount(np.unique(group, return_inverse=True)[1], sd * length) ** 2))
    spread += float(np.sum((np.sqrt(end_var) * geom.end_width) ** 2))
    covered_sd = math.sqrt(spread) / area
    threshold = 1.0 - delta
    if covered_sd > 0.0:
        p_cov = float(ndtr((covered - threshold) / covered_sd))
    else:
        p_cov = float(covered >= threshold)
    with np.errstate(divide="ignore", invalid="ignore"):
        strip_p = ndtr(geom.strip_overlap / np.maximum(rel_sd, 1e-12))
        edge_p = ndtr(geom.edge_margin / np.maximum(edge_sd, 1e-12))
    return CoveragePrediction(covered, geom.planned_fraction, covered_sd, p_cov, delta, strip_p, edge_p, losses)
