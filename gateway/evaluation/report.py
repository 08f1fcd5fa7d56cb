"""The evaluation's report: figures like the paper's 5 to 11, ``report.json`` and ``report.md``.

``report.json`` holds every figure's numbers: ``results`` is one row per
method and ``d_max`` (the contract: ``method``, ``d_max_m``,
``covered_once_fraction``, ``mean_coverage``, ``max_coverage``,
``p_coverage``, ``rmse_m``, ``endpoint_error_p50_m``,
``endpoint_error_p95_m``, ``calibration_success`` and more), each with its
``curves`` (RMSE and error percentiles over time, coverage histogram,
end-point errors); the coverage-count maps, too large for JSON, are in
``coverage_maps.npz`` beside it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gateway.evaluation.coverage import Grid
from gateway.nav.models import FloatArray
from gateway.planning.export import draw_plan_map
from gateway.planning.plan import Plan

METHOD_LABELS = {"ukf_only": "UKF only", "random_beacons": "random beacons", "proposed": "proposed"}
METHOD_COLOURS = {"ukf_only": "#d62728", "random_beacons": "#ff7f0e", "proposed": "#1f77b4"}
PAPER_COVERED_ONCE = 0.88  # section 5.2: "88% of the areas are covered at minimum once"
PAPER_MAX_COVERAGE_WITHOUT = 14  # "others exhibited up to 14-fold redundant coverage"

FIGURES = {
    "beacons": "fig5_beacons_per_d_max.png",
    "maps": "fig6_coverage_maps.png",
    "histogram": "fig8_coverage_histogram.png",
    "error": "fig9_error_over_time.png",
    "rmse": "fig10_rmse.png",
    "endpoint": "fig11_endpoint_error.png",
    "curves": "fig12_beacon_curves.png",
}
GOAL_COVERED = 0.93  # issue 12: the proposed plan covers at least this at every d_max
GOAL_RANDOM_FACTOR = 1.5  # random placement needs at least this many times the beacons for that coverage
GOAL_MODEL_POINTS = 0.02  # the coverage model within 2 points of the Monte Carlo
NAIVE_REVEALS, PROPOSED_REVEALS = 0.3, 0.1  # where the naive plan reveals >= 0.3 of the lanes, ours <= 0.1


@dataclass(frozen=True)
class Evaluation:
    scenario: str
    runs: int
    seed: int
    options: dict[str, Any]
    plans: dict[float, Plan]  # by d_max
    rows: list[dict[str, Any]]
    maps: dict[tuple[str, float], FloatArray]  # (method, d_max) -> mean coverage count per cell
    grid: Grid
    beacon_curves: dict[str, Any] = field(default_factory=dict)  # by d_max ("300"), evaluate.beacon_curves

    def row(self, method: str, d_max: float) -> dict[str, Any] | None:
        return next((r for r in self.rows if r["method"] == method and r["d_max_m"] == d_max), None)

    @property
    def methods(self) -> list[str]:
        return [m for m in METHOD_LABELS if any(r["method"] == m for r in self.rows)]

    @property
    def d_max(self) -> list[float]:
        return sorted(self.plans)


def write_report(ev: Evaluation, out: Path) -> dict[str, Path]:
    """Figures, ``report.json``, ``coverage_maps.npz`` and ``report.md`` into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    out.mkdir(parents=True, exist_ok=True)
    paths = {name: out / file for name, file in FIGURES.items()}
    _beacons_figure(ev, paths["beacons"])
    _maps_figure(ev, paths["maps"])
    _histogram_figure(ev, paths["histogram"])
    _error_figure(ev, paths["error"])
    _rmse_figure(ev, paths["rmse"])
    _endpoint_figure(ev, paths["endpoint"])
    _curves_figure(ev, paths["curves"])
    paths["maps_npz"] = out / "coverage_maps.npz"
    arrays: dict[str, Any] = {"x0": ev.grid.x0, "y0": ev.grid.y0, "cell": ev.grid.cell, "inside": ev.grid.inside}
    arrays.update({f"{m}_{d:g}": a for (m, d), a in ev.maps.items()})
    np.savez_compressed(paths["maps_npz"], **arrays)
    paths["json"] = out / "report.json"
    paths["json"].write_text(json.dumps(_json_ready({
        "schema": "auvgw.evaluation/1", "scenario": ev.scenario, "runs": ev.runs, "seed": ev.seed,
        "options": ev.options, "claims": claims(ev),
        "plans": {f"{d:g}": {"beacons": len(p.beacons), "prediction": p.prediction,
                             "coverage_target": p.coverage_target,
                             "calibration_threshold_m": p.calibration_threshold_m,
                             "placed_by": [b.placed_by for b in p.beacons],
                             "predicted_covered_once_fraction": p.predicted_covered_fraction,
                             "predicted_planned_fraction": p.predicted_planned_fraction,
                             "predicted_p_coverage": p.predicted_p_coverage,
                             "predicted_covered_once_fraction_no_fix": p.predicted_covered_fraction_no_fix,
                             "concealment_score": p.concealment_score,
                             "naive_concealment_score": p.naive_concealment_score,
                             "beacon_xy_m": [[b.x, b.y] for b in p.beacons]} for d, p in ev.plans.items()},
        "beacon_curves": ev.beacon_curves,
        "figures": {name: path.name for name, path in paths.items() if name in FIGURES},
        "results": ev.rows}), indent=1))
    paths["markdown"] = out / "report.md"
    paths["markdown"].write_text(markdown(ev))
    return paths


