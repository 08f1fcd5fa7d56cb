"""Monte Carlo metrics of the paper's section 5: coverage (eq. 10), RMSE (eq. 11), end points, calibrations.

Pure numpy over a leading axis of runs. Coverage counts come from
``gateway.evaluation.coverage.coverage_counts``: int (R, n_x, n_y) with a
cell mask (n_x, n_y) of the target; tracks are (R, n, 2) of north, east
metres on one time grid shared by all runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gateway.evaluation.coverage import BoolArray, IntArray
from gateway.nav.models import FloatArray

# A covered fraction equal to 1 - delta must count as reaching it, whichever way the two roundings went.
_ROUNDING = 1e-12


@dataclass(frozen=True)
class PerRun:
    """One value per Monte Carlo run, and their mean over runs."""

    values: FloatArray

    @property
    def mean(self) -> float:
        return float(np.mean(self.values))


def covered_once_fraction(counts: npt.NDArray[np.integer], mask: BoolArray) -> PerRun:
    """Fraction ``C`` of the target's cells seen at least once, per run (paper Fig. 7, "minimum coverage")."""
    return PerRun(np.mean(_target_cells(counts, mask) >= 1, axis=1, dtype=np.float64))


def mean_coverage(counts: npt.NDArray[np.integer], mask: BoolArray) -> PerRun:
    """Mean number of passes over the target's cells, per run (paper Fig. 7, "average coverage")."""
    return PerRun(np.mean(_target_cells(counts, mask), axis=1, dtype=np.float64))


def max_coverage(counts: npt.NDArray[np.integer], mask: BoolArray) -> PerRun:
    """Largest number of passes over any target cell, per run (the paper's "14-fold redundant coverage")."""
    return PerRun(np.max(_target_cells(counts, mask), axis=1).astype(np.float64))


def coverage_histogram(counts: npt.NDArray[np.integer], mask: BoolArray, max_count: int | None = None) -> FloatArray:
    """Number of target cells seen exactly 0, 1, 2, ... times, averaged over runs (paper Fig. 8).

    Entry ``c`` is the mean over runs of the cells with count ``c``; with
    ``max_count`` the last entry gathers every count at or above it,
    otherwise the histogram runs to the largest count of any run.
    """
    cells = _target_cells(counts, mask)
    top = int(cells.max(initial=0)) if max_count is None else max_count
    if top < 0:
        raise ValueError(f"max_count must be at least 0, got {max_count}")
    # Counts are small (a handful of passes), so one comparison per value beats a bincount over int64 copies.
    histogram = np.array([np.count_nonzero(cells == c) for c in range(top)] + [np.count_nonzero(cells >= top)],
                         dtype=np.float64)
    return np.asarray(histogram / cells.shape[0])


@dataclass(frozen=True)
class CoverageProbability:
    """Paper eq. 10, ``P(C >= 1 - delta) >= 1 - epsilon``, estimated over the runs.

    ``C`` is a run's covered fraction, ``delta`` the share of the target a
    mission may leave unseen and ``epsilon`` the share of missions allowed to
    fall short of that: ``probability`` is the share of runs with
    ``C >= 1 - delta`` and ``meets`` whether it reaches ``1 - epsilon``
    (Algorithm 1 step 4 compares this probability with its ``P_max``).
    """

    probability: float
    delta: float
    epsilon: float
    runs: int

    @property
    def meets(self) -> bool:
        return self.probability >= 1.0 - self.epsilon


