"""``auvgw evaluate``: the report's contract, its figures, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gateway.cli import main
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario

CONTRACT = ("method", "d_max_m", "covered_once_fraction", "mean_coverage", "max_coverage", "p_coverage",
            "rmse_m", "endpoint_error_p50_m", "endpoint_error_p95_m", "calibration_success")


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    out = tmp_path_factory.mktemp("evaluation")
    assert main(["evaluate", "quick", "--runs", "8", "--seed", "2", "--d-max", "60", "120",
                 "--out", str(out)]) == 0
    return out, json.loads((out / "report.json").read_text())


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
    assert isinstance(figures, dict) and len(figures) == 6
    text = (out / "report.md").read_text()
    for name in figures.values():
        assert (out / name).stat().st_size > 10_000  # a real image, not an empty canvas
        assert f"]({name})" in text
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