def _json_ready(value: Any) -> Any:
    """NaN and infinities are not JSON: they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return _json_ready(value.item())
    return value


# --------------------------------------------------------------------------
# the findings against the paper's claims


def coverage_std(histogram: Sequence[float]) -> float:
    """Standard deviation of the coverage count over the target's cells (lower: more uniform)."""
    h = np.asarray(histogram, dtype=np.float64)
    if h.sum() <= 0:
        return math.nan
    counts = np.arange(len(h))
    mean = float((h * counts).sum() / h.sum())
    return float(math.sqrt((h * (counts - mean) ** 2).sum() / h.sum()))


def error_growth(row: dict[str, Any]) -> tuple[float, float]:
    """RMSE over the first and the last fifth of the mission."""
    rmse = np.asarray(row["curves"]["rmse_m"], dtype=np.float64)
    fifth = max(len(rmse) // 5, 1)
    return float(np.sqrt(np.mean(rmse[:fifth] ** 2))), float(np.sqrt(np.mean(rmse[-fifth:] ** 2)))


def claims(ev: Evaluation) -> list[dict[str, Any]]:
    """Each of the paper's section 5.2 claims beside what this evaluation finds, per d_max."""
    out = []
    for d in ev.d_max:
        proposed, baseline = ev.row("proposed", d), ev.row("ukf_only", d)
        if proposed is None or baseline is None:
            continue
        if not ev.plans[d].beacons:
            out.append({"d_max_m": d, "claim": "the proposed method calibrates where the error would pass "
                        "eta * d_max", "paper": "beacons at every d_max (figure 5)",
                        "ours": f"no beacon: the predicted 95 % error never reaches "
                                f"{ev.plans[d].calibration_threshold_m:g} m, so the plan is the UKF alone",
                        "holds": None})
            continue
        p_std = coverage_std(proposed["curves"]["coverage_histogram"])
        b_std = coverage_std(baseline["curves"]["coverage_histogram"])
        p_first, p_last = error_growth(proposed)
        b_first, b_last = error_growth(baseline)
        out += [
            {"d_max_m": d, "claim": "88 % of the area is covered at least once with the proposed method",
             "paper": PAPER_COVERED_ONCE, "ours": proposed["covered_once_fraction"],
             "holds": proposed["covered_once_fraction"] >= PAPER_COVERED_ONCE},
            {"d_max_m": d, "claim": "coverage is more uniform than without calibration",
             "paper": f"without calibration some regions missed, others covered up to "
                      f"{PAPER_MAX_COVERAGE_WITHOUT} times",
             "ours": {"proposed_count_std": p_std, "ukf_only_count_std": b_std,
                      "proposed_max": proposed["max_coverage"], "ukf_only_max": baseline["max_coverage"],
                      "proposed_missed": 1.0 - proposed["covered_once_fraction"],
                      "ukf_only_missed": 1.0 - baseline["covered_once_fraction"]},
             "holds": p_std < b_std},
            {"d_max_m": d, "claim": "the error stays bounded while the baselines' grows",
             "paper": "RMSE of the proposed method confined by the beacons (figure 10)",
             "ours": {"proposed_rmse_first_fifth_m": p_first, "proposed_rmse_last_fifth_m": p_last,
                      "ukf_only_rmse_first_fifth_m": b_first, "ukf_only_rmse_last_fifth_m": b_last,
                      "calibration_threshold_m": ev.plans[d].calibration_threshold_m},
             "holds": p_last <= ev.plans[d].calibration_threshold_m and p_last < b_last},
        ]
    return out + goals(ev)


def goals(ev: Evaluation) -> list[dict[str, Any]]:
    """Issue 12's goals per d_max: coverage, against random beacons, the model, concealment."""
    out: list[dict[str, Any]] = []
    for d in ev.d_max:
        plan = ev.plans[d]
        proposed, random, baseline = ev.row("proposed", d), ev.row("random_beacons", d), ev.row("ukf_only", d)
        if proposed is not None:
            out.append({"d_max_m": d, "claim": f"the proposed plan covers at least {GOAL_COVERED} once",
                        "paper": "issue 12", "ours": proposed["covered_once_fraction"],
                        "holds": proposed["covered_once_fraction"] >= GOAL_COVERED})
        if proposed is not None and random is not None and plan.beacons:
            out.append({"d_max_m": d, "claim": "the proposed plan beats as many random beacons on covered fraction "
                        "and RMSE", "paper": "issue 12",
                        "ours": {"proposed_covered": proposed["covered_once_fraction"],
                                 "random_covered": random["covered_once_fraction"],
                                 "proposed_rmse_m": proposed["rmse_m"], "random_rmse_m": random["rmse_m"]},
                        "holds": proposed["covered_once_fraction"] > random["covered_once_fraction"]
                        and proposed["rmse_m"] < random["rmse_m"]})
        curve = ev.beacon_curves.get(f"{d:g}")
        if curve and plan.beacons:
            needed = curve["random_needed"]
            tried = max(p["beacons"] for p in curve["random"])
            out.append({"d_max_m": d, "claim": f"random placement needs at least {GOAL_RANDOM_FACTOR}x the proposed "
                        "plan's beacons for its covered fraction", "paper": "issue 12",
                        "ours": {"proposed_beacons": len(plan.beacons), "proposed_covered": curve[
                            "plan_covered_once_fraction"],
                                 "random_beacons_needed": f"more than {tried}" if needed is None else needed,
                                 "within_a_standard_error": _needed_range(curve),
                                 "curve_runs": curve["runs"]},
                        "holds": needed is None or needed >= GOAL_RANDOM_FACTOR * len(plan.beacons)})
        for row, predicted in ((proposed, plan.predicted_covered_fraction),
                               (baseline, plan.predicted_covered_fraction_no_fix)):
            if row is None or (row is proposed and not plan.beacons):
                continue
            out.append({"d_max_m": d, "claim": f"the coverage model predicts {METHOD_LABELS[row['method']]} "
                        f"within {GOAL_MODEL_POINTS * 100:g} points", "paper": "issue 12",
                        "ours": {"predicted": predicted, "measured": row["covered_once_fraction"]},
                        "holds": abs(predicted - row["covered_once_fraction"]) <= GOAL_MODEL_POINTS})
        if plan.naive_concealment_score >= NAIVE_REVEALS:
            out.append({"d_max_m": d, "claim": f"where the naive plan reveals >= {NAIVE_REVEALS} of the lanes, the "
                        f"proposed reveals <= {PROPOSED_REVEALS}", "paper": "issue 12",
                        "ours": {"proposed": plan.concealment_score, "naive": plan.naive_concealment_score},
                        "holds": plan.concealment_score <= PROPOSED_REVEALS})
    return out


def _needed_range(curve: dict[str, Any]) -> str:
    """The random count reaching the plan's coverage on the random curve a standard error above and below."""
    tried = max(pt["beacons"] for pt in curve["random"])
    low, high = curve.get("random_needed_range", (None, None))
    return " to ".join(f"more than {tried}" if v is None else f"{v:.1f}" for v in (low, high))


def markdown(ev: Evaluation) -> str:
    lines = [f"# Evaluation of the `{ev.scenario}` scenario", "",
             f"{ev.runs} Monte Carlo runs per method and d_max, seed {ev.seed}, the filter in the loop "
             f"(the AUV steers on its estimate; coverage painted from the true track). "
             f"Options: {', '.join(f'{k} = {v}' for k, v in ev.options.items())}.", "",
             "| method | d_max (m) | beacons | covered once | mean cov. | max cov. | P(C >= 1 - delta) | "
             "RMSE (m) | end p50 (m) | end p95 (m) | calibration | concealment: proposed / naive |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in ev.rows:
        cal = "-" if r.get("calibration_success") is None else f"{r['calibration_success']:.2f}"
        conceal = (f"{r['concealment_score']:.3f} / {r['naive_concealment_score']:.3f}"
                   if "concealment_score" in r else "-")
        lines.append(f"| {METHOD_LABELS.get(r['method'], r['method'])} | {r['d_max_m']:g} | {r['beacons']} | "
                     f"{r['covered_once_fraction']:.3f} | {r['mean_coverage']:.2f} | {r['max_coverage']:.1f} | "
                     f"{r['p_coverage']:.2f} | {r['rmse_m']:.1f} | {r['endpoint_error_p50_m']:.1f} | "
                     f"{r['endpoint_error_p95_m']:.1f} | {cal} | {conceal} |")
    lines += ["", "Concealment (share of the AUV's lanes an observer of the surface reconstructs; lower is "
              "better):", ""]
    for d, p in sorted(ev.plans.items()):
        lines.append(f"* d_max {d:g} m: {len(p.beacons)} beacons, proposed {p.concealment_score:.3f}, "
                     f"naive plan {p.naive_concealment_score:.3f}")
    lines += ["", "Plans (the prediction each used; the coverage model's expectation against the Monte Carlo):", ""]
    for d, p in sorted(ev.plans.items()):
        placed = ", ".join(f"{n} by {k}" for k in ("range", "max_error", "coverage")
                           if (n := sum(b.placed_by == k for b in p.beacons)))
        lines.append(f"* d_max {d:g} m: prediction `{p.prediction}`, coverage target "
                     f"{p.coverage_target:g}, threshold {p.calibration_threshold_m:.0f} m, "
                     f"{len(p.beacons)} beacons ({placed or 'none'}); predicted covered once "
                     f"{p.predicted_covered_fraction:.3f} of {p.predicted_planned_fraction:.3f} flown exactly, "
                     f"P(C >= 0.9) {p.predicted_p_coverage:.2f}")
    if ev.beacon_curves:
        lines += ["", "Beacons against coverage and RMSE (figure 12; "
                  f"{next(iter(ev.beacon_curves.values()))['runs']} runs a point; random the mean of "
                  f"{next(iter(ev.beacon_curves.values()))['random'][0]['draws']} layouts):",
                  "", "| d_max (m) | placement | beacons: covered once / RMSE m |", "|---|---|---|"]
        for key, c in ev.beacon_curves.items():
            for kind in ("proposed", "random"):
                points = "; ".join(f"{pt['beacons']}: {pt['covered_once_fraction']:.3f}"
                                   + (f" +- {pt['covered_once_se']:.3f}" if "covered_once_se" in pt else "")
                                   + f" / {pt['rmse_m']:.0f}" for pt in c[kind])
                lines.append(f"| {key} | {kind} | {points} |")
            needed = c["random_needed"]
            tried = max(pt["beacons"] for pt in c["random"])
            needed_text = f"more than {tried}" if needed is None else f"{needed:.1f}"
            lines.append(f"| {key} | random beacons for the plan's {c['plan_covered_once_fraction']:.3f} "
                         f"({c['plan_beacons']} proposed) | {needed_text} ({_needed_range(c)} within a "
                         "standard error of the random layouts) |")
    lines += ["", "## Against the paper's claims", ""]
    for c in claims(ev):
        verdict = {True: "holds", False: "does not hold", None: "not applicable"}[c["holds"]]
        lines.append(f"* d_max {c['d_max_m']:g} m, *{c['claim']}*: {verdict}; ours: {_brief(c['ours'])}")
    lines += [""]
    titles = {"beacons": "Beacons and their range per d_max (paper figure 5)",
              "maps": "Mean coverage count per cell, per method (figures 6 and 7)",
              "histogram": "Share of the target by coverage count (figure 8)",
              "error": "Position error over time, median and 5 to 95 % band (figure 9)",
              "rmse": "RMSE per method (figure 10)",
              "endpoint": "End-point error density (figure 11)",
              "curves": "Covered fraction and RMSE against the number of beacons, proposed and random (figure 12)"}
    for name, file in FIGURES.items():
        if name == "curves" and not ev.beacon_curves:
            continue
        lines += [f"## {titles[name]}", "", f"![{titles[name]}]({file})", ""]
    return "\n".join(lines)


def _brief(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, dict):
        return ", ".join(f"{k} {_brief(v)}" for k, v in value.items())
    return str(value)


# --------------------------------------------------------------------------
# figures


def _grid_axes(n: int) -> tuple[Any, Any]:
    import matplotlib.pyplot as plt

    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 5.5 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes.flat


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _beacons_figure(ev: Evaluation, path: Path) -> None:
    fig, axes = _grid_axes(len(ev.d_max))
    for ax, d in zip(axes, ev.d_max, strict=False):
        plan = ev.plans[d]
        draw_plan_map(ax, plan, routes=False)
        ax.plot([w.y for w in plan.auv_route], [w.x for w in plan.auv_route], color="#1f77b4", lw=0.4)
        ax.set_title(f"d_max {d:g} m: {len(plan.beacons)} beacons")
    _save(fig, path)


def _maps_figure(ev: Evaluation, path: Path) -> None:
    import matplotlib.pyplot as plt

    methods, ds = ev.methods, ev.d_max
    fig, axes = plt.subplots(len(methods), len(ds), figsize=(4.2 * len(ds), 3.8 * len(methods)), squeeze=False)
    g = ev.grid
    extent = (g.y0, g.y0 + g.n_y * g.cell, g.x0, g.x0 + g.n_x * g.cell)
    top = max((float(np.nanmax(a)) for a in ev.maps.values() if a.size), default=1.0)
    image = None
    for i, m in enumerate(methods):
        for j, d in enumerate(ds):
            ax = axes[i, j]
            counts = ev.maps.get((m, d))
            if counts is not None:
                shown = np.where(g.inside, counts, np.nan)
                image = ax.imshow(shown, origin="lower", extent=extent, vmin=0.0, vmax=top, cmap="viridis")
            ax.set_title(f"{METHOD_LABELS[m]}, d_max {d:g} m", fontsize=9)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=7)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.6, label="mean coverage count")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _per_d_max(ev: Evaluation, path: Path, draw: Callable[[Any, int, str, dict[str, Any]], None],
               xlabel: str, ylabel: str, after: Callable[[Any, float], None] | None = None) -> None:
    """One panel per d_max; ``draw(ax, k, method, row)`` adds each method's row to it."""
    fig, axes = _grid_axes(len(ev.d_max))
    for ax, d in zip(axes, ev.d_max, strict=False):
        for k, m in enumerate(ev.methods):
            row = ev.row(m, d)
            if row is not None:
                draw(ax, k, m, row)
        if after is not None:
            after(ax, d)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"d_max {d:g} m")
        ax.legend(fontsize=7)
    _save(fig, path)


