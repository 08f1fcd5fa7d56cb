"""The Monte Carlo engine's USBL gating with many beacons in range (issue 12, part 5).

A run hears one fix a ping cycle: the nearest deployed beacon within slant
range of its true pose (the first arrival). These tests fly a plan with a
dozen beacons in range at once, check that choice against the true tracks
and hold the batched filter to the filterpy loop on it.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from filter_log import Logged

from gateway.evaluation import monte_carlo as mc
from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray
from gateway.planning.plan import Plan, PlannedBeacon
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario

BEACONS = 12
D_MAX = 400.0


@functools.cache
def crowded_plan() -> Plan:
    """The quick scenario with a dozen beacons scattered about its first lanes, all on the seabed at the
    start, and a USBL reaching 400 m: most poses have several beacons in range."""
    plan = make_plan(load_scenario("quick"), seed=0, use_beacons=False)
    route = np.array([(w.x, w.y) for w in plan.auv_route])
    rng = np.random.default_rng(7)
    centre = route[: max(len(route) // 3, 2)].mean(axis=0)
    xy = centre + rng.uniform(-300.0, 300.0, (BEACONS, 2))
    depth = plan.auv_depth_m + 30.0
    beacons = tuple(PlannedBeacon(beacon_id=k + 1, x=float(x), y=float(y), lat=0.0, lon=0.0, depth=depth,
                                  planned_time_s=0.0, deadline_s=0.0, usv_arrival_s=plan.auv_start_delay_s)
                    for k, (x, y) in enumerate(xy))
    return dataclasses.replace(plan, beacons=beacons, d_max_m=D_MAX)


def test_each_run_hears_the_nearest_beacon_in_range_once_a_step() -> None:
    plan = crowded_plan()
    result = mc.simulate(plan, "proposed", 4, seed=2, max_steps=300)
    assert result.in_range_max >= 5  # several beacons in range at once: the case being tested
    f = result.fixes
    assert len(f.run) > 500
    # one fix per run and pose at most
    keys = f.run * result.poses + f.step
    assert len(np.unique(keys)) == len(keys)
    bxy = result.beacons.xy
    dz = result.beacons.depth - plan.auv_depth_m
    truth = result.truth.astype(np.float64)
    # every pose of every run with a beacon in range has a fix, from the nearest one
    pos = truth[:, 1:, None, :2]  # fixes apply at poses 1..n
    slant = np.sqrt(np.sum((bxy[None, None] - pos) ** 2, axis=-1) + dz**2)  # (R, n, B)
    in_range = slant <= D_MAX
    # the last pose of a run is its own: it was not moved by a step that fused it (a stopped run)
    has = np.zeros(in_range.shape[:2], dtype=bool)
    has[f.run, f.step - 1] = True
    assert np.array_equal(has, in_range.any(axis=-1))
    chosen = slant[f.run, f.step - 1, f.beacon]
    nearest = np.where(in_range, slant, np.inf).min(axis=-1)[f.run, f.step - 1]
    assert np.all(chosen <= nearest + 1e-3)  # float32 poses: ties within a millimetre
    assert result.in_range_total == int(in_range.sum())


def test_the_batched_engines_gating_equals_the_filterpy_loop_to_1e_9() -> None:
    """Same fixes heard and accepted, same states to 1e-9, with a dozen beacons in range."""
    plan = crowded_plan()
    batched, reference = Logged(), Logged()
    a = mc.simulate(plan, "proposed", 3, seed=5, max_steps=150, filter_factory=batched.wrap(BatchedNavFilter))
    b = mc.simulate(plan, "proposed", 3, seed=5, max_steps=150, filter_factory=reference.wrap(mc.FilterpyRuns))
    assert a.in_range_max >= 5
    assert len(a.fixes.run) > 200
    for name in ("step", "run", "beacon", "accepted"):
        assert np.array_equal(getattr(a.fixes, name), getattr(b.fixes, name)), name
    assert 0 < int(a.fixes.accepted.sum()) < len(a.fixes.run) or a.fixes.accepted.all()
    assert len(batched.states) == len(reference.states) == 150
    diff = np.array(batched.states) - np.array(reference.states)
    diff[..., 2] = np.mod(diff[..., 2] + math.pi, 2 * math.pi) - math.pi
    assert np.abs(diff).max() < 1e-9
    assert np.array_equal(a.truth, b.truth)


def test_the_engine_compiled_equals_the_engine_in_numpy() -> None:
    """The compiled filter (one update of every run that hears a fix) and the numpy one (a filter of
    those runs, a pass's first fixes apart): the same fixes, acceptances and estimates."""
    plan = crowded_plan()

    def numpy_form(x0: FloatArray, p0: FloatArray, params: FilterParams) -> mc.RunsFilter:
        return BatchedNavFilter(x0, p0, params, compiled=False)

    a = mc.simulate(plan, "proposed", 4, seed=3, max_steps=200)
    b = mc.simulate(plan, "proposed", 4, seed=3, max_steps=200, filter_factory=numpy_form)
    assert len(a.fixes.run) > 300
    for name in ("step", "run", "beacon", "accepted"):
        assert np.array_equal(getattr(a.fixes, name), getattr(b.fixes, name)), name
    np.testing.assert_allclose(a.estimate, b.estimate, rtol=0.0, atol=1e-3)  # float32 records
    assert np.array_equal(a.truth, b.truth)
    assert a.cholesky_recoveries == b.cholesky_recoveries
