"""The demo on an idle machine and on a busy one: do its figures depend on the load?

Runs ``auvgw demo`` N times with the machine as it is ("idle": nothing of
ours running beside it) and N times with every core kept busy by CPU-burning
helper processes this script starts and stops itself, alternating the two so
that a drift in the machine's own load hits both alike. Per run: RMSE, max
error, compass rejections, heading resets, the largest lag any process
reported, wall time. By default the demo runs in lockstep (its figures must
not depend on the load: ``busy_to_idle_max_error_ratio`` <= 1.2, every max
error under 50 m on the quick scenario); ``--realtime`` runs it free on the
wall clock at x40 and reports what the load does to it.

Usage: python benchmarks/demo_under_load.py [--runs 5] [--realtime] [--out bench_out]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

FIELDS = ("rmse_m", "max_error_m", "compass_rejected", "heading_resets", "max_lag_s", "late_frames",
          "can_lost", "can_socket_drops", "honest_fraction", "mission_completed", "wall_time_s")


def _burn() -> None:
    while True:
        pass


def run_demo(out: Path, *extra: str) -> dict[str, Any]:
    """One ``auvgw demo`` (no live view) into ``out``; its figures of FIELDS."""
    cmd = [sys.executable, "-m", "gateway.cli", "demo", "--out", str(out), "--no-progress", "--no-foxglove", *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    report_path = out / "report.json"
    if not report_path.exists():
        raise RuntimeError(f"the demo wrote no report (exit {done.returncode}):\n{done.stderr[-2000:]}")
    report: dict[str, Any] = json.loads(report_path.read_text())
    return {k: report.get(k) for k in FIELDS}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5, help="runs per load (idle, busy)")
    parser.add_argument("--realtime", action="store_true", help="free-running demo at x40 instead of lockstep")
    parser.add_argument("--out", type=Path, default=Path("bench_out/demo_under_load"))
    args = parser.parse_args()
    cores = os.cpu_count() or 2
    rows: list[dict[str, Any]] = []
    for i in range(args.runs):
        for load in ("idle", "busy"):
            burners = []
            if load == "busy":
                burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(cores)]
                for b in burners:
                    b.start()
            began = time.monotonic()
            try:
                row = run_demo(args.out / f"{load}_{i}", *(["--realtime"] if args.realtime else []))
            finally:
                for b in burners:
                    b.terminate()
                for b in burners:
                    b.join()
            row.update(run=i, load=load)
            rows.append(row)
            print(f"  {load} run {i}: max error {row['max_error_m']:.1f} m, RMSE {row['rmse_m']:.1f} m, "
                  f"{time.monotonic() - began:.0f} s", file=sys.stderr, flush=True)

    mode = "realtime x40" if args.realtime else "lockstep"
    print(f"\nauvgw demo under load ({mode}, {cores} cores, {args.runs} runs each)\n")
    print(f"{'load':<6}{'run':>4}{'RMSE m':>9}{'max m':>8}{'compass rej':>13}{'resets':>8}{'max lag s':>11}"
          f"{'late':>6}{'lost':>6}{'drops':>7}{'honest':>8}{'done':>6}{'wall s':>8}")
    for r in rows:
        print(f"{r['load']:<6}{r['run']:>4}{r['rmse_m']:>9.2f}{r['max_error_m']:>8.2f}{r['compass_rejected']:>13}"
              f"{r['heading_resets']:>8}{r['max_lag_s']:>11.2f}{r['late_frames']:>6}{r['can_lost']:>6}"
              f"{r['can_socket_drops'] if r['can_socket_drops'] is not None else '-':>7}{r['honest_fraction']:>8.3f}"
              f"{'yes' if r['mission_completed'] else 'NO':>6}{r['wall_time_s']:>8.1f}")

    def median(load: str, key: str) -> float:
        return float(statistics.median(float(r[key]) for r in rows if r["load"] == load))

    ratio = median("busy", "max_error_m") / median("idle", "max_error_m")
    worst = max(float(r["max_error_m"]) for r in rows)
    print(f"\nmedian max error: idle {median('idle', 'max_error_m'):.2f} m, busy {median('busy', 'max_error_m'):.2f} m"
          f" (ratio {ratio:.3f}); worst run {worst:.2f} m")
    figures = {
        "mode": mode, "runs_per_load": args.runs, "cores": cores,
        "per_run": [{k: r[k] for k in ("load", "run", *FIELDS)} for r in rows],
        "idle_median_max_error_m": round(median("idle", "max_error_m"), 3),
        "busy_median_max_error_m": round(median("busy", "max_error_m"), 3),
        "idle_median_rmse_m": round(median("idle", "rmse_m"), 3),
        "busy_median_rmse_m": round(median("busy", "rmse_m"), 3),
        "busy_to_idle_max_error_ratio": round(ratio, 4),
        "worst_max_error_m": round(worst, 3),
        "all_completed": all(bool(r["mission_completed"]) for r in rows),
        "idle_median_wall_s": round(median("idle", "wall_time_s"), 1),
        "busy_median_wall_s": round(median("busy", "wall_time_s"), 1),
    }
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