def _histogram_figure(ev: Evaluation, path: Path) -> None:
    width = 0.8 / max(len(ev.methods), 1)

    def draw(ax: Any, k: int, m: str, row: dict[str, Any]) -> None:
        h = np.asarray(row["curves"]["coverage_histogram"], dtype=np.float64)
        ax.bar(np.arange(len(h)) + (k - (len(ev.methods) - 1) / 2) * width, h / max(h.sum(), 1e-12), width,
               color=METHOD_COLOURS[m], label=METHOD_LABELS[m])

    _per_d_max(ev, path, draw, "coverage count", "share of the target")


def _error_figure(ev: Evaluation, path: Path) -> None:
    def draw(ax: Any, k: int, m: str, row: dict[str, Any]) -> None:
        c = row["curves"]
        t = np.asarray(c["time_s"]) / 3600.0
        ax.fill_between(t, c["error_p05_m"], c["error_p95_m"], color=METHOD_COLOURS[m], alpha=0.18)
        ax.plot(t, c["error_p50_m"], color=METHOD_COLOURS[m], label=f"{METHOD_LABELS[m]} median")
        ax.plot(t, c["rmse_m"], color=METHOD_COLOURS[m], ls=":", lw=1, label=f"{METHOD_LABELS[m]} RMSE")

    def bound(ax: Any, d: float) -> None:
        ax.axhline(ev.plans[d].calibration_threshold_m, color="k", ls="--", lw=0.8, label="V_max")

    _per_d_max(ev, path, draw, "mission time (h)", "horizontal position error (m)", bound)


