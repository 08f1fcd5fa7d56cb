"""The evaluation's trade-off curves and issue 12's goals in the report (parts 4 and 6)."""

from __future__ import annotations

import math

import pytest

from gateway.evaluation.evaluate import CURVE_COUNT_FACTORS, CURVE_DRAWS, _crossing, beacon_curves, plan_facts
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, load_scenario


def _curve(*points: tuple[int, float]) -> list[dict[str, float]]:
    return [{"beacons": b, "covered_once_fraction": c, "rmse_m": 0.0} for b, c in points]


def test_the_random_count_reaching_a_coverage_by_hand() -> None:
    curve = _curve((2, 0.90), (3, 0.92), (4, 0.96))
    assert _crossing(curve, 0.94) == pytest.approx(3.5)
    assert _crossing(curve, 0.92) == pytest.approx(3.0)
    assert _crossing(curve, 0.85) == 2.0  # already there at the fewest tried
    assert _crossing(curve, 0.97) is None  # never, within the counts tried


def test_beacon_curves_on_quick() -> None:
    """Four runs a point: the random layouts are flown with a third of them each (one)."""
    scenario = load_scenario("quick", [Override("usbl.d_max_m", 200.0, "--d-max"),
                                       Override("planner.coverage_target", 0.995, "t")])
    plan = make_plan(scenario, seed=0)
    curves = beacon_curves(plan, scenario, 4, 1, 0.1, 0.05)
    proposed, random = curves["proposed"], curves["random"]
    assert [p["beacons"] for p in proposed] == sorted({p["beacons"] for p in proposed})
    assert len(plan.beacons) in [p["beacons"] for p in proposed]
    assert len(proposed) >= 2  # Algorithm 1's threshold and the plan's give different counts here
    assert [p["beacons"] for p in random] == sorted({max(1, round(f * len(plan.beacons))) for f in CURVE_COUNT_FACTORS})
    for p in random:
        layouts = p["covered_once_by_layout"]
        assert p["draws"] == CURVE_DRAWS == len(layouts) and p["runs_per_draw"] == 1
        assert p["covered_once_fraction"] == pytest.approx(sum(layouts) / len(layouts))
        spread = math.sqrt(sum((c - p["covered_once_fraction"]) ** 2 for c in layouts) / (len(layouts) - 1))
        assert p["covered_once_se"] == pytest.approx(spread / math.sqrt(len(layouts)))
    assert any(p["covered_once_se"] > 0.0 for p in random)  # the layouts differ
    level = curves["plan_covered_once_fraction"]
    assert curves["random_needed"] == _crossing(random, level)
    above = [{**p, "covered_once_fraction": p["covered_once_fraction"] + p["covered_once_se"]} for p in random]
    below = [{**p, "covered_once_fraction": p["covered_once_fraction"] - p["covered_once_se"]} for p in random]
    assert curves["random_needed_range"] == [_crossing(above, level), _crossing(below, level)]
    for p in proposed + random:
        assert 0.0 < p["covered_once_fraction"] <= 1.0 and p["rmse_m"] > 0.0
    facts = plan_facts(plan)
    assert facts["prediction"] == "filter" and facts["coverage_target"] == 0.995
    assert facts["naive_concealment_score"] == plan.naive_concealment_score
