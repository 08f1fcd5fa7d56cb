"""Planning time and route figures of the benchmark cases, against baselines measured in the same run.

Cases (each planned `repeats` times, the median time reported):

* `paper_<d_max>`: the paper scenario at d_max 300, 500, 1000, 2000 m, and
  `baseline_<d_max>`, the same with the sweep direction fixed north-south
  (what a planner that does not choose the direction does);
* `square`: issue 14's 10 x 10 km square with two rectangular obstacles
  (1 x 0.5 and 0.5 x 1 km), 150 m swath, no obstacle margin, no beacons;
* `concave`: a 205 km2 concave target with four obstacles, d_max 1000 m
  (about a hundred beacons), beacons and USV route included.

Per case: planning time, AUV route length and the lanes' share of it, the
share of the free water (target less keep-outs) the swept legs cover with
the sonar's swath (shapely), metres of route inside an obstacle, beacons,
USV route length, concealment. The error walk (Algorithm 1 and the no-fix
curve) is also timed the old way, a filter step at a time
(`ErrorPropagator`), on the same path: `error_walk_speedup` is that time
over the closed form's (`gateway.nav.error_segments`). The command line's
own cost (imports, writing plan.json, the exports and the PNG) is timed
apart, on the paper plan.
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
from gateway.planning import beacons as beacon_walk
from gateway.planning.export import write_plan_outputs
from gateway.planning.lanes import count_turns, free_area
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Scenario, load_scenario

D_MAX_M = (300.0, 500.0, 1000.0, 2000.0)
CONCAVE = Path(__file__).parent / "scenarios" / "concave.toml"
CONCAVE_D_MAX_M = 1000.0
GOAL_S = 1.0
PAPER_GOAL_S = 0.3


def figures(plan: Plan, scenario: Scenario, seconds: float) -> dict[str, Any]:
    usv = [(w.x, w.y) for w in plan.usv_route]
    legs = [((a.x, a.y), (b.x, b.y)) for a, b in plan.swept_legs()]
    free = free_area(scenario.target, scenario.obstacles, scenario.obstacle_margin_m)
    swept = unary_union([LineString(leg).buffer(scenario.swath_each_side_m, cap_style="flat") for leg in legs])
    route = LineString([(w.x, w.y) for w in plan.auv_route])
    return {
        "plan_time_s": round(seconds, 3),
        "route_km": round(plan.path_length_m / 1000.0, 3),
        "lanes_km": round(sum(math.dist(a, b) for a, b in legs) / 1000.0, 3),
        "free_coverage": round(float(swept.intersection(free).area / free.area), 6),
        "inside_obstacles_m": round(sum(route.intersection(o).length for o in scenario.obstacles), 3),
        "lane_spacing_m": round(plan.lane_spacing_m, 3),
        "turns": count_turns([(w.x, w.y) for w in plan.auv_route]),
        "beacons": len(plan.beacons),
        "usv_route_km": round(sum(math.dist(a, b) for a, b in itertools.pairwise(usv)) / 1000.0, 2),
        "concealment": round(plan.concealment_score, 3),
    }


def timed(scenario: Scenario, repeats: int, **kwargs: Any) -> tuple[Plan, float]:
    times, plan = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        plan = make_plan(scenario, **kwargs)
        times.append(time.perf_counter() - start)
    assert plan is not None
    return plan, statistics.median(times)


def error_walk_times(plan: Plan, scenario: Scenario, d_max: float, beacons: bool) -> tuple[float, float]:
    """(closed form, a step at a time) seconds for the plan's error walk and no-fix curve."""
    path = sample_path(np.array([(w.x, w.y) for w in plan.auv_route]), scenario.auv_speed_mps,
                       scenario.filter_step_s)
    params, p0 = scenario.filter_params(), scenario.initial_covariance()
    dz = scenario.beacon_depth_m - scenario.auv_depth_m
    began = time.perf_counter()
    predict_radius(path, params, p0)
    if beacons:
        beacon_walk.place_calibration_points(path, params, p0, d_max, scenario.eta, dz)
    fast = time.perf_counter() - began
    began = time.perf_counter()
    prop = ErrorPropagator(params, p0, path)
    for k in range(len(path.u)):
        prop.step(k)
    if beacons:
        beacon_walk._stepped_walk(path, params, p0, d_max, scenario.eta, dz, True, None, None,
                                  beacon_walk.MAX_ADVANCE, None)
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
    make_plan(paper, seed=args.seed)  # warm-up: the USV route's curve tables are built once per process
    for d_max in tqdm(D_MAX_M, desc="paper", unit="d_max", file=sys.stderr):
        plan, seconds = timed(paper, args.repeats, seed=args.seed, d_max=d_max)
        base, base_s = timed(paper, args.repeats, seed=args.seed, d_max=d_max, direction_deg=0.0)
        rows[f"paper_{d_max:.0f}"] = figures(plan, paper, seconds)
        rows[f"baseline_{d_max:.0f}"] = figures(base, paper, base_s)
    paper_plan = make_plan(paper, seed=args.seed)
    fast, slow = error_walk_times(paper_plan, paper, paper.d_max_m, True)
    walks["paper"] = {"closed_form_s": round(fast, 3), "stepped_s": round(slow, 3)}
    square = load_scenario("square")
    plan, seconds = timed(square, args.repeats, seed=args.seed, use_beacons=False)
    rows["square"] = figures(plan, square, seconds)
    fast, slow = error_walk_times(plan, square, square.d_max_m, False)
    walks["square"] = {"closed_form_s": round(fast, 3), "stepped_s": round(slow, 3)}
    if not args.skip_concave:
        concave = load_scenario(CONCAVE)
        plan, seconds = timed(concave, args.repeats, seed=args.seed, d_max=CONCAVE_D_MAX_M)
        rows["concave"] = figures(plan, concave, seconds)
        fast, slow = error_walk_times(plan, concave, CONCAVE_D_MAX_M, True)
        walks["concave"] = {"closed_form_s": round(fast, 3), "stepped_s": round(slow, 3)}
    cli = cli_overhead(paper_plan, args.repeats)

    names = list(next(iter(rows.values())))
    print(f"{'plan':<14}" + "".join(f"{n:>19}" for n in names))
    for key, row in rows.items():
        print(f"{key:<14}" + "".join(f"{row[n]:>19}" for n in names))
    for key, w in walks.items():
        print(f"error walk {key}: closed form {w['closed_form_s']:.3f} s, a step at a time {w['stepped_s']:.3f} s "
              f"({w['stepped_s'] / w['closed_form_s']:.1f}x)")
    print(f"command line: imports {cli['imports_s']} s, writing the files and the PNG {cli['write_outputs_s']} s, "
          f"`auvgw plan paper` {cli['auvgw_plan_paper_wall_s']} s wall")
    planned = [k for k in rows if not k.startswith("baseline")]
    worst = max(rows[k]["plan_time_s"] for k in planned)
    paper_worst = max(rows[f"paper_{d:.0f}"]["plan_time_s"] for d in D_MAX_M)
    ratio = statistics.median(rows[f"paper_{d:.0f}"]["plan_time_s"] / rows[f"baseline_{d:.0f}"]["plan_time_s"]
                              for d in D_MAX_M)
    print(f"slowest plan {worst:.2f} s (goal < {GOAL_S} s), slowest paper plan {paper_worst:.2f} s "
          f"(goal < {PAPER_GOAL_S} s); paper time ratio to the fixed-direction baseline {ratio:.2f}")
    sq = rows["square"]
    print(json.dumps({
        "max_plan_time_s": worst, "goal_plan_time_s": GOAL_S,
        "paper_max_plan_time_s": paper_worst, "goal_paper_plan_time_s": PAPER_GOAL_S,
        "paper_time_ratio_to_baseline": round(ratio, 3),
        "route_km": sq["route_km"], "lanes_km": sq["lanes_km"], "free_coverage": sq["free_coverage"],
        "inside_obstacles_m": sq["inside_obstacles_m"], "lane_spacing_m": sq["lane_spacing_m"],
        "error_walk_speedup": {k: round(w["stepped_s"] / w["closed_form_s"], 2) for k, w in walks.items()},
        "cli": cli, "repeats": args.repeats, "seed": args.seed, "plans": rows, "error_walk_s": walks}))


if __name__ == "__main__":
    main()
