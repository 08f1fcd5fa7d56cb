"""The demo through the real device protocols against the plain demo: does the driver path cost anything?

Runs ``auvgw demo`` (lockstep) N times plain (the simulators write CAN and
Zenoh themselves) and N times with ``--devices real-protocols`` (the
simulated DVL served as a Water Linked A50 on TCP, its pings as an EvoLogics
S2C, each bridged by its real driver, ``auvgw driver ...``), alternating.
Per run: RMSE, max error, late and lost frames, fixes, wall time. The
device path passes when every real-protocols run completes with no late
frame and its median max error is within the plain runs' spread (their
range, widened by 1 %, since lockstep runs differ by a few centimetres).

Usage: python benchmarks/demo_devices.py [--runs 3] [--out bench_out/demo_devices]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from demo_under_load import run_demo  # a sibling script, not a package

MODES = {"plain": (), "real-protocols": ("--devices", "real-protocols")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=3, help="runs per mode")
    parser.add_argument("--out", type=Path, default=Path("bench_out/demo_devices"))
    args = parser.parse_args()
    rows: list[dict[str, Any]] = []
    for i in range(args.runs):
        for mode, extra in MODES.items():
            began = time.monotonic()
            row = run_demo(args.out / f"{mode}_{i}", *extra)
            row.update(run=i, mode=mode)
            rows.append(row)
            print(f"  {mode} run {i}: max error {row['max_error_m']:.2f} m, RMSE {row['rmse_m']:.2f} m, "
                  f"late {row['late_frames']}, {time.monotonic() - began:.0f} s", file=sys.stderr, flush=True)

    print(f"\nauvgw demo, plain against real device protocols (lockstep, {args.runs} runs each)\n")
    print(f"{'mode':<16}{'run':>4}{'RMSE m':>9}{'max m':>8}{'late':>6}{'lost':>6}{'honest':>8}{'done':>6}{'wall s':>8}")
    for r in rows:
        print(f"{r['mode']:<16}{r['run']:>4}{r['rmse_m']:>9.2f}{r['max_error_m']:>8.2f}{r['late_frames']:>6}"
              f"{r['can_lost']:>6}{r['honest_fraction']:>8.3f}{'yes' if r['mission_completed'] else 'NO':>6}"
              f"{r['wall_time_s']:>8.1f}")

    def values(mode: str, key: str) -> list[float]:
        return [float(r[key]) for r in rows if r["mode"] == mode]

    plain = values("plain", "max_error_m")
    lo, hi = min(plain) * 0.99, max(plain) * 1.01
    device_median = statistics.median(values("real-protocols", "max_error_m"))
    ratio = device_median / statistics.median(plain)
    within = lo <= device_median <= hi
    late = sum(int(r["late_frames"]) for r in rows if r["mode"] == "real-protocols")
    completed = all(bool(r["mission_completed"]) for r in rows)
    print(f"\nmedian max error: plain {statistics.median(plain):.2f} m (runs {min(plain):.2f} to {max(plain):.2f}), "
          f"real-protocols {device_median:.2f} m (ratio {ratio:.3f}, {'within' if within else 'OUTSIDE'} the "
          f"plain spread); late frames on the device path: {late}")
    print(json.dumps({
        "runs_per_mode": args.runs,
        "per_run": rows,
        "plain_median_max_error_m": round(statistics.median(plain), 3),
        "plain_min_max_error_m": round(min(plain), 3), "plain_max_max_error_m": round(max(plain), 3),
        "devices_median_max_error_m": round(device_median, 3),
        "plain_median_rmse_m": round(statistics.median(values("plain", "rmse_m")), 3),
        "devices_median_rmse_m": round(statistics.median(values("real-protocols", "rmse_m")), 3),
        "devices_to_plain_max_error_ratio": round(ratio, 4),
        "devices_within_plain_spread": within, "devices_late_frames": late, "all_completed": completed,
    }))
    return 0 if within and late == 0 and completed else 1


if __name__ == "__main__":
    sys.exit(main())
