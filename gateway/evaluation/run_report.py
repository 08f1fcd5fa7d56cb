"""Scoring one recorded run against truth: coverage, navigation error, and its map."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from shapely.geometry import LineString, Polygon

from gateway.nav.models import FloatArray
from gateway.planning.plan import Plan

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class Track:
    """Time-stamped positions (seconds, metres), sorted by time."""

    t: FloatArray
    x: FloatArray
    y: FloatArray

    @classmethod
    def from_samples(cls, samples: list[tuple[float, float, float]]) -> Track:
        if not samples:
            return cls(np.zeros(0), np.zeros(0), np.zeros(0))
        a = np.array(sorted(samples))
        return cls(a[:, 0], a[:, 1], a[:, 2])

    def __len__(self) -> int:
        return len(self.t)


def coverage_fraction(track: Track, target: Polygon, swath_each_side: float) -> float:
    """Share of the target area within one swath of the track, on either side."""
    if len(track) < 2:
        return 0.0
    footprint = LineString(np.column_stack([track.x, track.y])).buffer(swath_each_side, cap_style="flat")
    return float(footprint.intersection(target).area / target.area)


def position_errors(estimate: Track, truth: Track) -> FloatArray:
    """Horizontal error of each estimate against truth interpolated at its time."""
    inside = (estimate.t >= truth.t[0]) & (estimate.t <= truth.t[-1]) if len(truth) else np.zeros(0, bool)
    t = estimate.t[inside]
    tx = np.interp(t, truth.t, truth.x)
    ty = np.interp(t, truth.t, truth.y)
    return np.asarray(np.hypot(estimate.x[inside] - tx, estimate.y[inside] - ty))


def plural(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def _moved(track: Track, at_least_m: float = 1.0) -> bool:
    return len(track) > 1 and float(np.max(np.hypot(track.x - track.x[0], track.y - track.y[0]))) >= at_least_m


def run_figure(plan: Plan, truth: Track, estimate: Track, usv: Track,
               beacons: list[tuple[float, float]], title: str) -> Figure:
    """The run's map (east right, north up): only what was drawn is in the legend."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=(8, 7))
    ax = fig.subplots()
    tx, ty = zip(*plan.target, strict=True)
    ax.fill([*ty, ty[0]], [*tx, tx[0]], color="#dde8f0", label="target area")
    for i, obstacle in enumerate(plan.obstacles):
        ox, oy = zip(*obstacle, strict=True)
        ax.fill([*oy, oy[0]], [*ox, ox[0]], color="#999999", label="obstacle" if i == 0 else None)
    px = [w.x for w in plan.auv_route]
    py = [w.y for w in plan.auv_route]
    ax.plot(py, px, "--", color="#555555", lw=1, label="planned AUV route")
    if _moved(usv):
        ax.plot(usv.y, usv.x, color="#2ca02c", lw=1, label="USV track")
    if len(truth):
        ax.plot(truth.y, truth.x, color="#1f77b4", lw=1.5, label="AUV true track")
        # direction of travel: an arrow every tenth of the track
        for k in np.linspace(0, len(truth) - 2, 10).astype(int)[1:]:
            ax.annotate("", xy=(truth.y[k + 1], truth.x[k + 1]), xytext=(truth.y[k], truth.x[k]),
                        arrowprops={"arrowstyle": "-|>", "color": "#1f77b4", "lw": 1.2, "mutation_scale": 14})
        ax.plot(truth.y[0], truth.x[0], "o", color="#1f77b4", ms=8, mfc="white", mew=2, label="AUV start")
        ax.plot(truth.y[-1], truth.x[-1], "s", color="#1f77b4", ms=8, label="AUV end")
    if len(estimate):
        ax.plot(estimate.y, estimate.x, color="#d62728", lw=1, alpha=0.8, label="gateway estimate")
    for i, (bx, by) in enumerate(beacons):
        ax.plot(by, bx, "k^", ms=9, label="beacon" if i == 0 else None)
        ax.add_patch(Circle((by, bx), plan.d_max_m, fill=False, ls=":", color="k",
                            label=f"USBL reach ({plan.d_max_m:.0f} m)" if i == 0 else None))
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def plot_run(path: Path, plan: Plan, truth: Track, estimate: Track, usv: Track,
             beacons: list[tuple[float, float]], title: str) -> None:
    run_figure(plan, truth, estimate, usv, beacons, title).savefig(path, dpi=110)
