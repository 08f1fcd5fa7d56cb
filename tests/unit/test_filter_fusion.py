"""The UKF wrapper (gateway.nav.filter) and the sensor fusion around it (gateway.nav.fusion)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from gateway.nav import models
from gateway.nav.filter import FilterParams, NavFilter, NavState
from gateway.nav.fusion import DVL_STALE_S, HISTORY_S, Beacon, Fusion
from protocols.acoustic import UsblPing
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate, SensorFrame
from protocols.geodesy import LocalFrame

PARAMS = FilterParams()
FRAME = LocalFrame(43.2, 5.3)
AUV_DEPTH = 30.0
BEACON_DEPTH = 60.0
DZ = BEACON_DEPTH - AUV_DEPTH


def _p(sigma_xy: float, sigma_theta_deg: float = 1.0, sigma_bias_deg: float = 1.5) -> np.ndarray:
    return np.diag([sigma_xy**2, sigma_xy**2, math.radians(sigma_theta_deg) ** 2,
                    math.radians(sigma_bias_deg) ** 2, FilterParams().sigma_scale**2])


def _usbl_from(truth_xy: tuple[float, float], theta: float, beacon_xy: tuple[float, float],
               dz: float = DZ) -> tuple[float, float]:
    """Noise-free [slant, azimuth] that an AUV at ``truth_xy`` heading ``theta`` would measure."""
    z = models.usbl_h(np.array([truth_xy[0], truth_xy[1], theta, 0.0, 0.0]), np.asarray(beacon_xy), dz)
    return float(z[0]), float(z[1])


def _assert_spd(p: np.ndarray) -> None:
    assert np.array_equal(p, p.T)
    assert np.all(np.isfinite(p))
    assert np.linalg.eigvalsh(p)[0] > 0.0


# --------------------------------------------------------------------------
# NavFilter


def test_predict_without_noise_follows_the_motion_model() -> None:
    quiet = FilterParams(sigma_d=0.0, sigma_omega=0.0, sigma_compass_bias=1e-9)
    x0 = np.array([10.0, -20.0, 0.4, 0.01, 0.0])
    p0 = np.diag([1e-8, 1e-8, 1e-10, 1e-10, 1e-12])
    f = NavFilter(x0, p0, quiet, time=5.0)
    u = np.array([2.0, 0.3])
    f.predict(u, 6.0)
    expected = models.motion(x0, u, quiet.decay(1.0))
    s = f.state()
    assert s.time == 6.0
    assert [s.x, s.y, s.theta, s.compass_bias, s.scale] == pytest.approx(expected, abs=1e-6)
    # and the covariance is carried by the motion Jacobian: P' = F P F^T
    jac, _ = models.motion_jacobians(x0, u, quiet.decay(1.0))
    np.testing.assert_allclose(s.covariance, jac @ p0 @ jac.T, rtol=1e-4, atol=1e-16)


def test_predict_sequence_follows_the_motion_model() -> None:
    quiet = FilterParams(sigma_d=0.0, sigma_omega=0.0, sigma_compass_bias=1e-9)
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    f = NavFilter(x, np.diag([1e-8, 1e-8, 1e-10, 1e-10, 1e-12]), quiet)
    for k, u in enumerate([(1.0, math.pi / 2), (2.0, 0.0), (1.5, -math.pi / 4), (3.0, 3.0)]):
        f.predict(np.array(u), float(k + 1))
        x = models.motion(x, np.array(u), quiet.decay(1.0))
    s = f.state()
    assert [s.x, s.y, s.theta] == pytest.approx(x[:3], abs=1e-6)
    assert s.y > 1.0  # the first quarter turn went east


def test_predict_backwards_or_at_the_same_time_is_a_no_op() -> None:
    f = NavFilter(np.zeros(5), _p(1.0), PARAMS, time=10.0)
    before = f.snapshot()
    f.predict(np.array([5.0, 0.5]), 10.0)
    f.predict(np.array([5.0, 0.5]), 9.0)
    after = f.snapshot()
    assert after[0] == before[0]
    np.testing.assert_array_equal(after[1], before[1])
    np.testing.assert_array_equal(after[2], before[2])


def test_predict_grows_the_position_covariance_and_input_scale_inflates_it() -> None:
    u = np.array([2.0, 0.0])
    a = NavFilter(np.zeros(5), _p(1.0), PARAMS)
    b = NavFilter(np.zeros(5), _p(1.0), PARAMS)
    a.predict(u, 1.0)
    b.predict(u, 1.0, input_scale=5.0)
    p0 = _p(1.0)
    assert a.state().covariance[0, 0] > p0[0, 0]
    assert b.state().covariance[0, 0] > a.state().covariance[0, 0]


def test_compass_update_pulls_heading() -> None:
    f = NavFilter(np.zeros(5), _p(1.0, sigma_theta_deg=10.0), PARAMS)
    before = f.state()
    result = f.update_compass(0.1)
    after = f.state()
    assert result.accepted
    assert 0.05 < after.theta < 0.1  # most of the way: the compass is much better than the prior
    assert after.covariance[2, 2] < before.covariance[2, 2]
    assert result.innovation == pytest.approx([0.1])


def test_compass_update_across_the_wrap() -> None:
    f = NavFilter(np.array([0.0, 0.0, math.pi - 0.05, 0.0, 0.0]), _p(1.0, sigma_theta_deg=10.0), PARAMS)
    result = f.update_compass(-math.pi + 0.05)  # 0.1 rad clockwise of the estimate, across +-pi
    assert result.accepted
    assert result.innovation == pytest.approx([0.1], abs=1e-9)
    theta = f.state().theta
    # moved towards +-pi (through the wrap), not back towards 0
    assert abs(models.wrap_angle(theta - math.pi)) < 0.05
    assert -math.pi < theta <= math.pi


def test_compass_outlier_is_gated() -> None:
    f = NavFilter(np.zeros(5), _p(1.0), PARAMS)
    before = f.snapshot()
    result = f.update_compass(1.0)  # 57 degrees off with a 1.8 degree sigma
    assert not result.accepted
    assert result.mahalanobis2 > 100.0
    np.testing.assert_array_equal(f.snapshot()[1], before[1])
    np.testing.assert_array_equal(f.snapshot()[2], before[2])


BEACON_XY = (80.0, 60.0)  # off the array axes (azimuth ~0.64 rad from the bow)


def test_usbl_fix_50_m_off_is_rejected() -> None:
    f = NavFilter(np.zeros(5), _p(2.0), PARAMS)
    before = f.snapshot()
    slant, azimuth = _usbl_from((0.0, 50.0), 0.0, BEACON_XY)
    result = f.update_usbl(slant, azimuth, np.array(BEACON_XY), DZ)
    assert not result.accepted
    assert result.mahalanobis2 > 13.8  # beyond the 99.9 % chi-square(2) gate
    after = f.snapshot()
    np.testing.assert_array_equal(after[1], before[1])
    np.testing.assert_array_equal(after[2], before[2])


def test_consistent_usbl_fix_is_accepted_and_shrinks_the_position_covariance() -> None:
    f = NavFilter(np.zeros(5), _p(5.0), PARAMS)
    truth = (3.0, -2.0)
    before = f.state()
    slant, azimuth = _usbl_from(truth, 0.0, BEACON_XY)
    result = f.update_usbl(slant, azimuth, np.array(BEACON_XY), DZ)
    after = f.state()
    assert result.accepted
    assert np.trace(after.covariance[:2, :2]) < 0.5 * np.trace(before.covariance[:2, :2])
    assert after.horizontal_sigma < before.horizontal_sigma
    # and the estimate moved towards the truth
    assert math.dist((after.x, after.y), truth) < 0.5 * math.dist((before.x, before.y), truth)
    _assert_spd(after.covariance)


def test_covariance_stays_symmetric_positive_definite_over_1000_random_steps() -> None:
    rng = np.random.default_rng(1234)
    truth = np.array([0.0, 0.0, 0.0, math.radians(2.0), 0.0])
    f = NavFilter(np.zeros(5), _p(2.0, 5.0, 1.5), PARAMS)
    beacon = np.array([0.0, 0.0])
    accepted_fixes = 0
    for k in range(1, 1001):
        u_true = np.array([rng.uniform(0.0, 3.0), rng.normal(0.0, 0.05)])
        truth = models.motion(truth, u_true, PARAMS.bias_decay)
        u_meas = u_true + rng.normal(0.0, [PARAMS.sigma_d, PARAMS.sigma_omega])
        f.predict(u_meas, float(k))
        _assert_spd(f.state().covariance)
        heading = float(models.wrap_angle(truth[2] + truth[3] + rng.normal(0.0, PARAMS.sigma_compass)))
        f.update_compass(heading)
        _assert_spd(f.state().covariance)
        if k % 50 == 0:  # a beacon dropped near the AUV
            beacon = truth[:2] + rng.uniform(-60.0, 60.0, 2)
        if k % 50 < 30:
            slant, azimuth = _usbl_from((truth[0], truth[1]), truth[2], (beacon[0], beacon[1]))
            slant += rng.normal(0.0, 0.5)
            azimuth = float(models.wrap_angle(azimuth + rng.normal(0.0, 0.01)))
            accepted_fixes += f.update_usbl(slant, azimuth, beacon, DZ).accepted
            _assert_spd(f.state().covariance)
        assert -math.pi < f.state().theta <= math.pi
    assert accepted_fixes > 100  # the fixes were really fused, not all gated
    assert math.dist((f.state().x, f.state().y), truth[:2]) < 20.0


def test_snapshot_restore_round_trip() -> None:
    f = NavFilter(np.array([1.0, 2.0, 0.3, 0.0, 0.0]), _p(1.0), PARAMS)
    snap = f.snapshot()
    f.predict(np.array([2.0, 0.1]), 1.0)
    f.update_compass(0.5)
    f.restore(snap)
    again = f.snapshot()
    assert again[0] == snap[0]
    np.testing.assert_array_equal(again[1], snap[1])
    np.testing.assert_array_equal(again[2], snap[2])
    snap[1][0] = 99.0  # the snapshot is a copy
    assert f.state().x == 1.0


# --------------------------------------------------------------------------
# Fusion: synthetic frames for a straight run at 2 m/s, heading 0, from (0, 0)

SPEED = 2.0
TICKS_PER_S = 10  # IMU and compass at 10 Hz, DVL at 5 Hz, depth at 1 Hz


@dataclass
class Run:
    fusion: Fusion
    states: list[NavState] = field(default_factory=list)
    health: dict[float, str] = field(default_factory=dict)  # at each closed step
    tick: int = 0


def _new_run() -> Run:
    return Run(Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0))


def _feed(run: Run, until_s: float, no_lock: tuple[float, float] | None = None,
          deliveries: dict[int, list[tuple[UsblPing, Beacon]]] | None = None) -> None:
    """Feed frames for ticks ``run.tick .. until_s`` inclusive; pings after the tick's frames."""
    deliveries = deliveries or {}
    end = round(until_s * TICKS_PER_S)
    while run.tick <= end:
        k = run.tick
        t = k / TICKS_PER_S
        frames: list[SensorFrame] = [
            ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k),
            ImuAttitude(heading=0.0, roll=0.0, pitch=0.0, sample_count=k)]
        if k % 2 == 0:
            lock = no_lock is None or not (no_lock[0] <= t < no_lock[1])
            frames.append(DvlVelocity(vx=SPEED if lock else 0.0, vy=0.0, vz=0.0, bottom_lock=lock,
                                      velocity_valid=lock, sample_count=k // 2))
        if k % TICKS_PER_S == 0:
            frames.append(Depth(depth=AUV_DEPTH, sample_count=k // TICKS_PER_S))
        for frame in frames:
            for state in run.fusion.on_frame(frame, t):
                run.states.append(state)
                run.health[state.time] = run.fusion.health()  # as the step closes
        for ping, beacon in deliveries.get(k, []):
            run.fusion.on_usbl(ping, beacon)
        run.tick += 1


def _state_at(run: Run, t: float) -> NavState:
    (state,) = [s for s in run.states if s.time == pytest.approx(t)]
    return state


def _ping(rx_time: float, beacon_local: tuple[float, float], offset: tuple[float, float] = (0.0, 0.0),
          beacon_id: int = 1) -> tuple[UsblPing, Beacon]:
    """A noise-free ping heard at ``rx_time`` by the true AUV (at ``SPEED * t`` north), plus ``offset``."""
    lat, lon = FRAME.to_geo(*beacon_local)
    bx, by = FRAME.to_local(lat, lon)  # what the gateway does with the ping's surveyed position
    auv = (SPEED * rx_time + offset[0], offset[1])
    dx, dy = bx - auv[0], by - auv[1]
    slant = math.sqrt(dx * dx + dy * dy + DZ * DZ)
    azimuth = float(models.wrap_angle(math.atan2(dy, dx) - 0.0))  # heading 0: bearing from the bow
    ping = UsblPing(beacon_id=beacon_id, beacon_lat=lat, beacon_lon=lon, beacon_depth=BEACON_DEPTH,
                    tx_time=rx_time - slant / PARAMS.usbl.sound_speed, rx_time=rx_time,
                    azimuth=azimuth, elevation=math.asin(DZ / slant), quality=1.0)
    return ping, Beacon(beacon_id, bx, by, BEACON_DEPTH)


def test_straight_run_reaches_200_m_after_100_s() -> None:
    run = _new_run()
    _feed(run, 100.0)
    s = run.fusion.filter.state()
    assert s.time == pytest.approx(100.0)
    assert s.x == pytest.approx(200.0, abs=1.0)
    assert s.y == pytest.approx(0.0, abs=0.5)
    assert abs(s.theta) < math.radians(0.5)
    assert run.fusion.health() == "ok"
    assert run.fusion.counters["filter_steps"] == 100
    assert run.fusion.counters["dvl_frames"] == 501
    assert run.fusion.counters["compass_accepted"] == 100
    assert run.fusion.counters["compass_rejected"] == 0
    assert run.fusion.depth == AUV_DEPTH
    # one state per second, advancing ~2 m each
    times = [st.time for st in run.states]
    assert times == pytest.approx(list(range(1, 101)))
    steps = np.diff([st.x for st in run.states])
    assert np.all(np.abs(steps - SPEED) < 0.05)
    _assert_spd(s.covariance)


def test_dvl_without_bottom_lock_is_not_fused_as_zero_velocity() -> None:
    run = _new_run()
    _feed(run, 160.0, no_lock=(40.0, 100.0))
    xs = {st.time: st.x for st in run.states}
    # keeps moving through the dropout, at about the held 2 m/s
    assert xs[100.0] - xs[40.0] == pytest.approx(SPEED * 60.0, abs=2.0)
    for t in range(41, 101):
        assert xs[float(t)] - xs[float(t - 1)] == pytest.approx(SPEED, abs=0.05), t
    assert xs[160.0] == pytest.approx(SPEED * 160.0, abs=2.0)
    assert run.fusion.counters["dvl_no_lock"] == 300
    # health: ok before, degraded once the held velocity is older than DVL_STALE_S, ok after
    for t, health in run.health.items():
        if t < 40.0 + DVL_STALE_S:
            assert health == "ok", t
        elif 40.0 + DVL_STALE_S + 1.0 <= t <= 100.0:
            assert health == "degraded", t
        elif t >= 101.0:
            assert health == "ok", t
    assert run.fusion.health() == "ok"
    # dead reckoning on a held velocity is less certain: the along-track variance grows faster
    p = {st.time: st.covariance[0, 0] for st in run.states}
    rate_locked = (p[40.0] - p[1.0]) / 39.0
    rate_held = (p[100.0] - p[60.0]) / 40.0
    assert rate_held > 5.0 * rate_locked > 0.0


def test_late_usbl_fix_gives_the_same_state_as_an_on_time_one() -> None:
    ping = _ping(50.35, (120.0, 40.0))
    on_time, late = _new_run(), _new_run()
    _feed(on_time, 60.0, deliveries={504: [ping]})  # heard at 50.35, delivered at 50.4
    _feed(late, 60.0, deliveries={524: [ping]})  # delivered 2 s after its rx_time
    for run in (on_time, late):
        assert run.fusion.counters["fixes_accepted"] == 1
        assert run.fusion.counters["fixes_rejected"] == 0
        assert run.fusion.counters["fixes_stale"] == 0
    assert late.fusion.counters["fixes_replayed"] == 1
    a, b = on_time.fusion.filter.state(), late.fusion.filter.state()
    assert a.time == b.time == pytest.approx(60.0)
    assert [a.x, a.y, a.theta, a.compass_bias] == pytest.approx([b.x, b.y, b.theta, b.compass_bias], abs=1e-6)
    np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-6, rtol=0)
    # and the fix did something: compared with no fix at all
    none = _new_run()
    _feed(none, 60.0)
    c = none.fusion.filter.state()
    assert np.trace(c.covariance[:2, :2]) > 1.5 * np.trace(a.covariance[:2, :2])


def test_late_fix_result_is_the_current_state() -> None:
    ping = _ping(50.35, (120.0, 40.0))
    run = _new_run()
    _feed(run, 52.4)
    out = run.fusion.on_usbl(*ping)
    assert len(out) == 1
    assert out[0].time == pytest.approx(52.0)
    s = run.fusion.filter.state()
    assert (out[0].x, out[0].y) == (s.x, s.y)


def test_fix_50_m_off_is_rejected_and_counted() -> None:
    run = _new_run()
    before_run = _new_run()
    _feed(before_run, 55.0)
    _feed(run, 55.0, deliveries={504: [_ping(50.35, (120.0, 40.0), offset=(0.0, 50.0))]})
    assert run.fusion.counters["fixes_rejected"] == 1
    assert run.fusion.counters["fixes_accepted"] == 0
    a, b = run.fusion.filter.state(), before_run.fusion.filter.state()
    # not fused: only the split of the step's prediction at the fix time remains (sub-micrometre)
    assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=1e-5)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=0, atol=1e-5)


def test_fix_older_than_history_is_stale() -> None:
    run = _new_run()
    _feed(run, 100.0)
    before = run.fusion.filter.snapshot()
    assert run.fusion.on_usbl(*_ping(100.0 - HISTORY_S - 5.0, (120.0, 40.0))) == []
    assert run.fusion.counters["fixes_stale"] == 1
    assert run.fusion.counters["fixes_accepted"] == 0
    after = run.fusion.filter.snapshot()
    np.testing.assert_array_equal(after[1], before[1])
    np.testing.assert_array_equal(after[2], before[2])
    # within the history the same kind of fix is replayed, not stale
    rx = 100.0 - HISTORY_S + 5.35
    out = run.fusion.on_usbl(*_ping(rx, (SPEED * rx + 40.0, 30.0)))
    assert len(out) == 1
    assert run.fusion.counters["fixes_stale"] == 1
    assert run.fusion.counters["fixes_replayed"] == 1
    assert run.fusion.counters["fixes_accepted"] == 1


def test_future_fix_waits_for_its_step() -> None:
    run = _new_run()
    _feed(run, 10.0)
    assert run.fusion.on_usbl(*_ping(10.55, (40.0, 30.0))) == []
    assert run.fusion.counters["fixes_accepted"] == 0
    _feed(run, 11.0)
    assert run.fusion.counters["fixes_accepted"] == 1
    assert run.fusion.counters["fixes_replayed"] == 0
