"""The coverage target's search of the calibration threshold (planner._fewest_for_target) and of
other draws (planner._fewer_by_draws), on a known law: coverage and beacon count as functions of
the threshold (and the draw), no walk, no route."""

from __future__ import annotations

import math
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from gateway.planning import planner
from gateway.planning.bounds import PlanningError

ALGORITHM1 = 450.0


def _trial_of(share: Callable[[float], float], beacons: Callable[[float], int],
              too_many_below: float = 0.0) -> tuple[Callable[[float], Any], list[float]]:
    """A trial function on a law, and the thresholds it was called at."""
    calls: list[float] = []

    def trial(threshold: float) -> Any:
        calls.append(threshold)
        if threshold < too_many_below:
            raise PlanningError("more than 200 beacons")
        walk = SimpleNamespace(points=tuple(range(beacons(threshold))))
        predicted = SimpleNamespace(share_of_planned=share(threshold), covered_fraction=share(threshold))
        return planner._Trial(threshold, 0, walk, None, 0, predicted)  # type: ignore[arg-type]

    return trial, calls


def _smooth_law(threshold: float) -> float:
    """Coverage falling with the threshold's logarithm: 0.99 at 50 m and below, 0.95 at 450 m."""
    return 0.99 - 0.04 * max(math.log(threshold / 50.0), 0.0) / math.log(450.0 / 50.0)


def _count(threshold: float) -> int:
    return round(3000.0 / threshold)  # a beacon per threshold's worth of error growth


@pytest.mark.parametrize("target", [0.955, 0.97, 0.985])
def test_the_search_finds_the_largest_threshold_that_meets_the_target(target: float) -> None:
    trial, calls = _trial_of(_smooth_law, _count)
    found = planner._fewest_for_target(trial, trial(ALGORITHM1), target, math.log(2.0))
    exact = 50.0 * (450.0 / 50.0) ** ((0.99 - target) / 0.04)  # where the law meets the target
    assert found.predicted.share_of_planned >= target
    assert found.threshold <= exact
    # the fewest beacons to one: stopping one beacon or 2 % short of the exact threshold
    assert found.beacons <= _count(exact) + 1 or found.threshold >= exact / 1.02
    assert len(calls) - 1 <= planner.TARGET_TRIALS
    assert all(t <= ALGORITHM1 for t in calls)


def test_a_noisy_law_still_ends_at_a_threshold_that_meets_it() -> None:
    """Random placement makes the coverage jitter about its trend: the answer must meet the
    target as tried, whatever the jitter, and is the best trial met."""
    rng = np.random.default_rng(7)
    jitter = {round(t, 6): rng.normal(0.0, 0.003) for t in np.geomspace(15.0, ALGORITHM1, 4000)}

    def noisy(threshold: float) -> float:
        key = min(jitter, key=lambda t: abs(t - threshold))
        return _smooth_law(threshold) + jitter[key]

    trial, calls = _trial_of(noisy, _count)
    found = planner._fewest_for_target(trial, trial(ALGORITHM1), 0.97, math.log(2.0))
    assert found.predicted.share_of_planned >= 0.97
    met = [t for t in calls if noisy(t) >= 0.97]
    assert found.threshold == max(met) or found.beacons <= min(_count(t) for t in met) + 1


def test_thresholds_asking_for_too_many_beacons_count_as_above_the_answer() -> None:
    trial, calls = _trial_of(_smooth_law, _count, too_many_below=120.0)
    found = planner._fewest_for_target(trial, trial(ALGORITHM1), 0.97, math.log(4.0))  # met at 150 m
    assert found.predicted.share_of_planned >= 0.97 and found.threshold >= 120.0
    assert any(t < 120.0 for t in calls)  # it did step into the refused range, and came back


def test_an_unreachable_target_keeps_the_best_coverage_tried() -> None:
    trial, calls = _trial_of(_smooth_law, _count)
    found = planner._fewest_for_target(trial, trial(ALGORITHM1), 0.995, math.log(2.0))
    assert found.predicted.share_of_planned == pytest.approx(0.99)
    assert found.threshold <= 50.0  # on the plateau, the most any threshold gives
    assert min(calls) == pytest.approx(planner.MIN_THRESHOLD_M)  # it went down to the floor


def _draws_trial(table: dict[int, tuple[int, float]], refused: frozenset[int] = frozenset()
                 ) -> tuple[Callable[[float, int], Any], list[tuple[float, int]]]:
    """Draw ``k`` gives ``table[k]`` = (beacons, share) at whatever threshold it is tried."""
    calls: list[tuple[float, int]] = []

    def trial(threshold: float, draw: int) -> Any:
        calls.append((threshold, draw))
        if draw in refused:
            raise PlanningError("more than 200 beacons")
        beacons, share = table[draw]
        walk = SimpleNamespace(points=tuple(range(beacons)))
        predicted = SimpleNamespace(share_of_planned=share, covered_fraction=share)
        return planner._Trial(threshold, draw, walk, None, 0, predicted)  # type: ignore[arg-type]

    return trial, calls


def test_other_draws_give_fewer_beacons_only_where_they_still_meet_the_target() -> None:
    """Target 0.97, the search's answer 20 beacons at 147 m. Draw 1 needs more beacons; draw 2 meets
    it with fewer and becomes the best, so the next draws are tried 1.1 x higher; draw 3 has as many
    as the best and less coverage, draw 4 fewer but misses the target; draw 5 as many as the
    best and more coverage: the best; draw 6 is refused (too many beacons) and skipped."""
    table = {0: (20, 0.975), 1: (22, 0.98), 2: (18, 0.972), 3: (18, 0.971), 4: (15, 0.96), 5: (18, 0.979)}
    trial, calls = _draws_trial(table, refused=frozenset({6}))
    found = trial(147.0, 0)
    best = planner._fewer_by_draws(trial, found, 0.97, ceiling=ALGORITHM1)
    assert [d for _, d in calls[1:]] == list(range(1, planner.OTHER_DRAWS + 1))
    tried = {d: t for t, d in calls[1:]}
    assert tried[1] == tried[2] == pytest.approx(147.0 * planner.DRAW_GROWTH)
    assert tried[3] == tried[4] == tried[5] == pytest.approx(147.0 * planner.DRAW_GROWTH**2)
    assert tried[6] == pytest.approx(147.0 * planner.DRAW_GROWTH**3)
    assert best.draw == 5 and best.threshold == pytest.approx(147.0 * planner.DRAW_GROWTH**2)


def test_other_draws_never_raise_the_threshold_past_algorithm_1s_nor_return_a_miss() -> None:
    """Met already at Algorithm 1's threshold: the draws are tried at that threshold, not above, and
    draws that miss the target (whatever their count) leave the answer as it was."""
    trial, calls = _draws_trial({0: (5, 0.96), **{k: (4, 0.94) for k in range(1, 10)}})
    found = trial(ALGORITHM1, 0)
    best = planner._fewer_by_draws(trial, found, 0.95, ceiling=ALGORITHM1)
    assert best is found
    assert len(calls) == 1 + planner.OTHER_DRAWS and all(t == ALGORITHM1 for t, _ in calls)
