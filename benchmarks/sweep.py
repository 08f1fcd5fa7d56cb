"""`auvgw sweep` on LocalClusters of 1 and 2 worker processes: the speed-up of the second worker.

The same sweep (the `quick` scenario, d_max x eta on a 2 x 2 grid by default,
`runs` Monte Carlo runs a cell, the proposed method) runs into a fresh
directory on each cluster, `repeats` times each, alternating, so both see
the same load on a shared machine; cluster start-up and each worker's
warm-up (imports, one small plan) are timed apart from the sweep itself.
The speed-up is the ratio of the median sweep times (on 2 cores with
nothing else running it can reach 2; cells are few, so the last one to
finish bounds it).
Usage: python benchmarks/sweep.py [--runs 100] [--repeats 2] [--cells-per-axis 2]
The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from gateway.evaluation.sweep import cluster_client, run_sweep
from gateway.evaluation.sweep_spec import parse_sweep_spec

D_MAX_M = (100.0, 120.0, 150.0, 200.0)


def warm_up() -> None:
    """What a worker's first cell pays once (imports, the USV route's curve tables): run on
    every worker before the timing, so both clusters are timed on the sweep's own work."""
    from gateway.evaluation import monte_carlo
    from gateway.planning.planner import make_plan
    from gateway.planning.scenario import load_scenario

    plan = make_plan(load_scenario("quick"))
    monte_carlo.simulate(plan, "proposed", 2, 0)
ETA = (0.8, 0.9, 0.7, 0.6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cells-per-axis", type=int, default=2, choices=range(1, 5))
    args = parser.parse_args()
    n = args.cells_per_axis
    spec = parse_sweep_spec({"version": 2, "scenarios": ["quick"], "runs": args.runs, "methods": ["proposed"],
                             "grid": {"d_max_m": list(D_MAX_M[:n]), "eta": list(ETA[:n])}}, "benchmark")
    sweep_s: dict[int, list[float]] = {1: [], 2: []}
    start_s: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for workers in (1, 2):
                began = time.perf_counter()
                with cluster_client(None, workers) as client:
                    client.wait_for_workers(workers)
                    client.run(warm_up)
                    start_s[workers].append(time.perf_counter() - began)
                    began = time.perf_counter()
                    outcome = run_sweep(spec, Path(tmp) / f"w{workers}_{repeat}", client)
                    sweep_s[workers].append(time.perf_counter() - began)
                assert outcome.finished == len(spec.cells()) and not outcome.failures, outcome.failures
    median = {w: statistics.median(t) for w, t in sweep_s.items()}
    speedup = median[1] / median[2]
    print(f"{'workers':>8}{'start + warm-up s':>19}{'sweep s (median)':>18}{'per cell s':>12}")
    for w in (1, 2):
        print(f"{w:>8}{statistics.median(start_s[w]):>19.2f}{median[w]:>18.2f}{median[w] / len(spec.cells()):>12.2f}")
    print(f"speed-up of 2 workers over 1: {speedup:.2f} ({len(spec.cells())} cells of {args.runs} runs)")
    print(json.dumps({"cells": len(spec.cells()), "runs_per_cell": args.runs, "repeats": args.repeats,
                      "sweep_time_1_worker_s": round(median[1], 3), "sweep_time_2_workers_s": round(median[2], 3),
                      "cluster_start_1_worker_s": round(statistics.median(start_s[1]), 3),
                      "cluster_start_2_workers_s": round(statistics.median(start_s[2]), 3),
                      "speedup_2_over_1": round(speedup, 3)}))


if __name__ == "__main__":
    main()
