"""The closed-loop Monte Carlo of ``auvgw evaluate`` (gateway.evaluation.monte_carlo)."""

from __future__ import annotations

import ast
import dataclasses
import functools
import math
from pathlib import Path

import numpy as np
import pytest
from filter_log import Logged

from gateway.evaluation import monte_carlo as mc
from gateway.nav import batched
from gateway.nav.batched import BatchedNavFilter
from gateway.nav.models import FloatArray
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from protocols.sensor_grades import SensorGrades
from sim_vehicle.batch import StepSensors


@functools.cache
def quick_plan() -> Plan:
    """The quick scenario at a d_max small enough to need beacons (two)."""
    plan = make_plan(load_scenario("quick"), seed=0, d_max=60.0)
    assert len(plan.beacons) >= 2
    return plan


@functools.cache
def perfect_plan() -> Plan:
    """The quick scenario with sensors, launch fix and heading all but exact."""
    tiny = SensorGrades(dvl_sigma_mps=1e-6, dvl_scale_factor_sigma=1e-9, gyro_arw_deg_rt_s=1e-6, gyro_bias_deg_s=0.0,
                        compass_sigma_deg=1e-4, compass_bias_sigma_deg=1e-4, depth_sigma_m=0.0)
    scenario = dataclasses.replace(load_scenario("quick"), sensors=tiny, initial_position_sigma_m=1e-3,
                                   initial_heading_sigma_deg=1e-3)
    return make_plan(scenario, seed=0, use_beacons=False)


def distance_to_route(plan: Plan, xy: FloatArray) -> FloatArray:
    """Distance of points (..., 2) to the route's polyline."""
    a = np.array([(w.x, w.y) for w in plan.auv_route[:-1]])
    b = np.array([(w.x, w.y) for w in plan.auv_route[1:]])
    ab = b - a
    p = xy[..., None, :]
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-12), 0.0, 1.0)
    return np.asarray(np.min(np.linalg.norm(p - (a + t[..., None] * ab), axis=-1), axis=-1))


def test_with_perfect_sensors_the_track_follows_the_plan_and_covers_what_was_planned() -> None:
    plan = perfect_plan()
    calls: list[tuple[int, int]] = []
    result = mc.simulate(plan, "ukf_only", 3, seed=1, progress=lambda done, total: calls.append((done, total)))
    row = mc.metrics_row(result, plan)
    assert (result.finish_step > 0).all()
    assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1] and len(calls) > 5
    for r, k in enumerate(result.finish_step):  # a run that is done stays where it stopped
        assert (result.truth[r, k:] == result.truth[r, k]).all()
        assert (result.estimate[r, k:] == result.estimate[r, k]).all()
        assert not result.sonar_on[r, k:].any()
    truth = result.truth[..., :2].astype(np.float64)
    assert np.abs(result.estimate[..., :2] - truth).max() < 0.05
    off = distance_to_route(plan, truth[:, ::2])
    # on the route but for the turns (a 25 m radius, tracked with a 25 m lookahead)
    assert np.median(off) < 0.05 and np.percentile(off, 75) < 0.5 and off.max() < 45.0
    # the nominal track's coverage, but for the lane ends: the sonar stops at the 10 m
    # acceptance radius and starts again in the turn onto the next lane
    assert row["planned_covered_once_fraction"] > 0.99
    assert row["covered_once_fraction"] > row["planned_covered_once_fraction"] - 0.05
    assert row["mean_coverage"] > 0.85 * row["planned_mean_coverage"]
    assert row["p_coverage"] == 1.0
    assert row["mission_time_mean_s"] == pytest.approx(plan.path_length_m / plan.auv_speed_mps, rel=0.03)


