"""``auvgw evaluate``: plans per d_max, Monte Carlo per method, the report.

A scenario is planned at every requested ``d_max`` (same seed); a plan file
is evaluated at its own. Each (method, d_max) is one Monte Carlo on common
random numbers (``monte_carlo``); ``ukf_only`` carries no beacon, so it is
flown once and its figures repeated for every d_max. One Monte Carlo's
tracks are held at a time: what the report needs is reduced from them
before the next.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gateway.evaluation import monte_carlo
from gateway.evaluation.monte_carlo import METHODS, MonteCarloResult
from gateway.evaluation.report import Evaluation
from gateway.nav.models import FloatArray
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, load_scenario

D_MAX_M = (300.0, 500.0, 1000.0, 2000.0)
BAND_PERCENTILES = (5.0, 50.0, 95.0)
CURVE_EVERY_S = 10.0

Progress = Callable[[str, int, int], None]


def load_plans(target: str, d_max: Sequence[float], seed: int,
               d_max_given_as: str = "d_max") -> tuple[str, dict[float, Plan]]:
    """A plan file as it is, or a scenario (name or TOML) planned at every ``d_max``.

    Each ``d_max`` is read as the scenario's ``usbl.d_max_m`` (``d_max_given_as`` names it in
    errors), every one before the first plan: a bad last one costs no planning.
    """
    path = Path(target)
    if path.suffix == ".json":
        plan = Plan.read(path)
        return plan.scenario, {plan.d_max_m: plan}
    if not d_max:
        raise ValueError("no d_max to plan the scenario for")
    scenarios = {d: load_scenario(target, [Override("usbl.d_max_m", d, d_max_given_as)]) for d in d_max}
    return next(iter(scenarios.values())).name, {d: make_plan(sc, seed=seed) for d, sc in scenarios.items()}


def error_bands(result: MonteCarloResult, every: int) -> dict[str, list[float]]:
    """Percentiles over runs of the horizontal position error, every ``every`` poses."""
    est = result.estimate[:, ::every, :2].astype(np.float64)
    tru = result.truth[:, ::every, :2].astype(np.float64)
    error = np.hypot(est[..., 0] - tru[..., 0], est[..., 1] - tru[..., 1])
    bands = np.percentile(error, BAND_PERCENTILES, axis=0)
    return {f"error_p{p:02.0f}_m": b.tolist() for p, b in zip(BAND_PERCENTILES, bands, strict=True)}


def mean_counts(result: MonteCarloResult) -> FloatArray:
    return np.asarray(result.counts.mean(axis=0, dtype=np.float64))


def evaluate(target: str, runs: int, seed: int, d_max: Sequence[float] = D_MAX_M,
             methods: Sequence[str] = METHODS, delta: float = monte_carlo.DELTA,
             epsilon: float = monte_carlo.EPSILON, progress: Progress | None = None,
             cell_m: float = 10.0, d_max_given_as: str = "d_max") -> Evaluation:
    monte_carlo.check_runs(runs)  # before the planning, not after it
    name, plans = load_plans(target, d_max, seed, d_max_given_as)
    rows: list[dict[str, Any]] = []
    maps: dict[tuple[str, float], FloatArray] = {}
    flown: dict[str, tuple[dict[str, Any], FloatArray]] = {}  # ukf_only, once
    grid = None
    options: dict[str, Any] = {"delta": delta, "epsilon": epsilon, "cell_m": cell_m}
    for d, plan in sorted(plans.items()):
        for method in methods:
            if method == "ukf_only" and method in flown:
                row, counts = flown[method]
                rows.append({**row, "d_max_m": d})
                maps[(method, d)] = counts
                continue
            label = f"{method}, d_max {d:g} m"
            callback = None if progress is None else _labelled(progress, label)
            result = monte_carlo.simulate(plan, method, runs, seed, progress=callback, cell_size_m=cell_m)
            row = monte_carlo.metrics_row(result, plan, delta, epsilon, curve_every_s=CURVE_EVERY_S)
            every = max(round(CURVE_EVERY_S / result.step_s), 1)
            row["curves"].update(error_bands(result, every))
            counts = mean_counts(result)
            grid = result.grid
            del result  # one Monte Carlo's tracks at a time
            rows.append(row)
            maps[(method, d)] = counts
            if method == "ukf_only":
                flown[method] = (row, counts)
    assert grid is not None, "no method to evaluate"
    return Evaluation(scenario=name, runs=runs, seed=seed, options=options, plans=plans, rows=rows,
                      maps=maps, grid=grid)


def _labelled(progress: Progress, label: str) -> Callable[[int, int], None]:
    def callback(done: int, total: int) -> None:
        progress(label, done, total)
    return callback
