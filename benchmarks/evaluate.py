"""The Monte Carlo of `auvgw evaluate`: 500 runs of the `paper` mission, batched against filterpy.

The plan is the `paper` scenario at d_max 2000 m with `--beacons` (40)
beacons: planned with a low `planner.max_error_m` (60 m, some 65 beacons),
then thinned to that many evenly over the mission, so that a run has up to
that many deployed beacons in slant range at a pose (the table prints the
most and the mean). A run hears one of them a ping cycle (the nearest; see
``monte_carlo``'s docstring). `--beacons 0` keeps the scenario's own plan at `--d-max`.

The batched engine (``BatchedNavFilter`` inside ``monte_carlo.simulate``,
compiled: ``batched_kernels``) flies `runs` closed-loop missions of the
proposed plan `--repeats` times (the median is quoted: the machine is
shared, so the process's CPU seconds of each repeat are printed beside the
wall seconds, with the load average before the first); in the same run, the
same engine flies a sample (`reference-runs` runs, by default one whole
mission, or the first `reference-steps` steps) with the gateway's own
filter, filterpy's UKF in ``NavFilter``, one per run in a plain Python loop
(``FilterpyRuns``). The ratio extrapolates the sample to the batched job per
run-step; a fix costs more than a step, so the fixes per run-step of both
are printed (a whole mission has the batched job's mix). Peak memory is the
process's maximum resident set size. The simulation includes the coverage
painting; the metrics afterwards (RMSE, end points, ...) are timed apart.
Usage: python benchmarks/evaluate.py [--runs 500] [--beacons 40] [--d-max 2000] [--repeats 3]
       [--reference-runs 1] [--reference-steps N] [--seed 0]
The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import time

import numpy as np
from tqdm import tqdm

from gateway.evaluation import monte_carlo as mc
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, load_scenario

GOAL_S = 60.0
CROWD_MAX_ERROR_M = 60.0


def benchmark_plan(beacons: int, d_max: float, seed: int) -> Plan:
    """The paper plan at ``d_max`` with ``beacons`` beacons (see the module's docstring)."""
    overrides = [Override("usbl.d_max_m", d_max, "--d-max")]
    if beacons:
        overrides.append(Override("planner.max_error_m", CROWD_MAX_ERROR_M, "max_error"))
    plan = make_plan(load_scenario("paper", overrides), seed=seed)
    if not beacons:
        return plan
    if len(plan.beacons) < beacons:
        raise SystemExit(f"the crowded plan has {len(plan.beacons)} beacons, fewer than --beacons {beacons}")
    keep = np.unique(np.round(np.linspace(0, len(plan.beacons) - 1, beacons)).astype(int))
    return dataclasses.replace(plan, beacons=tuple(plan.beacons[i] for i in keep))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=500)
    parser.add_argument("--beacons", type=int, default=40)
    parser.add_argument("--d-max", type=float, default=2000.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-runs", type=int, default=1)
    parser.add_argument("--reference-steps", type=int, default=None, help="default: the whole mission")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    plan = benchmark_plan(args.beacons, args.d_max, args.seed)
    walls, cpus = [], []
    load = os.getloadavg()[0]
    for repeat in range(args.repeats):
        with tqdm(total=1, desc=f"batched, {args.runs} runs ({repeat + 1}/{args.repeats})", unit="step",
                  leave=False, disable=None) as bar:
            def progress(done: int, total: int) -> None:
                bar.total = total
                bar.update(done - bar.n)

            start, cpu = time.perf_counter(), time.process_time()
            result = mc.simulate(plan, "proposed", args.runs, args.seed, progress=progress)
            walls.append(time.perf_counter() - start)
            cpus.append(time.process_time() - cpu)
        if repeat < args.repeats - 1:
            del result
    batched_s = statistics.median(walls)
    start = time.perf_counter()
    row = mc.metrics_row(result, plan)
    metrics_s = time.perf_counter() - start
    steps = result.poses - 1
    fixes = len(result.fixes.run)
    in_range_max, in_range_mean = result.in_range_max, result.in_range_total / (args.runs * steps)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    del result

    start = time.perf_counter()
    sample = mc.simulate(plan, "proposed", args.reference_runs, args.seed, max_steps=args.reference_steps,
                         filter_factory=mc.FilterpyRuns)
    reference_s = time.perf_counter() - start
    sample_steps = sample.poses - 1
    density = fixes / (args.runs * steps)
    sample_density = len(sample.fixes.run) / (args.reference_runs * sample_steps)
    per_run_step = reference_s / (args.reference_runs * sample_steps)
    filterpy_s = per_run_step * args.runs * steps
    ratio = filterpy_s / batched_s

    print(f"paper mission, proposed plan, d_max {plan.d_max_m:g} m: {len(plan.beacons)} beacons, "
          f"{steps} steps, {fixes} fixes over {args.runs} runs")
    print(f"beacons in range of a run at a pose: at most {in_range_max}, {in_range_mean:.1f} on average "
          "(one heard a ping cycle)")
    print(f"{'':<44}{'wall s':>12}{'us per run-step':>18}")
    print(f"{f'batched, {args.runs} runs (median of {len(walls)})':<44}{batched_s:>12.1f}"
          f"{1e6 * batched_s / (args.runs * steps):>18.1f}")
    print(f"{'  each repeat':<44}{'  '.join(f'{w:.1f}' for w in walls):>12}")
    print(f"{f'  CPU s of each (load {load:.1f} before)':<44}{'  '.join(f'{c:.1f}' for c in cpus):>12}")
    print(f"{'metrics afterwards (coverage stats, RMSE)':<44}{metrics_s:>12.1f}")
    print(f"{f'filterpy, {args.reference_runs} run(s) x {sample_steps} steps':<44}{reference_s:>12.1f}"
          f"{1e6 * per_run_step:>18.1f}")
    print(f"{f'filterpy, {args.runs} runs (extrapolated)':<44}{filterpy_s:>12.0f}")
    print(f"{'fixes per run-step, batched / sample':<44}{density:>12.3f}{sample_density:>18.3f}")
    print(f"{'ratio filterpy / batched':<44}{ratio:>12.1f}")
    print(f"{'peak memory (max RSS), MB':<44}{peak_mb:>12.0f}")
    print(f"{'goal: batched under (s)':<44}{GOAL_S:>12.0f}")
    print(f"rmse {row['rmse_m']:.1f} m, covered once {row['covered_once_fraction']:.3f}, "
          f"calibration success {row['calibration_success']:.3f}")
    print(json.dumps({
        "runs": args.runs, "d_max_m": plan.d_max_m, "beacons": len(plan.beacons), "steps": steps,
        "fixes": fixes, "beacons_in_range_max": in_range_max, "beacons_in_range_mean": round(in_range_mean, 2),
        f"batched_{args.runs}_runs_s": round(batched_s, 2), "batched_repeats_s": [round(w, 2) for w in walls],
        "batched_repeats_cpu_s": [round(c, 2) for c in cpus], "load_before": round(load, 2),
        "metrics_s": round(metrics_s, 2), "reference_runs": args.reference_runs, "reference_steps": sample_steps,
        "filterpy_sample_s": round(reference_s, 2),
        "fixes_per_run_step": round(density, 4), "sample_fixes_per_run_step": round(sample_density, 4),
        "filterpy_extrapolated_s": round(filterpy_s, 1),
        "ratio": round(ratio, 1), "peak_rss_mb": round(peak_mb), "goal_s": GOAL_S,
        "meets_goal": batched_s < GOAL_S,
    }))


if __name__ == "__main__":
    main()
