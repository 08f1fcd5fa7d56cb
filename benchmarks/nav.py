"""Filter throughput: filterpy's UKF (the gateway's) against the batched twin (the evaluation's).

One filter-step = predict + compass update, with a USBL update every fifth
step (the mix of a beacon pass). Measured in the same run, medians of
repeats; the ratio is per filter-step (batched steps x runs / filterpy steps).
Usage: python benchmarks/nav.py [--runs 500] [--steps 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np

from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams, NavFilter

BEACON = np.array([150.0, 40.0])
DZ = 30.0


def inputs(steps: int, runs: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = np.stack([rng.uniform(2.0, 3.0, (steps, runs)), rng.normal(0.0, 0.02, (steps, runs))], axis=-1)
    heading = rng.normal(0.0, 0.01, (steps, runs))
    slant = rng.normal(100.0, 1.0, (steps, runs))
    azimuth = rng.normal(0.3, 0.01, (steps, runs))
    return u, heading, slant, azimuth


def time_filterpy(steps: int) -> float:
    params = FilterParams()
    u, heading, slant, azimuth = inputs(steps, 1, 1)
    f = NavFilter(np.zeros(5), np.diag([4.0, 4.0, 1e-3, 1e-3, 1e-5]), params)
    start = time.perf_counter()
    for k in range(steps):
        f.predict(u[k, 0], f.time + 1.0)
        f.update_compass(float(heading[k, 0]))
        if k % 5 == 0:
            f.update_usbl(float(slant[k, 0]), float(azimuth[k, 0]), BEACON, DZ)
    return steps / (time.perf_counter() - start)


def time_batched(steps: int, runs: int) -> float:
    params = FilterParams()
    u, heading, slant, azimuth = inputs(steps, runs, 2)
    f = BatchedNavFilter(np.zeros((runs, 5)),
                         np.broadcast_to(np.diag([4.0, 4.0, 1e-3, 1e-3, 1e-5]), (runs, 5, 5)), params)
    everyone = np.ones(runs, bool)
    beacons = np.broadcast_to(BEACON, (runs, 2))
    dz = np.full(runs, DZ)
    start = time.perf_counter()
    for k in range(steps):
        f.predict(u[k], 1.0)
        f.update_compass(heading[k], everyone)
        if k % 5 == 0:
            f.update_usbl(slant[k], azimuth[k], beacons, dz, everyone)
    return steps * runs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=500)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    single, batched = [], []
    for _ in range(args.repeats):
        single.append(time_filterpy(args.steps))
        batched.append(time_batched(args.steps, args.runs))
    s, b = statistics.median(single), statistics.median(batched)
    ratio = b / s
    print(f"{'filter':<34}{'filter-steps/s (median of ' + str(args.repeats) + ')':>36}")
    print(f"{'filterpy UKF, one run':<34}{s:>36,.0f}")
    print(f"{f'batched UKF, {args.runs} runs':<34}{b:>36,.0f}")
    print(f"{'ratio (goal >= 300)':<34}{ratio:>36,.1f}")
    print(json.dumps({
        "filterpy_steps_per_s": round(s, 1), "batched_steps_per_s": round(b, 1), "batched_runs": args.runs,
        "ratio": round(ratio, 2), "goal_ratio": 300, "repeats": args.repeats,
        "filterpy_spread_pct": round(100 * (max(single) - min(single)) / s, 1) if s else math.nan,
    }))


if __name__ == "__main__":
    main()
