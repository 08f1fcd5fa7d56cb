"""The Monte Carlo of `auvgw evaluate`: 500 runs of the `paper` mission, batched against filterpy.

The batched engine (``BatchedNavFilter`` inside ``monte_carlo.simulate``)
flies `runs` closed-loop missions of the proposed plan; in the same run, the
same engine flies a sample (`reference-runs` runs, by default one whole
mission, or the first `reference-steps` steps) with the gateway's own
filter, filterpy's UKF in ``NavFilter``, one per run in a plain Python loop
(``FilterpyRuns``). The ratio extrapolates the sample to the batched job per
run-step; a fix costs more than a step, so the fixes per run-step of both
are printed (a whole mission has the batched job's mix). Peak memory is the
process's maximum resident set size. The simulation includes the coverage
painting; the metrics afterwards (RMSE, end points, ...) are timed apart.
Usage: python benchmarks/evaluate.py [--runs 500] [--d-max 500] [--reference-runs 1]
       [--reference-steps N] [--seed 0]
The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

from tqdm import tqdm

from gateway.evaluation import monte_carlo as mc
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario

GOAL_S = 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=500)
    parser.add_argument("--d-max", type=float, default=None, help="default: the scenario's (500 m)")
    parser.add_argument("--reference-runs", type=int, default=1)
    parser.add_argument("--reference-steps", type=int, default=None, help="default: the whole mission")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    plan = make_plan(load_scenario("paper"), seed=args.seed, d_max=args.d_max)
    with tqdm(total=1, desc=f"batched, {args.runs} runs", unit="step", leave=False, disable=None) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        start = time.perf_counter()
        result = mc.simulate(plan, "proposed", args.runs, args.seed, progress=progress)
        batched_s = time.perf_counter() - start
    start = time.perf_counter()
    row = mc.metrics_row(result, plan)
    metrics_s = time.perf_counter() - start
    steps = result.poses - 1
    fixes = len(result.fixes.run)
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
    print(f"{'':<44}{'wall s':>12}{'us per run-step':>18}")
    print(f"{f'batched, {args.runs} runs':<44}{batched_s:>12.1f}{1e6 * batched_s / (args.runs * steps):>18.1f}")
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
        "fixes": fixes, f"batched_{args.runs}_runs_s": round(batched_s, 2),
        "metrics_s": round(metrics_s, 2), "reference_runs": args.reference_runs, "reference_steps": sample_steps,
        "filterpy_sample_s": round(reference_s, 2),
        "fixes_per_run_step": round(density, 4), "sample_fixes_per_run_step": round(sample_density, 4),
        "filterpy_extrapolated_s": round(filterpy_s, 1),
        "ratio": round(ratio, 1), "peak_rss_mb": round(peak_mb), "goal_s": GOAL_S,
        "meets_goal": batched_s + metrics_s < GOAL_S,
    }))


if __name__ == "__main__":
    main()