def test_the_same_seed_gives_the_same_result_and_another_seed_does_not() -> None:
    plan = quick_plan()
    a = mc.simulate(plan, "proposed", 4, seed=5, max_steps=400)
    b = mc.simulate(plan, "proposed", 4, seed=5, max_steps=400)
    c = mc.simulate(plan, "proposed", 4, seed=6, max_steps=400)
    assert len(a.fixes.run) > 0
    for name in ("truth", "estimate", "sonar_on", "finish_step", "counts"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name in ("step", "run", "beacon", "accepted", "progress_s"):
        assert np.array_equal(getattr(a.fixes, name), getattr(b.fixes, name)), name
    assert not np.array_equal(a.truth, c.truth)


def test_methods_share_their_sensor_noise_until_the_first_fix() -> None:
    """Common random numbers: with no fix yet, every method flies bit for bit the same missions."""
    plan = quick_plan()
    runs = {m: mc.simulate(plan, m, 8, seed=2, max_steps=600) for m in mc.METHODS}
    first = min(int(r.fixes.step.min()) for r in runs.values() if len(r.fixes.step))
    assert first > 50
    base = runs["ukf_only"]
    for result in runs.values():
        assert np.array_equal(result.truth[:, :first], base.truth[:, :first])
        assert np.array_equal(result.estimate[:, :first], base.estimate[:, :first])
    assert not np.array_equal(runs["proposed"].estimate, base.estimate)


def test_step_sensors_draw_the_same_noise_whatever_the_motion() -> None:
    config = SensorGrades(**dataclasses.asdict(load_scenario("paper").sensors))
    a, b = StepSensors(config, 5, 1.0, 3), StepSensors(config, 5, 1.0, 3)
    for k in range(3 * StepSensors.CHUNK // 2):
        theta = np.full(5, 0.01 * k)
        da, wa, ca = a.measure(k, np.full(5, 2.5), np.zeros(5), theta)
        db, wb, cb = b.measure(k, np.full(5, 2.5), np.full(5, 0.1), theta + 0.1)
        assert np.array_equal(da, db)
        assert np.allclose(wb - wa, 0.1, atol=1e-12)
        assert np.allclose(np.mod(cb - ca + np.pi, 2 * np.pi) - np.pi, 0.1, atol=1e-12)


def test_step_sensors_have_the_statistics_of_the_simulators_error_terms() -> None:
    config = SensorGrades(**dataclasses.asdict(load_scenario("paper").sensors))
    runs, steps = 2000, 400
    s = StepSensors(config, runs, 1.0, 0)
    omega = np.zeros((steps, runs))
    compass = np.zeros((steps, runs))
    for k in range(steps):
        _, omega[k], compass[k] = s.measure(k, np.full(runs, 2.5), np.zeros(runs), np.zeros(runs))
    heading_drift = np.sum(omega, axis=0)  # gyro: bias * t plus an angle random walk
    expected = np.hypot(np.radians(config.gyro_arw_deg_rt_s) * np.sqrt(steps),
                        np.radians(config.gyro_bias_deg_s) * steps)
    assert heading_drift.std() == pytest.approx(expected, rel=0.1)
    # compass: Gauss-Markov bias of the configured sigma plus white noise averaged over the step
    white = np.radians(config.compass_sigma_deg) / np.sqrt(config.imu_rate_hz)
    assert compass[-1].std() == pytest.approx(np.hypot(np.radians(config.compass_bias_sigma_deg), white), rel=0.1)


def test_the_proposed_methods_fixes_happen_at_the_planned_calibrations() -> None:
    plan = quick_plan()
    result = mc.simulate(plan, "proposed", 16, seed=0)
    row = mc.metrics_row(result, plan)
    assert row["calibration_success"] >= 0.9
    window = mc.calibration_window_s(plan)
    for j, beacon in enumerate(plan.beacons):
        mine = (result.fixes.beacon == j) & result.fixes.accepted
        # no fix before the beacon is on the seabed, all within range of the true position
        assert result.fixes.step[mine].min() * result.step_s >= beacon.usv_arrival_s - plan.auv_start_delay_s
        truth = result.truth[result.fixes.run[mine], result.fixes.step[mine], :2].astype(np.float64)
        slant = np.hypot(np.hypot(truth[:, 0] - beacon.x, truth[:, 1] - beacon.y), beacon.depth - plan.auv_depth_m)
        assert slant.max() <= plan.d_max_m + 1e-3
        # the planned fix happens (the beacon may be heard earlier too, from a neighbouring lane)
        nearest = [np.abs(result.fixes.progress_s[mine & (result.fixes.run == r)] - beacon.planned_time_s).min()
                   for r in range(result.runs) if (mine & (result.fixes.run == r)).any()]
        assert np.median(nearest) <= window


def test_the_rmse_counts_each_run_until_its_own_end() -> None:
    """Runs finish at different poses and wait frozen for the slowest: eq. 11 and its curve count each
    run's poses up to its own finish, the end-point error that run's last pose."""
    plan = quick_plan()
    result = mc.simulate(plan, "ukf_only", 16, seed=0)
    assert (result.finish_step >= 0).all() and np.ptp(result.finish_step) > 0  # some wait for others
    row = mc.metrics_row(result, plan)
    est, tru = result.estimate[..., :2].astype(np.float64), result.truth[..., :2].astype(np.float64)
    error = np.hypot(*(est - tru).transpose(2, 0, 1))
    own = [error[r, :result.finish_step[r] + 1] for r in range(result.runs)]
    assert row["rmse_m"] == pytest.approx(math.sqrt(sum((e**2).sum() for e in own) / sum(e.size for e in own)))
    assert row["rmse_m"] != pytest.approx(math.sqrt(np.mean(error**2)), rel=1e-6)
    flying = [np.sqrt(np.mean([e[k] ** 2 for e in own if k < e.size])) for k in range(0, result.poses, 10)]
    assert row["curves"]["rmse_m"] == pytest.approx(flying)
    assert row["endpoint_error_p50_m"] == pytest.approx(np.median(error[:, -1]))


def test_ukf_only_hears_no_beacon() -> None:
    plan = quick_plan()
    result = mc.simulate(plan, "ukf_only", 4, seed=0, max_steps=800)
    assert result.beacons.count == 0 and len(result.fixes.run) == 0
    assert not result.fix_mask().any()
    assert mc.metrics_row(result, plan)["calibration_success"] is None


def test_random_beacons_lie_on_the_nominal_track_and_are_as_many_as_planned() -> None:
    plan = quick_plan()
    beacons = mc.mission_beacons(plan, "random_beacons", 0, 1.0)
    assert beacons.count == len(plan.beacons)
    assert (beacons.deployed_s == 0.0).all()
    assert distance_to_route(plan, beacons.xy).max() < 1e-6
    other = mc.mission_beacons(plan, "random_beacons", 1, 1.0)
    assert not np.array_equal(beacons.xy, other.xy)


def test_the_proposed_plan_navigates_better_than_the_ukf_alone() -> None:
    plan = quick_plan()
    rows = {method: mc.metrics_row(mc.simulate(plan, method, 64, seed=0), plan)
            for method in ("ukf_only", "proposed")}
    assert rows["proposed"]["rmse_m"] < 0.5 * rows["ukf_only"]["rmse_m"]
    assert rows["proposed"]["endpoint_error_p95_m"] < rows["ukf_only"]["endpoint_error_p95_m"]
    for row in rows.values():
        assert len(row["curves"]["endpoint_errors_m"]) == 64
        assert row["completed_share"] == 1.0


def test_the_batched_engine_equals_a_filterpy_loop_on_the_same_measurements() -> None:
    """Checked against filterpy on the same inputs: closed loop, fixes included (gating, progressive, inflation)."""
    plan = quick_plan()
    batched, reference = Logged(), Logged()
    a = mc.simulate(plan, "proposed", 3, seed=4, max_steps=400, filter_factory=batched.wrap(BatchedNavFilter))
    b = mc.simulate(plan, "proposed", 3, seed=4, max_steps=400, filter_factory=reference.wrap(mc.FilterpyRuns))
    assert len(a.fixes.run) > 30 and np.array_equal(a.fixes.run, b.fixes.run)
    assert len(batched.states) == len(reference.states) == 400
    diff = np.array(batched.states) - np.array(reference.states)
    diff[..., 2] = np.mod(diff[..., 2] + np.pi, 2 * np.pi) - np.pi
    assert np.abs(diff).max() < 1e-6
    assert np.array_equal(a.truth, b.truth)


def test_importing_the_engine_does_not_load_numba() -> None:
    """A sweep's client reads its spec against the engine's METHODS without running a Monte Carlo: the
    engine and its filter import the kernels (numba, 0.4 s) only where they run them, not at the top."""
    for module in (mc, batched):
        tree = ast.parse(Path(module.__file__ or "").read_text())
        names = [alias.name for node in tree.body if isinstance(node, ast.Import) for alias in node.names]
        names += [f"{node.module}.{alias.name}" for node in tree.body if isinstance(node, ast.ImportFrom)
                  for alias in node.names]
        assert not [n for n in names if n.startswith("numba") or "batched_kernels" in n], (module.__name__, names)
