"""A sweep's table and figures: one row per cell and method, each metric against each swept parameter.

The table is ``sweep.csv`` (and ``sweep.parquet`` where pyarrow is
installed: a typed, columnar copy for dataframes). A figure per metric and
swept parameter plots the metric's mean over the other parameters against
that parameter, one line per method, with the range over those cells as a
band: the sweep's answer to "what does this knob do".
"""

from __future__ import annotations

import csv
import importlib.util
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

METRICS = ("covered_once_fraction", "p_coverage", "rmse_m", "endpoint_error_p95_m", "beacons", "route_km",
           "concealment", "calibration_success", "plan_time_s")


def write_table(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    paths = [out / "sweep.csv"]
    with paths[0].open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    if importlib.util.find_spec("pyarrow") is not None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([{c: row.get(c) for c in columns} for row in rows])
        paths.append(out / "sweep.parquet")
        pq.write_table(table, paths[-1])
    return paths


def write_figures(rows: list[dict[str, Any]], swept: list[str], out: Path) -> list[Path]:
    """``figures/<metric>_vs_<parameter>.png`` for every metric present and swept parameter."""
    folder = out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for parameter in swept:
        for metric in METRICS:
            series: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
            for row in rows:
                x, y = row.get(parameter), row.get(metric)
                if isinstance(x, int | float) and isinstance(y, int | float) and not isinstance(y, bool):
                    series[str(row.get("method", ""))][float(x)].append(float(y))
            if not series:
                continue
            fig, ax = plt.subplots(figsize=(5.0, 3.4))
            for method, points in sorted(series.items()):
                xs = sorted(points)
                ax.plot(xs, [statistics.fmean(points[x]) for x in xs], marker="o", label=method)
                ax.fill_between(xs, [min(points[x]) for x in xs], [max(points[x]) for x in xs], alpha=0.15)
            ax.set_xlabel(parameter)
            ax.set_ylabel(metric)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            path = folder / f"{metric}_vs_{parameter}.png"
            fig.savefig(path, dpi=100)
            plt.close(fig)
            paths.append(path)
    return paths
