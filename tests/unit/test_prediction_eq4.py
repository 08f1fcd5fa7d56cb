"""``planner.prediction = "eq4"``: the paper's eq. 4 alone and Algorithm 1's threshold (issue 12, part 3)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gateway.nav.prediction import eq4_bias, eq4_radius, sample_path
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import Override, ScenarioError, load_scenario


def test_eq4_on_a_straight_run_and_a_turn_by_hand() -> None:
    # north at 2 m a step for 3 steps, then east for 2: mu(k) = sum_i d (exp(-i s^2 / 2) - 1) [cos, sin]
    path = sample_path(np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 4.0]]), 2.0, 1.0)
    s = 0.1
    shrink = [math.exp(-i * s * s / 2) - 1 for i in range(1, 6)]
    expected_x = np.concatenate([[0.0], np.cumsum([2 * shrink[0], 2 * shrink[1], 2 * shrink[2], 0.0, 0.0])])
    expected_y = np.concatenate([[0.0], np.cumsum([0.0, 0.0, 0.0, 2 * shrink[3], 2 * shrink[4]])])
    bias = eq4_bias(path, s)
    assert np.allclose(bias[:, 0], expected_x, atol=1e-12)
    assert np.allclose(bias[:, 1], expected_y, atol=1e-12)
    # from a fix at step 3 the index restarts: the first step east shrinks by exp(-s^2/2) - 1
    after = eq4_radius(path, s, start=3)
    assert after[0] == 0.0
    assert after[1] == pytest.approx(2 * abs(shrink[0]), rel=1e-12)


def test_the_scenario_field_is_checked_by_the_reader_and_named() -> None:
    assert load_scenario("quick").prediction == "filter"
    assert load_scenario("quick", [Override("planner.prediction", "eq4", "--prediction")]).prediction == "eq4"
    with pytest.raises(ScenarioError, match=r"field 'planner.prediction' \(--prediction\) is 'eq5', must be one of"):
        load_scenario("quick", [Override("planner.prediction", "eq5", "--prediction")])
    with pytest.raises(ScenarioError, match=r"'planner.prediction' \(test\) must be a string"):
        load_scenario("quick", [Override("planner.prediction", 4, "test")])


def test_plan_paper_eq4_places_beacons_at_every_range_fewer_as_it_grows() -> None:
    counts = []
    for d_max in (300.0, 500.0, 1000.0, 2000.0):
        scenario = load_scenario("paper", [Override("usbl.d_max_m", d_max, "--d-max"),
                                           Override("planner.prediction", "eq4", "--prediction")])
        plan = make_plan(scenario, seed=0)
        assert plan.prediction == "eq4"
        assert plan.calibration_threshold_m == pytest.approx(0.9 * d_max)
        # each fix is due where eq. 4 reaches eta * d_max (moved earlier at random: at most there)
        assert all(b.planned_time_s > 0 for b in plan.beacons)
        counts.append(len(plan.beacons))
        # the stored curve is eq. 4 with the fixes: never above the threshold
        assert max(plan.predicted_radius_m) <= 0.9 * d_max + 1e-6
        assert Plan.from_dict(json.loads(plan.to_json())).prediction == "eq4"
    assert all(c > 0 for c in counts)
    assert counts == sorted(counts, reverse=True) and counts[0] > counts[-1]


def test_auvgw_plan_prediction_flag(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "gateway.cli", "plan", "quick", "--prediction", "eq5",
                          "--out", str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 2
    assert "field 'planner.prediction' (--prediction) is 'eq5'" in out.stderr
