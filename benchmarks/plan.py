"""Planning time and route figures of the benchmark cases, against baselines measured in the same run.

Cases (each planned `repeats` times, the median time reported):

* `paper_<d_max>`: the paper scenario at d_max 300, 500, 1000, 2000 m with
  the defaults (the beacons the coverage target asks for, issue 12), and
  `baseline_<d_max>`, the same with the sweep direction fixed north-south
  (what a planner that does not choose the direction does);
* `paper_alg1_<d_max>`: the same with Algorithm 1's beacons alone
  (`--coverage-target 0`, what issue 14 timed);
* `square`: issue 14's 10 x 10 km square with two rectangular obstacles
  (1 x 0.5 and 0.5 x 1 km), 150 m swath, no obstacle margin, no beacons;
* `concave_alg1`: a 205 km2 concave target with four obstacles, d_max 1000 m,
  Algorithm 1's beacons (about a hundred) and their USV route, and
  `concave`, the same with the coverage target (some 150 beacons, about
  four seconds a plan).

Per case: planning time (wall, and CPU: the planner's own cost however
many processes share the cores), AUV route length, the least any order of
the same swept chains could fly (`route_lower_bound_km`) and the lanes'
share of the route, the share of the free water (target less keep-outs)
the swept chains cover with the sonar's swath turning at their joints
(shapely), metres of route inside an obstacle, beacons, USV route length,
concealment. The no-fix error curve is also timed the reference way, a
filter step at a time in numpy (`ErrorPropagator`), on the same path:
`error_walk_speedup` is that time over the compiled recursion's
(`gateway.nav.error_segments`). The command line's own cost (imports,
writing plan.json, the exports and the PNG) is timed apart, on the paper
plan. The first plan of the run is a warm-up (numba loads its compiled
code once per process).
Usage: python benchmarks/plan.py [--repeats 3] [--seed 0] [--skip-concave]
The last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import LineString
from shapely.ops import unary_union
from tqdm import tqdm

from gateway.nav.prediction import ErrorPropagator, predict_radius, sample_path
from gateway.planning.export import write_plan_outputs
from gateway.planning.lanes import count_turns, free_area, route_lower_bound
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, Scenario, load_scenario

D_MAX_M = (300.0, 500.0, 1000.0, 2000.0)
CONCAVE = Path(__file__).parent / "scenarios" / "concave.toml"
CONCAVE_D_MAX_M = 1000.0
GOAL_S = 1.0
PAPER_GOAL_S = 0.3
ALGORITHM1_ONLY = Override("planner.coverage_target", 0.0, "--coverage-target")


def figures(plan: Plan, scenario: Scenario, seconds: tuple[float, float]) -> dict[str, Any]:
    usv = [(w.x, w.y) for w in plan.usv_route]
    legs = [((a.x, a.y), (b.x, b.y)) for a, b in plan.swept_legs()]
    free = free_area(scenario.target, scenario.obstacles, scenario.obstacle_margin_m)
    # the sonar on through a chain's turns: its swath turns with it (round joins)
    swept = unary_union([LineString(chain).buffer(scenario.swath_each_side_m, cap_style="flat", join_style="round")
                         for chain in plan.swept_chains()])
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    return {
        "plan_time_s": round(seconds[0], 3),
        "plan_cpu_s": round(seconds[1], 3),
        "route_km": round(plan.path_length_m / 1000.0, 3),
        # no order of the same swept chains could be shorter than this
        "route_lower_bound_km": round(route_lower_bound(plan.swept_chains(), scenario.obstacles,
                                                        scenario.obstacle_margin_m, scenario.start,
                                                        scenario.end) / 1000.0, 3),
        "lanes_km": round(sum(math.dist(a, b) for a, b in legs) / 1000.0, 3),
        "free_coverage": round(float(swept.intersection(free).area / free.area), 6),
        "inside_obstacles_m": round(sum(route.intersection(o).length for o in scenario.obstacles), 3),
        "lane_spacing_m": round(plan.lane_spacing_m, 3),
        "turns": count_turns([(w.x, w.y) for w in plan.auv_route]),
        "beacons": len(plan.beacons),
        "usv_route_km": round(sum(math.dist(a, b) for a, b in itertools.pairwise(usv)) / 1000.0, 2),
        "concealment": round(plan.concealment_score, 3),
    }


def timed(scenario: Scenario, repeats: int, **kwargs: Any) -> tuple[Plan, tuple[float, float]]:
    """The plan and the medians of its wall and CPU seconds: the wall time is what a user waits, the CPU
    time (the planner runs on one thread) what it costs however many other processes share the cores;
    neither hides a slower host (a virtual machine's neighbours slow its every instruction)."""
    walls, cpus, plan = [], [], None
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        plan = make_plan(scenario, **kwargs)
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    assert plan is not None
    return plan, (statistics.median(walls), statistics.median(cpus))


def error_walk_times(plan: Plan, scenario: Scenario) -> tuple[float, float]:
    """(compiled, a step at a time in numpy) seconds for the plan's no-fix error curve."""
    path = sample_path(np.array([(w.x, w.y) for w in plan.auv_route]), scenario.auv_speed_mps,
                       scenario.filter_step_s)
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    began = time.perf_counter()
    predict_radius(path, params, p0)
    fast = time.perf_counter() - began
    began = time.perf_counter()
    prop = ErrorPropagator(params, p0, path)
    for k in range(len(path.u)):
        prop.step(k)
    return fast, time.perf_counter() - began


def cli_overhead(plan: Plan, repeats: int) -> dict[str, float]:
    """What `auvgw plan` adds to the planning: importing, writing the files and the PNG."""
    imports = []
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", "import time; t = time.perf_counter(); "
                              "import gateway.planning.planner, gateway.planning.export; "
                              "print(time.perf_counter() - t)"], capture_output=True, text=True, check=True)
        imports.append(float(out.stdout))
    writes = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            began = time.perf_counter()
            write_plan_outputs(plan, Path(tmp))
            writes.append(time.perf_counter() - began)
        began = time.perf_counter()
        subprocess.run([sys.executable, "-m", "gateway.cli", "plan", "paper", "--out", str(Path(tmp) / "cli")],
                       capture_output=True, check=True)
        whole = time.perf_counter() - began
    return {"imports_s": round(statistics.median(imports), 3), "write_outputs_s": round(statistics.median(writes), 3),
            "auvgw_plan_paper_wall_s": round(whole, 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-concave", action="store_true", help="leave out the large case")
    args = parser.parse_args()
    rows: dict[str, dict[str, Any]] = {}
    walks: dict[str, dict[str, float]] = {}
    paper = load_scenario("paper")
    paper_alg1 = load_scenario("paper", [ALGORITHM1_ONLY])
    make_plan(paper, seed=args.seed)  # warm-up: compiled code and the USV route's curve tables, once per process
    for d_max in tqdm(D_MAX_M, desc="paper", unit="d_max", file=sys.stderr):
        plan, seconds = timed(paper, args.repeats, seed=args.seed, d_max=d_max)
        base, base_s = timed(paper, args.repeats, seed=args.seed, d_max=d_max, direction_deg=0.0)
        alg1, alg1_s = timed(paper_alg1, args.repeats, seed=args.seed, d_max=d_max)
        rows[f"paper_{d_max:.0f}"] = figures(plan, paper, seconds)
        rows[f"baseline_{d_max:.0f}"] = figures(base, paper, base_s)
        rows[f"paper_alg1_{d_max:.0f}"] = figures(alg1, paper_alg1, alg1_s)
    paper_plan = make_plan(paper, seed=args.seed)
    fast, slow = error_walk_times(paper_plan, paper)
    walks["paper"] = {"compiled_s": round(fast, 3), "stepped_s": round(slow, 3)}
    square = load_scenario("square")
    plan, seconds = timed(square, args.repeats, seed=args.seed, use_beacons=False)
    rows["square"] = figures(plan, square, seconds)
    fast, slow = error_walk_times(plan, square)
    walks["square"] = {"compiled_s": round(fast, 3), "stepped_s": round(slow, 3)}
    if not args.skip_concave:
        concave = load_scenario(CONCAVE, [ALGORITHM1_ONLY])
        plan, seconds = timed(concave, args.repeats, seed=args.seed, d_max=CONCAVE_D_MAX_M)
        rows["concave_alg1"] = figures(plan, concave, seconds)
        with_target = load_scenario(CONCAVE)
        targeted, targeted_s = timed(with_target, args.repeats, seed=args.seed, d_max=CONCAVE_D_MAX_M)
        rows["concave"] = figures(targeted, with_target, targeted_s)
        fast, slow = error_walk_times(plan, concave)
        walks["concave"] = {"compiled_s": round(fast, 3), "stepped_s": round(slow, 3)}
    cli = cli_overhead(paper_plan, args.repeats)

    names = list(next(iter(rows.values())))
    print(f"{'plan':<14}" + "".join(f"{n:>19}" for n in names))
    for key, row in rows.items():
        print(f"{key:<14}" + "".join(f"{row[n]:>19}" for n in names))
    for key, w in walks.items():
        print(f"error curve {key}: compiled {w['compiled_s']:.3f} s, a step at a time {w['stepped_s']:.3f} s "
              f"({w['stepped_s'] / w['compiled_s']:.1f}x)")
    print(f"command line: imports {cli['imports_s']} s, writing the files and the PNG {cli['write_outputs_s']} s, "
          f"`auvgw plan paper` {cli['auvgw_plan_paper_wall_s']} s wall")
    planned = [k for k in rows if not k.startswith("baseline")]
    worst = max(rows[k]["plan_time_s"] for k in planned)
    worst_cpu = max(rows[k]["plan_cpu_s"] for k in planned)
    paper_worst_cpu = max(rows[f"paper_{d:.0f}"]["plan_cpu_s"] for d in D_MAX_M)
    alg1_worst = max(rows[k]["plan_time_s"] for k in planned if "alg1" in k or k == "square")
    paper_worst = max(rows[f"paper_{d:.0f}"]["plan_time_s"] for d in D_MAX_M)
    paper_alg1_worst = max(rows[f"paper_alg1_{d:.0f}"]["plan_time_s"] for d in D_MAX_M)
    ratio = statistics.median(rows[f"paper_{d:.0f}"]["plan_time_s"] / rows[f"baseline_{d:.0f}"]["plan_time_s"]
                              for d in D_MAX_M)
    print(f"slowest plan {worst:.2f} s, {alg1_worst:.2f} s with Algorithm 1's beacons alone (goal < {GOAL_S} s); "
          f"slowest paper plan {paper_worst:.2f} s, {paper_alg1_worst:.2f} s with Algorithm 1's alone "
          f"(goal < {PAPER_GOAL_S} s); paper time ratio to the fixed-direction baseline {ratio:.2f}")
    print(f"in CPU time (what a plan costs however many processes share the cores): slowest plan {worst_cpu:.2f} s, "
          f"slowest paper plan {paper_worst_cpu:.2f} s")
    sq = rows["square"]
    print(json.dumps({
        "max_plan_time_s": worst, "max_plan_time_algorithm1_s": alg1_worst, "goal_plan_time_s": GOAL_S,
        "paper_max_plan_time_s": paper_worst, "paper_max_plan_time_algorithm1_s": paper_alg1_worst,
        "goal_paper_plan_time_s": PAPER_GOAL_S,
        "max_plan_cpu_s": worst_cpu, "paper_max_plan_cpu_s": paper_worst_cpu,
        "paper_time_ratio_to_baseline": round(ratio, 3),
        "route_km": sq["route_km"], "route_lower_bound_km": sq["route_lower_bound_km"], "lanes_km": sq["lanes_km"],
        "free_coverage": sq["free_coverage"],
        "inside_obstacles_m": sq["inside_obstacles_m"], "lane_spacing_m": sq["lane_spacing_m"],
        "error_walk_speedup": {k: round(w["stepped_s"] / w["compiled_s"], 2) for k, w in walks.items()},
        "cli": cli, "repeats": args.repeats, "seed": args.seed, "plans": rows, "error_walk_s": walks}))


if __name__ == "__main__":
    main()
