"""``auvgw evaluate``: plans per d_max, Monte Carlo per method, the report.

A scenario is planned at every requested ``d_max`` (same seed); a plan file
is evaluated at its own. Each (method, d_max) is one Monte Carlo on common
random numbers (``monte_carlo``); ``ukf_only`` carries no beacon, so it is
flown once and its figures repeated for every d_max. One Monte Carlo's
tracks are held at a time: what the report needs is reduced from them
before the next.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gateway.evaluation import monte_carlo
from gateway.evaluation.bounds import check_runs
from gateway.evaluation.monte_carlo import METHODS, MonteCarloResult
from gateway.evaluation.report import Evaluation
from gateway.nav.models import FloatArray
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, load_scenario

# The trade-off curves (report.json beacon_curves): the proposed placement at Algorithm 1's threshold and
# at these multiples of the plan's own, each flown with the curve's runs; random placement at these
# multiples of the plan's count, averaged over CURVE_DRAWS layouts flown with a third of the curve's runs
# each. Layouts of one count differ by a point of coverage and more, and a hundred runs of one layout
# pin it to a tenth of that: the spread of the layouts, not of the runs, decides the random curve.
CURVE_THRESHOLD_FACTORS = (1.5, 1.0 / 1.5, 1.0 / 2.25)
CURVE_COUNT_FACTORS = (1.0, 1.5, 2.0, 3.0)
CURVE_COUNTS_WITHOUT_BEACONS = (2, 4, 8, 16)
CURVE_DRAWS = 6
CURVE_RUNS_PER_DRAW = 1.0 / 3.0

D_MAX_M = (300.0, 500.0, 1000.0, 2000.0)
BAND_PERCENTILES = (5.0, 50.0, 95.0)
CURVE_EVERY_S = 10.0

Progress = Callable[[str, int, int], None]


def load_plans(target: str, d_max: Sequence[float], seed: int,
               d_max_given_as: str = "d_max") -> tuple[str, dict[float, Plan]]:
    return _load(target, d_max, seed, d_max_given_as)[:2]


def _load(target: str, d_max: Sequence[float], seed: int,
          d_max_given_as: str = "d_max") -> tuple[str, dict[float, Plan], dict[float, Any]]:
    """A plan file as it is, or a scenario (name or TOML) planned at every ``d_max``.

    Each ``d_max`` is read as the scenario's ``usbl.d_max_m`` (``d_max_given_as`` names it in
    errors), every one before the first plan: a bad last one costs no planning.
    """
    path = Path(target)
    if path.suffix == ".json":
        plan = Plan.read(path)
        return plan.scenario, {plan.d_max_m: plan}, {}
    if not d_max:
        raise ValueError("no d_max to plan the scenario for")
    scenarios = {d: load_scenario(target, [Override("usbl.d_max_m", d, d_max_given_as)]) for d in d_max}
    return (next(iter(scenarios.values())).name, {d: make_plan(sc, seed=seed) for d, sc in scenarios.items()},
            scenarios)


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
             cell_m: float = 10.0, d_max_given_as: str = "d_max", curve_runs: int = 0) -> Evaluation:
    """The Monte Carlo of every method at every d_max; with ``curve_runs``, also the trade-off curves
    (``beacon_curves``: covered fraction and RMSE against the beacons, proposed and random)."""
    check_runs(runs)  # before the planning, not after it
    if curve_runs:
        check_runs(curve_runs)
    name, plans, scenarios = _load(target, d_max, seed, d_max_given_as)
    rows: list[dict[str, Any]] = []
    maps: dict[tuple[str, float], FloatArray] = {}
    flown: dict[str, tuple[dict[str, Any], FloatArray]] = {}  # ukf_only, once
    grid = None
    options: dict[str, Any] = {"delta": delta, "epsilon": epsilon, "cell_m": cell_m}
    for d, plan in sorted(plans.items()):
        for method in methods:
            if method == "ukf_only" and method in flown:
                row, counts = flown[method]
                rows.append({**row, "d_max_m": d, **plan_facts(plan)})
                maps[(method, d)] = counts
                continue
            label = f"{method}, d_max {d:g} m"
            callback = None if progress is None else _labelled(progress, label)
            result = monte_carlo.simulate(plan, method, runs, seed, progress=callback, cell_size_m=cell_m)
            row = monte_carlo.metrics_row(result, plan, delta, epsilon, curve_every_s=CURVE_EVERY_S)
            row.update(plan_facts(plan))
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
    curves: dict[str, Any] = {}
    if curve_runs:
        options["curve_runs"] = curve_runs
        for d, plan in sorted(plans.items()):
            callback = None if progress is None else _labelled(progress, f"beacon curves, d_max {d:g} m")
            curves[f"{d:g}"] = beacon_curves(plan, scenarios.get(d), curve_runs, seed, delta, epsilon, callback)
    return Evaluation(scenario=name, runs=runs, seed=seed, options=options, plans=plans, rows=rows,
                      maps=maps, grid=grid, beacon_curves=curves)


def plan_facts(plan: Plan) -> dict[str, Any]:
    """What each row repeats of its d_max's plan: prediction, the coverage model's figures, concealment."""
    return {"prediction": plan.prediction, "coverage_target": plan.coverage_target,
            "predicted_covered_once_fraction": plan.predicted_covered_fraction,
            "predicted_p_coverage": plan.predicted_p_coverage,
            "concealment_score": plan.concealment_score, "naive_concealment_score": plan.naive_concealment_score}


def _curve_point(plan: Plan, method: str, runs: int, seed: int, delta: float, epsilon: float,
                 progress: Callable[[int, int], None] | None) -> dict[str, float]:
    result = monte_carlo.simulate(plan, method, runs, seed, progress=progress)
    row = monte_carlo.metrics_row(result, plan, delta, epsilon)
    return {"covered_once_fraction": row["covered_once_fraction"], "rmse_m": row["rmse_m"],
            "p_coverage": row["p_coverage"]}


def beacon_curves(plan: Plan, scenario: Any, runs: int, seed: int, delta: float, epsilon: float,
                  progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Covered fraction and RMSE against the number of beacons at one d_max (see the constants above).

    The proposed curve replans the scenario with the coverage target off and the calibration threshold
    at Algorithm 1's and at multiples of the plan's; the random curve flies ``random_beacons`` with the
    plan's beacons repeated to each count, each count's point the mean over ``CURVE_DRAWS`` layouts
    (``covered_once_se``: the standard error of that mean). ``random_needed`` is the count at which the
    random curve (interpolated) first reaches the plan's own covered fraction, None if it never does;
    ``random_needed_range`` the same for the curve a standard error above and below.
    """
    own = {"beacons": len(plan.beacons), **_curve_point(plan, "proposed" if plan.beacons else "ukf_only", runs,
                                                          seed, delta, epsilon, progress)}
    proposed: list[dict[str, float]] = [own]
    if scenario is not None:
        seen = {len(plan.beacons)}
        for threshold in (None, *(plan.calibration_threshold_m * f for f in CURVE_THRESHOLD_FACTORS)):
            try:
                variant = make_plan(dataclasses.replace(scenario, coverage_target=0.0, max_error_m=threshold),
                                    seed=plan.seed)
            except ValueError:  # too many beacons for the planner's bounds
                continue
            if len(variant.beacons) in seen:
                continue
            seen.add(len(variant.beacons))
            method = "proposed" if variant.beacons else "ukf_only"
            proposed.append({"beacons": len(variant.beacons), **_curve_point(
                variant, method, runs, seed, delta, epsilon, progress)})
    proposed.sort(key=lambda p: p["beacons"])
    n = len(plan.beacons)
    counts = sorted({max(1, round(f * n)) for f in CURVE_COUNT_FACTORS}) if n else list(CURVE_COUNTS_WITHOUT_BEACONS)
    template = plan.beacons[0] if plan.beacons else None
    random: list[dict[str, Any]] = []
    for count in counts:
        beacons = tuple(dataclasses.replace(template, beacon_id=k + 1) for k in range(count)) if template else \
            tuple(_placeholder(plan, k) for k in range(count))
        variant = dataclasses.replace(plan, beacons=beacons)
        draw_runs = max(round(runs * CURVE_RUNS_PER_DRAW), 1)
        draws = [_curve_point(variant, "random_beacons", draw_runs, seed + draw, delta, epsilon, progress)
                 for draw in range(CURVE_DRAWS)]
        covered = [p["covered_once_fraction"] for p in draws]
        random.append({"beacons": count, **{k: float(np.mean([p[k] for p in draws])) for k in draws[0]},
                       "covered_once_se": float(np.std(covered, ddof=1) / math.sqrt(len(covered))),
                       "covered_once_by_layout": covered, "draws": CURVE_DRAWS, "runs_per_draw": draw_runs})
    level = own["covered_once_fraction"]

    def shifted(sign: float) -> list[dict[str, Any]]:
        return [{**p, "covered_once_fraction": p["covered_once_fraction"] + sign * p["covered_once_se"]}
                for p in random]

    return {"runs": runs, "proposed": proposed, "random": random, "plan_beacons": n,
            "plan_covered_once_fraction": level, "random_needed": _crossing(random, level),
            "random_needed_range": [_crossing(shifted(1.0), level), _crossing(shifted(-1.0), level)]}


def _placeholder(plan: Plan, k: int) -> Any:
    from gateway.planning.plan import PlannedBeacon

    w = plan.auv_route[0]
    return PlannedBeacon(beacon_id=k + 1, x=w.x, y=w.y, lat=w.lat, lon=w.lon,
                         depth=plan.auv_depth_m + 1.0, planned_time_s=0.0, deadline_s=0.0, usv_arrival_s=0.0)


def _crossing(curve: Sequence[Mapping[str, Any]], level: float) -> float | None:
    """The (interpolated) count at which ``curve`` first reaches ``level`` of covered fraction."""
    previous = None
    for point in curve:
        value = point["covered_once_fraction"]
        if value >= level:
            if previous is None or previous[1] >= value:
                return float(point["beacons"])
            b0, v0 = previous
            return float(b0 + (level - v0) / (value - v0) * (point["beacons"] - b0))
        previous = (point["beacons"], value)
    return None if curve else math.nan


def _labelled(progress: Progress, label: str) -> Callable[[int, int], None]:
    def callback(done: int, total: int) -> None:
        progress(label, done, total)
    return callback
