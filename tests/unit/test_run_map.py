"""The demo's map: only what is drawn is in the legend; start, end and direction are marked."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.evaluation.run_report import Track, plural, run_figure
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario


@pytest.fixture(scope="module")
def plan():  # type: ignore[no-untyped-def]
    return make_plan(load_scenario("quick"), seed=0)


def _track(xs: list[float], ys: list[float]) -> Track:
    return Track(np.arange(len(xs), dtype=float), np.array(xs, dtype=float), np.array(ys, dtype=float))


def _legend(fig) -> list[str]:  # type: ignore[no-untyped-def]
    return [t.get_text() for t in fig.axes[0].get_legend().get_texts()]


def test_a_run_with_a_beacon_shows_its_reach_and_the_ends_of_the_track(plan) -> None:  # type: ignore[no-untyped-def]
    truth = _track([0, 100, 200, 300, 400], [0, 50, 100, 150, 200])
    fig = run_figure(plan, truth, truth, _track([0, 300], [100, 400]), [(300.0, 300.0)], "t")
    labels = _legend(fig)
    assert {"AUV start", "AUV end", "beacon", f"USBL reach ({plan.d_max_m:.0f} m)", "USV track"} <= set(labels)
    ax = fig.axes[0]
    assert [type(p).__name__ for p in ax.patches].count("Circle") == 1  # the range circle
    arrows = [c for c in ax.get_children() if type(c).__name__ == "Annotation"]
    assert len(arrows) >= 3


def test_a_run_without_beacons_lists_no_beacon_and_no_motionless_usv(plan) -> None:  # type: ignore[no-untyped-def]
    truth = _track([0, 100, 200], [0, 0, 0])
    fig = run_figure(plan, truth, truth, _track([0, 0, 0.2], [100, 100, 100]), [], "t")
    labels = _legend(fig)
    assert "USV track" not in labels
    assert not any("beacon" in label or "reach" in label for label in labels)
    assert "Circle" not in [type(p).__name__ for p in fig.axes[0].patches]


def test_plurals() -> None:
    assert (plural(1, "beacon"), plural(0, "beacon"), plural(3, "beacon")) == ("1 beacon", "0 beacons", "3 beacons")