def p_coverage(covered_fractions: FloatArray | Sequence[float], delta: float, epsilon: float) -> CoverageProbability:
    """``P(C >= 1 - delta)`` over runs (paper eq. 10), and whether it reaches ``1 - epsilon``.

    The paper's Fig. 7 aims at 90 % coverage (``delta = 0.1``); it gives no
    ``epsilon``, which is the mission's tolerance for falling short.
    """
    c = np.asarray(covered_fractions, dtype=np.float64)
    if c.ndim != 1 or c.size == 0:
        raise ValueError(f"covered_fractions must be a non-empty 1-D array, one per run, got shape {c.shape}")
    for name, value in (("delta", delta), ("epsilon", epsilon)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must lie in [0, 1] (paper eq. 10), got {value}")
    probability = float(np.mean(c >= 1.0 - delta - _ROUNDING))
    return CoverageProbability(probability, delta, epsilon, int(c.size))


def squared_error_sums(estimate: FloatArray, truth: FloatArray,
                       last: IntArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Per time step: the squared horizontal errors summed over the runs still on their own mission,
    and how many those are, each (n,). Run ``r``'s mission is its poses ``0..last[r]`` (all without
    ``last``): a run that has reached its end is frozen there while the others go on, and counting
    those poses would weigh its end-point error once more per step the slowest run takes."""
    squared = _squared_errors(estimate, truth)
    if last is None:
        return squared.sum(axis=0), np.full(squared.shape[1], float(squared.shape[0]))
    on = np.arange(squared.shape[1])[None, :] <= np.asarray(last)[:, None]
    return np.where(on, squared, 0.0).sum(axis=0), on.sum(axis=0).astype(np.float64)


def rmse_over_time(estimate: FloatArray, truth: FloatArray, last: IntArray | None = None) -> FloatArray:
    """Horizontal RMSE across runs at every time step (paper eq. 11, Fig. 10): (n,) metres; with
    ``last``, across the runs still on their mission (``squared_error_sums``; NaN where none is)."""
    total, count = squared_error_sums(estimate, truth, last)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(np.sqrt(total / count))


def rmse(estimate: FloatArray, truth: FloatArray, last: IntArray | None = None) -> float:
    """Horizontal RMSE over every run and time step (paper eq. 11 over the whole mission); with
    ``last``, over each run's own mission (``squared_error_sums``)."""
    total, count = squared_error_sums(estimate, truth, last)
    return float(np.sqrt(total.sum() / count.sum()))


def endpoint_errors(estimate: FloatArray, truth: FloatArray) -> FloatArray:
    """Horizontal error at the last time step of each run (paper Fig. 11): (R,) metres."""
    return np.asarray(np.sqrt(_squared_errors(estimate, truth)[:, -1]))


@dataclass(frozen=True)
class Spread:
    """Summary of a distribution over runs."""

    mean: float
    p50: float
    p95: float
    max: float


def spread(values: FloatArray | Sequence[float]) -> Spread:
    """Mean, median, 95th percentile and maximum (e.g. of ``endpoint_errors``)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise ValueError("spread of no values: give at least one run")
    p50, p95 = np.percentile(v, [50.0, 95.0])
    return Spread(float(v.mean()), float(p50), float(p95), float(v.max()))


@dataclass(frozen=True)
class CalibrationSuccess:
    """Which planned calibration points each run got a fix at: ``hits`` (R, m)."""

    hits: BoolArray

    @property
    def per_run(self) -> FloatArray:
        """Share of the planned points each run calibrated at (NaN when none were planned)."""
        if self.hits.shape[1] == 0:
            return np.full(self.hits.shape[0], np.nan)
        return np.asarray(self.hits.mean(axis=1, dtype=np.float64))

    @property
    def per_point(self) -> FloatArray:
        """Share of runs that calibrated at each planned point."""
        return np.asarray(self.hits.mean(axis=0, dtype=np.float64))

    @property
    def rate(self) -> float:
        """Share of all (run, planned point) pairs with a fix: the calibration success rate."""
        return float(self.hits.mean()) if self.hits.size else float("nan")


def calibration_success(planned_fix_steps: npt.ArrayLike, obtained_fix_steps_per_run: Sequence[npt.ArrayLike],
                        window: float) -> CalibrationSuccess:
    """A planned calibration succeeds in a run that got at least one fix within ``window`` of it.

    ``planned_fix_steps`` (m,) are the planned times of the calibrations
    (steps or seconds); ``obtained_fix_steps_per_run`` holds, for every run,
    the times of the fixes it accepted, in the same unit and any order. The
    comparison is inclusive: ``|fix - planned| <= window``.
    """
    planned = np.asarray(planned_fix_steps, dtype=np.float64).reshape(-1)
    if not window >= 0.0:
        raise ValueError(f"window must be at least 0, got {window}")
    runs = len(obtained_fix_steps_per_run)
    per_run = [np.asarray(f, dtype=np.float64).reshape(-1) for f in obtained_fix_steps_per_run]
    fixes = np.concatenate(per_run) if runs else np.zeros(0)
    run_of_fix = np.repeat(np.arange(runs), [f.size for f in per_run])
    # Every fix against every planned point (fixes x points is small: tens of
    # fixes per run), then "any" per run by counting matches into the run's row.
    near = np.abs(fixes[:, None] - planned[None, :]) <= window
    matches = np.zeros((runs, planned.size), dtype=np.int64)
    np.add.at(matches, run_of_fix, near.astype(np.int64))
    return CalibrationSuccess(matches > 0)


def _target_cells(counts: npt.NDArray[np.integer], mask: BoolArray) -> npt.NDArray[np.integer]:
    if counts.ndim != 3 or counts.shape[1:] != mask.shape:
        raise ValueError(f"counts must be (runs, {mask.shape[0]}, {mask.shape[1]}) to match the mask, "
                         f"got shape {counts.shape}")
    if not mask.any():
        raise ValueError("the cell mask selects no cell: the target is smaller than one cell or off the grid")
    return counts[:, mask]


def _squared_errors(estimate: FloatArray, truth: FloatArray) -> FloatArray:
    est, tru = np.asarray(estimate, dtype=np.float64), np.asarray(truth, dtype=np.float64)
    if est.shape != tru.shape or est.ndim != 3 or est.shape[2] != 2:
        raise ValueError(f"estimate and truth must both be (runs, steps, 2) north, east; "
                         f"got {est.shape} and {tru.shape}")
    d = est - tru
    return np.asarray(d[..., 0] ** 2 + d[..., 1] ** 2)
