"""``auvgw evaluate``: the report's contract, its figures, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from figure_content import data_lines, ink_share, read_png, saved_figures, visible_axes
from matplotlib.figure import Figure

from gateway.cli import main
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario

CONTRACT = ("method", "d_max_m", "covered_once_fraction", "mean_coverage", "max_coverage", "p_coverage",
            "rmse_m", "endpoint_error_p50_m", "endpoint_error_p95_m", "calibration_success")


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object], dict[str, Figure]]:
    """The report directory, report.json, and every Figure as it was saved (by file name)."""
    out = tmp_path_factory.mktemp("evaluation")
    with saved_figures() as figures:
        assert main(["evaluate", "quick", "--runs", "8", "--seed", "2", "--d-max", "60", "120",
                     "--out", str(out)]) == 0
    return out, json.loads((out / "report.json").read_text()), figures


@pytest.fixture(scope="module")
def report(evaluated: tuple[Path, dict[str, object], dict[str, Figure]]) -> tuple[Path, dict[str, object]]:
    return evaluated[0], evaluated[1]


def test_report_rows_hold_the_contract(report: tuple[Path, dict[str, object]]) -> None:
    _, data = report
    rows = data["results"]
    assert isinstance(rows, list)
    assert {(r["method"], r["d_max_m"]) for r in rows} == {
        (m, d) for m in ("ukf_only", "random_beacons", "proposed") for d in (60.0, 120.0)}
    for r in rows:
        for key in CONTRACT:
            assert key in r, key
        assert 0.0 <= r["covered_once_fraction"] <= 1.0 and 0.0 <= r["p_coverage"] <= 1.0
        assert r["max_coverage"] >= r["mean_coverage"] > 0.0
        assert r["endpoint_error_p95_m"] >= r["endpoint_error_p50_m"] >= 0.0
        assert (r["calibration_success"] is None) == (r["method"] == "ukf_only")
    # the same noise without beacons whatever d_max: ukf_only is one Monte Carlo
    ukf = [r for r in rows if r["method"] == "ukf_only"]
    assert ukf[0]["rmse_m"] == ukf[1]["rmse_m"]


def test_report_writes_every_figure_and_the_markdown_embeds_them(report: tuple[Path, dict[str, object]]) -> None:
    out, data = report
    figures = data["figures"]
    assert isinstance(figures, dict) and len(figures) == 7  # figures 5 to 11 and the beacon curves (12)
    text = (out / "report.md").read_text()
    for name in figures.values():
        assert f"]({name})" in text
        # what is drawn, not the file's size: between a tenth and nine tenths of the pixels inked
        assert 0.1 < ink_share(read_png(out / name)) < 0.9, name
    assert (out / "coverage_maps.npz").is_file()
    assert data["claims"]


def test_same_seed_same_report(report: tuple[Path, dict[str, object]], tmp_path: Path) -> None:
    _, data = report
    assert main(["evaluate", "quick", "--runs", "8", "--seed", "2", "--d-max", "60", "120",
                 "--methods", "proposed", "--out", str(tmp_path)]) == 0
    again = json.loads((tmp_path / "report.json").read_text())["results"]
    first = [r for r in data["results"] if r["method"] == "proposed"]  # type: ignore[union-attr]
    for a, b in zip(first, again, strict=True):
        assert {k: a[k] for k in CONTRACT} == {k: b[k] for k in CONTRACT}


def test_evaluate_a_plan_file(tmp_path: Path) -> None:
    plan = make_plan(load_scenario("quick"), seed=1, d_max=80.0)
    plan.write(tmp_path / "plan.json")
    assert main(["evaluate", str(tmp_path / "plan.json"), "--runs", "4", "--methods", "proposed",
                 "--out", str(tmp_path / "out")]) == 0
    rows = json.loads((tmp_path / "out" / "report.json").read_text())["results"]
    assert [(r["method"], r["d_max_m"]) for r in rows] == [("proposed", 80.0)]


def test_bad_target_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "no-such-scenario", "--runs", "2", "--out", str(tmp_path)]) == 2
    assert "no-such-scenario" in capsys.readouterr().err
    (tmp_path / "broken.json").write_text("{not json")
    assert main(["evaluate", str(tmp_path / "broken.json"), "--runs", "2", "--out", str(tmp_path)]) == 2
    assert "broken.json" in capsys.readouterr().err


METHODS = ("ukf_only", "random_beacons", "proposed")
D_MAX = (60.0, 120.0)


def _row(data: dict[str, object], method: str, d_max: float) -> dict[str, object]:
    rows = data["results"]
    assert isinstance(rows, list)
    (row,) = [r for r in rows if r["method"] == method and r["d_max_m"] == d_max]
    return dict(row)


def test_figures_show_one_panel_per_d_max_and_one_series_per_method(
        evaluated: tuple[Path, dict[str, object], dict[str, Figure]]) -> None:
    _, data, caught = evaluated
    files = data["figures"]
    assert isinstance(files, dict)
    figs = {name: caught[file] for name, file in files.items()}

    for ax in visible_axes(figs["beacons"]):  # the route over the target, per d_max
        target = ax.patches[0].get_path().vertices  # the target area's fill, drawn first
        (route,) = data_lines(ax)
        drawn = np.column_stack([route.get_xdata(), route.get_ydata()])
        for axis in (0, 1):  # east, north: the route spans the target and stays near it
            lo, hi = target[:, axis].min(), target[:, axis].max()
            assert drawn[:, axis].max() - drawn[:, axis].min() > 0.8 * (hi - lo)
            assert lo - 250.0 < drawn[:, axis].min() and drawn[:, axis].max() < hi + 250.0
    assert len(visible_axes(figs["beacons"])) == len(D_MAX)

    maps = [ax for ax in figs["maps"].axes if ax.get_images()]
    assert len(maps) == len(METHODS) * len(D_MAX)
    for ax in maps:
        (img,) = ax.get_images()
        counts = np.ma.masked_invalid(np.asarray(img.get_array()))
        assert counts.count() > 0.5 * counts.size  # the target's cells are painted
        assert counts.min() >= 0.0 and counts.max() > 0.5  # swept at least once somewhere

    for name in ("histogram", "endpoint"):
        panels = visible_axes(figs[name])
        assert len(panels) == len(D_MAX), name
        for ax in panels:
            assert len(ax.containers if name == "histogram" else ax.patches) == len(METHODS), name
    for ax, d in zip(visible_axes(figs["histogram"]), D_MAX, strict=True):
        for bars, m in zip(ax.containers, METHODS, strict=True):
            shares = [b.get_height() for b in bars]
            assert sum(shares) == pytest.approx(1.0), (d, m)  # shares of the target

    assert len(visible_axes(figs["error"])) == len(D_MAX)
    for ax in visible_axes(figs["error"]):
        assert len(data_lines(ax)) == 2 * len(METHODS)  # a median and an RMSE per method
        assert len(ax.collections) == len(METHODS)  # the 5 to 95 % bands
        for line in data_lines(ax):
            t, err = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
            assert np.all(np.isfinite(err)) and err.max() > 0.0 and t.max() > 0.5  # hours of mission

    (rmse_ax,) = visible_axes(figs["rmse"])
    assert len(rmse_ax.containers) == len(METHODS)
    for bars, m in zip(rmse_ax.containers, METHODS, strict=True):
        heights = [b.get_height() for b in bars]
        assert heights == pytest.approx([_row(data, m, d)["rmse_m"] for d in D_MAX])  # the bars are the table
