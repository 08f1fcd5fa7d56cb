"""Planning the `paper` scenario: time and the plan's figures per d_max, against a baseline.

For each d_max (300, 500, 1000, 2000 m) the planner runs `repeats` times
(median time) and, measured in the same run, so does the baseline: a
boustrophedon of fixed direction (north-south lanes, the direction a
planner that does not choose it would take) with everything else the same.
Per plan: planning time, AUV path length, turns, beacons, USV route length,
the smallest deadline slack (how early the USV drops its latest-but-one
beacon), and the concealment score beside the naive plan's (beacons on the
track, visited in track order).
Usage: python benchmarks/plan.py [--repeats 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import time

from tqdm import tqdm

from gateway.planning.lanes import count_turns
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario

D_MAX_M = (300.0, 500.0, 1000.0, 2000.0)
GOAL_S = 2.0


def figures(plan: Plan, seconds: float) -> dict[str, float | None]:
    usv = [(w.x, w.y) for w in plan.usv_route]
    slack = min((b.deadline_s - b.usv_arrival_s for b in plan.beacons), default=None)
    return {
        "plan_time_s": round(seconds, 3),
        "path_length_km": round(plan.path_length_m / 1000.0, 2),
        "turns": count_turns([(w.x, w.y) for w in plan.auv_route]),
        "beacons": len(plan.beacons),
        "usv_route_km": round(sum(math.dist(a, b) for a, b in itertools.pairwise(usv)) / 1000.0, 2),
        "min_deadline_slack_s": None if slack is None else round(slack, 1),  # None: no beacon
        "concealment": round(plan.concealment_score, 3),
        "naive_concealment": round(plan.naive_concealment_score, 3),
    }


def timed(repeats: int, **kwargs: object) -> tuple[Plan, float]:
    scenario = load_scenario("paper")
    times, plan = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        plan = make_plan(scenario, **kwargs)  # type: ignore[arg-type]
        times.append(time.perf_counter() - start)
    assert plan is not None
    return plan, statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows: dict[str, dict[str, float | None]] = {}
    for d_max in tqdm(D_MAX_M, desc="planning", unit="d_max"):
        plan, seconds = timed(args.repeats, seed=args.seed, d_max=d_max)
        base, base_s = timed(args.repeats, seed=args.seed, d_max=d_max, direction_deg=0.0)
        rows[f"proposed_{d_max:.0f}"] = figures(plan, seconds)
        rows[f"baseline_{d_max:.0f}"] = figures(base, base_s)
    names = list(next(iter(rows.values())))
    print(f"{'plan':<16}" + "".join(f"{n:>22}" for n in names))
    for key, row in rows.items():
        print(f"{key:<16}" + "".join(f"{'-' if row[n] is None else row[n]:>22}" for n in names))
    times = {key: float(row["plan_time_s"] or 0.0) for key, row in rows.items()}
    worst = max(times[f"proposed_{d:.0f}"] for d in D_MAX_M)
    ratio = statistics.median(times[f"proposed_{d:.0f}"] / times[f"baseline_{d:.0f}"] for d in D_MAX_M)
    print(f"slowest paper plan {worst:.2f} s (goal < {GOAL_S} s); time ratio to the baseline {ratio:.2f}")
    print(json.dumps({"max_plan_time_s": worst, "goal_plan_time_s": GOAL_S, "time_ratio_to_baseline": round(ratio, 3),
                      "repeats": args.repeats, "seed": args.seed, "plans": rows}))


if __name__ == "__main__":
    main()