def _rmse_figure(ev: Evaluation, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    width = 0.8 / max(len(ev.methods), 1)
    x = np.arange(len(ev.d_max))
    for k, m in enumerate(ev.methods):
        values = [(ev.row(m, d) or {}).get("rmse_m", math.nan) for d in ev.d_max]
        ax.bar(x + (k - (len(ev.methods) - 1) / 2) * width, values, width, color=METHOD_COLOURS[m],
               label=METHOD_LABELS[m])
    ax.set_xticks(x, [f"{d:g}" for d in ev.d_max])
    ax.set_xlabel("d_max (m)")
    ax.set_ylabel("RMSE over the mission (m)")
    ax.legend()
    _save(fig, path)


def _endpoint_figure(ev: Evaluation, path: Path) -> None:
    def draw(ax: Any, k: int, m: str, row: dict[str, Any]) -> None:
        errors = np.asarray(row["curves"]["endpoint_errors_m"], dtype=np.float64)
        ax.hist(errors, bins=30, density=True, histtype="step", lw=1.5, color=METHOD_COLOURS[m],
                label=METHOD_LABELS[m])

    _per_d_max(ev, path, draw, "end-point error (m)", "density")


def _curves_figure(ev: Evaluation, path: Path) -> None:
    """Per d_max: covered once (left axis) and RMSE (right) against the beacons, proposed and random."""
    if not ev.beacon_curves:
        return
    fig, axes = _grid_axes(len(ev.beacon_curves))
    for ax, (d, c) in zip(axes, ev.beacon_curves.items(), strict=False):
        right = ax.twinx()
        floor = min(p["covered_once_fraction"] for kind in ("proposed", "random") for p in c[kind]) - 0.01
        for kind, method in (("proposed", "proposed"), ("random", "random_beacons")):
            b = [p["beacons"] for p in c[kind]]
            covered = [p["covered_once_fraction"] for p in c[kind]]
            ax.fill_between(b, floor, covered, color=METHOD_COLOURS[method], alpha=0.2, lw=0)
            ax.plot(b, covered, "o-", color=METHOD_COLOURS[method], lw=2,
                    label=f"{METHOD_LABELS[method]}: covered once")
            if all("covered_once_se" in p for p in c[kind]):  # the random layouts' standard error
                ax.errorbar(b, covered, yerr=[p["covered_once_se"] for p in c[kind]], fmt="none",
                            color=METHOD_COLOURS[method], capsize=3, lw=1)
            right.plot(b, [p["rmse_m"] for p in c[kind]], "s--", color=METHOD_COLOURS[method], alpha=0.6,
                       label=f"{METHOD_LABELS[method]}: RMSE")
        ax.axhline(GOAL_COVERED, color="k", ls=":", lw=0.8)
        ax.set_ylim(bottom=floor)
        ax.set_xlabel("beacons")
        ax.set_ylabel("covered at least once")
        right.set_ylabel("RMSE (m)")
        layouts = c["random"][0].get("draws") if c["random"] else None
        ax.set_title(f"d_max {d} m ({c['runs']} runs a point" + (f"; random: {layouts} layouts, +- 1 s.e.)"
                                                                 if layouts else ")"))
        lines = ax.get_legend_handles_labels()
        more = right.get_legend_handles_labels()
        ax.legend(lines[0] + more[0], lines[1] + more[1], fontsize=7)
    _save(fig, path)
