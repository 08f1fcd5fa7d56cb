"""Fusion never locks itself out, and says when its covariance cannot be trusted.

A small simulator inside the test drives a turning vehicle (a lawnmower:
straight lanes and 180 deg turns at 0.1 rad/s) and its sensors with the error
terms the filter models (gyro angle random walk and bias, compass white noise
and Gauss-Markov bias, DVL noise and scale factor, eq. 9's USBL noise), as
frames with sample counts at their sensors' rates. Faults are the issue's:
a filter started 60 deg off, a compass spike, the CAN sender stopped for 60 s
(mid-lane and at a turn), the truth 150 m from the estimate with a beacon in
range, and wild fixes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from gateway.nav import models
from gateway.nav.filter import FilterParams, NavState
from gateway.nav.fusion import Beacon, Degraded, Fusion
from protocols.acoustic import UsblPing
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate, SensorFrame
from protocols.geodesy import LocalFrame

SPEED = 2.0
TURN_RATE = 0.1  # rad/s: half the filter's max_yaw_rate_rad_s, as a real turn would be
IMU_HZ, DVL_HZ = 10, 5
AUV_DEPTH, BEACON_DEPTH = 30.0, 60.0
D_MAX = 120.0  # slant range within which the USBL hears a beacon
GEO = LocalFrame(43.2, 5.3)
# The sensors' error terms (a small AUV's, as in the quick scenario) and the filter tuned to them
# the way the scenario tunes it (noise per 1 s step; 10 compass readings averaged per step).
ARW = math.radians(0.05)  # rad/sqrt(s)
GYRO_BIAS = math.radians(0.0005)  # rad/s
COMPASS_SIGMA, COMPASS_BIAS_SIGMA, COMPASS_TAU = math.radians(1.0), math.radians(1.5), 1800.0
DVL_SIGMA, DVL_SCALE_SIGMA = 0.02, 0.001
PARAMS = FilterParams(
    sigma_d=DVL_SIGMA / math.sqrt(DVL_HZ), sigma_omega=ARW, sigma_compass=COMPASS_SIGMA / math.sqrt(IMU_HZ),
    sigma_compass_bias=COMPASS_BIAS_SIGMA, compass_bias_tau_s=COMPASS_TAU,
    sigma_scale=math.hypot(DVL_SCALE_SIGMA, COMPASS_BIAS_SIGMA**2))


def lawnmower(lane_s: float) -> Callable[[float], float]:
    """Yaw rate of lanes ``lane_s`` long joined by 180 deg turns, right then left."""
    turn_s = math.pi / TURN_RATE
    period = lane_s + turn_s

    def rate(t: float) -> float:
        k, into = divmod(t, period)
        return 0.0 if into < lane_s else (TURN_RATE if k % 2 == 0 else -TURN_RATE)

    return rate


@dataclass
class Truth:
    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)

    def at(self, t: float) -> tuple[float, float, float]:
        i = round(t * IMU_HZ)
        return self.x[i], self.y[i], self.theta[i]


@dataclass
class Scenario:
    """What happens on the mission: the vehicle, the faults, the beacons."""

    duration: float
    yaw_rate: Callable[[float], float]
    theta0: float = 0.0
    silent: tuple[float, float] | None = None  # no frames at all (the CAN sender stopped)
    no_lock: tuple[float, float] | None = None  # the DVL without bottom lock (zeros, flags off)
    speed: Callable[[float], float] = lambda t: SPEED
    compass_spike: tuple[float, float, float] | None = None  # (from, to, offset rad)
    jump: tuple[float, float, float] | None = None  # at t the truth moves by (dx, dy)
    beacons: tuple[Beacon, ...] = ()
    # extra [slant m, azimuth rad] on the fix heard at a whole second
    wild: dict[int, tuple[float, float]] = field(default_factory=dict)
    seed: int = 1


@dataclass
class Run:
    fusion: Fusion
    truth: Truth
    states: list[NavState] = field(default_factory=list)
    reasons: dict[float, list[str]] = field(default_factory=dict)  # after the call that closed each step

    def heading_error(self, s: NavState) -> float:
        return float(models.wrap_angle(s.theta - self.truth.at(s.time)[2]))

    def position_error(self, s: NavState) -> float:
        x, y, _ = self.truth.at(s.time)
        return math.hypot(s.x - x, s.y - y)

    def degraded(self, s: NavState) -> bool:
        return bool(self.reasons[s.time])


def _ping(beacon: Beacon, t: float, x: float, y: float, theta: float, rng: np.random.Generator,
          wild: tuple[float, float]) -> UsblPing | None:
    dx, dy, dz = beacon.x - x, beacon.y - y, BEACON_DEPTH - AUV_DEPTH
    slant = math.sqrt(dx * dx + dy * dy + dz * dz)
    if slant > D_MAX:
        return None
    azimuth = float(models.wrap_angle(math.atan2(dy, dx) - theta))
    noise = rng.multivariate_normal(np.zeros(2), models.usbl_noise(np.asarray(slant), np.asarray(azimuth),
                                                                    dz, PARAMS.usbl))
    slant += float(noise[0]) + wild[0]
    azimuth = float(models.wrap_angle(azimuth + float(noise[1]) + wild[1]))
    lat, lon = GEO.to_geo(beacon.x, beacon.y)
    return UsblPing(beacon_id=beacon.beacon_id, beacon_lat=lat, beacon_lon=lon, beacon_depth=BEACON_DEPTH,
                    tx_time=t - slant / PARAMS.usbl.sound_speed, rx_time=t, azimuth=azimuth,
                    elevation=math.asin(min(dz / slant, 1.0)), quality=1.0)


def simulate(sc: Scenario, fusion: Fusion | None = None, x0: tuple[float, float, float] | None = None,
             sigma_theta0: float = math.radians(1.0)) -> Run:
    """Drive the truth at the IMU rate (exact for a piecewise constant yaw rate) and feed its frames.

    ``x0`` is the filter's start (the truth's by default); the truth starts at
    (0, 0, ``sc.theta0``).
    """
    rng = np.random.default_rng(sc.seed)
    start = x0 if x0 is not None else (0.0, 0.0, sc.theta0)
    f = fusion or Fusion(*start, PARAMS, t0=0.0, sigma_xy0=1.0, sigma_theta0=sigma_theta0)
    truth = Truth()
    run = Run(f, truth)
    gyro_bias = GYRO_BIAS * rng.standard_normal()
    dvl_scale = 1.0 + DVL_SCALE_SIGMA * rng.standard_normal()
    bias = COMPASS_BIAS_SIGMA * rng.standard_normal()
    phi = math.exp(-1.0 / (IMU_HZ * COMPASS_TAU))
    x, y, theta = 0.0, 0.0, sc.theta0
    dt = 1.0 / IMU_HZ
    n = round(sc.duration * IMU_HZ)
    for k in range(n + 1):
        t = k * dt
        truth.t.append(t)
        truth.x.append(x)
        truth.y.append(y)
        truth.theta.append(theta)
        rate, speed = sc.yaw_rate(t), sc.speed(t)
        if sc.silent is None or not sc.silent[0] <= t < sc.silent[1]:
            spike = sc.compass_spike[2] if sc.compass_spike and sc.compass_spike[0] <= t < sc.compass_spike[1] \
                else 0.0
            frames: list[SensorFrame] = [
                ImuRate(yaw_rate=rate + gyro_bias + ARW * math.sqrt(IMU_HZ) * rng.standard_normal(),
                        pitch_rate=0.0, roll_rate=0.0, sample_count=k),
                ImuAttitude(heading=float(models.wrap_angle(theta + bias + spike
                                                            + COMPASS_SIGMA * rng.standard_normal())),
                            roll=0.0, pitch=0.0, sample_count=k)]
            if k % (IMU_HZ // DVL_HZ) == 0:
                lock = sc.no_lock is None or not sc.no_lock[0] <= t < sc.no_lock[1]
                vx = speed * dvl_scale + DVL_SIGMA * rng.standard_normal() if lock else 0.0
                frames.append(DvlVelocity(vx=vx, vy=0.0, vz=0.0, bottom_lock=lock, velocity_valid=lock,
                                          sample_count=k // 2))
            if k % IMU_HZ == 0:
                frames.append(Depth(depth=AUV_DEPTH, sample_count=k // IMU_HZ))
            for frame in frames:
                closed = f.on_frame(frame, t)
                run.states.extend(closed)
                for s in closed:
                    run.reasons[s.time] = f.degraded_reasons()
            if k % IMU_HZ == 0:
                wild = sc.wild.get(round(t), (0.0, 0.0))
                for beacon in sc.beacons:
                    ping = _ping(beacon, t, x, y, theta, rng, wild)
                    if ping is not None:
                        f.on_usbl(ping, beacon)
        # the truth moves on: turn and run at the sample rate (the gyro's rate held over the sample)
        theta = float(models.wrap_angle(theta + rate * dt))
        x += speed * dt * math.cos(theta)
        y += speed * dt * math.sin(theta)
        if sc.jump is not None and sc.jump[0] <= t < sc.jump[0] + dt:
            x, y = x + sc.jump[1], y + sc.jump[2]
        bias = phi * bias + COMPASS_BIAS_SIGMA * math.sqrt(1.0 - phi * phi) * rng.standard_normal()
    return run


def first_time(run: Run, condition: Callable[[NavState], bool], after: float = 0.0) -> float:
    return next(s.time for s in run.states if s.time >= after and condition(s))


def assert_degraded_until_converged(run: Run, start: float, reason: str, within: float) -> float:
    """Degraded from ``start`` until the falling edge, within ``within`` s, then ok, the heading
    within 5 deg and the truth within 3 sigma; returns the time of the falling edge."""
    edge = first_time(run, lambda s: not run.degraded(s), after=start)
    assert edge - start <= within, (start, edge)
    during = [s for s in run.states if start <= s.time < edge]
    assert during and all(run.degraded(s) for s in during)
    assert any(reason in run.reasons[s.time] for s in during), reason
    for s in run.states:
        if s.time >= edge:
            sigma = math.sqrt(s.covariance[2, 2])
            assert abs(math.degrees(run.heading_error(s))) < 5.0, s.time
            assert abs(run.heading_error(s)) < 3.0 * sigma, (s.time, run.heading_error(s), sigma)
            assert not run.degraded(s), (s.time, run.reasons[s.time])
    return edge


def three_sigma_or_degraded(run: Run) -> float:
    """Fraction of steps where the truth lies within the reported 3 sigma, or health says degraded."""
    honest = 0
    for s in run.states:
        inside = (abs(run.heading_error(s)) <= 3.0 * math.sqrt(s.covariance[2, 2])
                  and run.position_error(s) <= 3.0 * s.horizontal_sigma)
        honest += inside or run.degraded(s)
    return honest / len(run.states)


# --------------------------------------------------------------------------
# heading


def test_started_60_deg_off_it_resets_once_and_converges() -> None:
    sc = Scenario(300.0, lawnmower(8.0))  # the lockout spans the start of a turn (8 s to 39 s)
    run = simulate(sc, x0=(0.0, 0.0, math.radians(60.0)))
    f = run.fusion
    assert f.counters["heading_resets"] == 1
    assert f.counters["compass_rejected"] >= PARAMS.heading_reset_after
    # degraded from the first step (the compass disagrees from the start) until converged
    assert run.degraded(run.states[0])
    assert Degraded.COMPASS_REJECTED in run.reasons[run.states[0].time]
    edge = assert_degraded_until_converged(run, run.states[0].time, Degraded.HEADING_RESET, within=120.0)
    good = first_time(run, lambda s: abs(math.degrees(run.heading_error(s))) < 5.0)
    assert good <= 120.0
    worst_after = max(abs(math.degrees(run.heading_error(s))) for s in run.states if s.time >= edge)
    final = f.filter.state()
    print(f"\n60 deg off: {f.counters['compass_rejected']} compass rejected, reset count "
          f"{f.counters['heading_resets']}, heading within 5 deg at t={good:.0f} s, ok again at t={edge:.0f} s, "
          f"worst heading error after {worst_after:.2f} deg, final position error {run.position_error(final):.1f} m")
    # the run's steps were replayed on the reset heading: no 60 deg error left in the position
    assert run.position_error(final) < 10.0


def test_compass_spike_is_rejected_without_a_reset() -> None:
    sc = Scenario(200.0, lawnmower(40.0), compass_spike=(50.0, 55.0, math.radians(40.0)))
    run = simulate(sc)
    f = run.fusion
    assert f.counters["heading_resets"] == 0
    assert f.counters["compass_rejected"] >= 4
    spiked = [s for s in run.states if 51.0 <= s.time <= 55.0]
    assert all(Degraded.COMPASS_REJECTED in run.reasons[s.time] for s in spiked)
    after = [s for s in run.states if s.time >= 58.0]
    assert all(not run.degraded(s) for s in after)
    worst = max(abs(math.degrees(run.heading_error(s))) for s in run.states)
    print(f"\ncompass spike: {f.counters['compass_rejected']} rejected, no reset, worst heading error {worst:.2f} deg")
    assert worst < 3.0


@pytest.mark.parametrize(("where", "silent"), [("mid-lane", (40.0, 100.0)), ("at a turn", (150.0, 210.0))])
def test_imu_gap_of_60_s_is_bounded_then_reacquired(where: str, silent: tuple[float, float]) -> None:
    sc = Scenario(silent[1] + 150.0, lawnmower(150.0), silent=silent)
    run = simulate(sc)
    f = run.fusion
    assert f.counters["imu_gaps"] == 1
    # silent bus: a caller asking on mission time sees it within a second, before any frame comes
    probe = simulate(Scenario(silent[0] - 0.1, lawnmower(150.0)))
    assert Degraded.IMU_GAP not in probe.fusion.degraded_reasons(now=silent[0])
    assert Degraded.IMU_GAP in probe.fusion.degraded_reasons(now=silent[0] + 0.9)
    start = silent[0] + 1.0
    edge = assert_degraded_until_converged(run, start, Degraded.IMU_GAP, within=silent[1] - silent[0] + 120.0)
    good = first_time(run, lambda s: abs(math.degrees(run.heading_error(s))) < 5.0, after=silent[1])
    # aligned on the first compass reading after the gap: within seconds, not after a lockout
    assert good - silent[1] <= 5.0
    honest = three_sigma_or_degraded(run)
    end = next(s for s in run.states if s.time >= silent[1])
    print(f"\nIMU gap {where}: heading within 5 deg {good - silent[1]:.0f} s after the gap, ok again "
          f"{edge - silent[1]:.0f} s after, position error at the gap's end {run.position_error(end):.0f} m "
          f"(sigma {end.horizontal_sigma:.0f} m), "
          f"{f.counters['heading_resets']} heading reset(s), 3 sigma or degraded at {100 * honest:.1f} % of steps")
    assert honest >= 0.99


# --------------------------------------------------------------------------
# position

BEACON = Beacon(7, 120.0, 180.0, BEACON_DEPTH)  # 30 m abeam of the lane the truth jumps onto


def test_consistent_rejected_fixes_after_a_jump_reset_the_position_once() -> None:
    jump_at = 20.0
    sc = Scenario(240.0, lawnmower(150.0), jump=(jump_at, 0.0, 150.0), beacons=(BEACON,))
    run = simulate(sc)
    f = run.fusion
    assert f.counters["position_resets"] == 1
    assert f.counters["heading_resets"] == 0
    assert f.counters["fixes_rejected"] >= PARAMS.position_reset_after
    before = [s for s in run.states if jump_at + 2.0 <= s.time < jump_at + PARAMS.position_reset_min_span_s]
    assert all(run.position_error(s) > 100.0 for s in before)
    # the estimate says so once two fixes agree with each other against it
    second = first_time(run, lambda s: Degraded.FIXES_REJECTED in run.reasons[s.time], after=jump_at)
    assert second <= jump_at + 3.0
    edge = first_time(run, lambda s: not run.degraded(s), after=second)
    assert all(run.degraded(s) for s in run.states if second <= s.time < edge)
    assert any(Degraded.POSITION_RESET in run.reasons[s.time] for s in run.states if second <= s.time < edge)
    # the reset waits for rejections spanning the default 20 s (position_reset_min_span_s), and no longer:
    # one fix a second are rejected from the jump on
    reset = first_time(run, lambda s: Degraded.POSITION_RESET in run.reasons[s.time], after=jump_at)
    assert jump_at + 20.0 <= reset <= jump_at + 25.0
    after = [s for s in run.states if s.time >= edge]
    assert after and all(run.position_error(s) < 10.0 and not run.degraded(s) for s in after)
    assert all(run.position_error(s) <= 3.0 * s.horizontal_sigma for s in after)
    print(f"\njump of 150 m: {f.counters['fixes_rejected']} fixes rejected, {f.counters['position_resets']} position "
          f"reset, degraded from t={second:.0f} s to t={edge:.0f} s, error then "
          f"{run.position_error(after[0]):.1f} m, at the end {run.position_error(after[-1]):.1f} m")


def test_wild_fixes_and_a_short_consistent_burst_do_not_reset_the_position() -> None:
    # early in the pass (from t = 4 s), where the gate still bites: the k-th fix of a pass is
    # weighted down by k (k + 1) / 2, so by the 30th a 60 m error is within three sigma
    wild = {7: (60.0, 0.0), 9: (0.0, 0.6), 11: (-60.0, 0.0), 13: (0.0, -0.5)}
    wild |= {t: (120.0, 0.0) for t in range(16, 21)}  # five fixes that agree with each other, 120 m long
    sc = Scenario(150.0, lawnmower(150.0), jump=(0.0, 0.0, 150.0), beacons=(BEACON,), wild=wild)
    # the filter starts where the truth is after its jump at t = 0: no error but the wild fixes'
    run = simulate(sc, x0=(0.0, 150.0, 0.0))
    f = run.fusion
    assert f.counters["position_resets"] == 0
    assert f.counters["fixes_rejected"] >= len(wild)
    assert f.counters["fixes_accepted"] >= 80
    burst = [s for s in run.states if 18.0 <= s.time <= 20.0]
    assert all(Degraded.FIXES_REJECTED in run.reasons[s.time] for s in burst)
    worst = max(run.position_error(s) for s in run.states)
    assert worst < 10.0
    assert not run.degraded(run.states[-1])
    print(f"\nwild fixes: {f.counters['fixes_rejected']} rejected, {f.counters['fixes_accepted']} accepted, no reset, "
          f"worst position error {worst:.1f} m")


# --------------------------------------------------------------------------
# the reset's own arithmetic, DVL gaps, late frames, NIS, parameters


def _straight_frames(f: Fusion, t_from: float, t_to: float, compass: float | None) -> None:
    """Noise-free frames of a vehicle heading north at SPEED, the compass reading ``compass`` (or silent)."""
    for k in range(round(t_from * IMU_HZ), round(t_to * IMU_HZ) + 1):
        t = k / IMU_HZ
        f.on_frame(ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k), t)
        if compass is not None:
            f.on_frame(ImuAttitude(heading=compass, roll=0.0, pitch=0.0, sample_count=k), t)
        if k % 2 == 0:
            f.on_frame(DvlVelocity(vx=SPEED, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                   sample_count=k // 2), t)


def _with_known_bias(f: Fusion, bias: float) -> Fusion:
    """A filter that has learnt the compass's bias (USBL azimuths make it observable)."""
    t, x, p = f.filter.snapshot()
    x[models.BIAS] = bias
    p[models.BIAS, models.BIAS] = math.radians(0.3) ** 2
    f.filter.restore((t, x, p))
    return f


def test_a_reset_heading_is_the_reading_less_the_bias_with_a_wide_uncorrelated_variance() -> None:
    # a prior wider than a reset's: the first compass reading aligns the heading; no reading after it,
    # so nothing but the reset itself sets the heading
    bias = math.radians(4.0)
    f = _with_known_bias(Fusion(0.0, 0.0, math.radians(60.0), PARAMS, t0=0.0, sigma_theta0=math.radians(90.0)),
                         bias)
    _straight_frames(f, 0.0, 1.0, compass=math.radians(-20.0) + bias)  # truth: heading -20 deg
    assert f.counters["heading_resets"] == 1
    s = f.filter.state()
    assert math.degrees(s.theta) == pytest.approx(-20.0, abs=0.01)
    assert math.sqrt(s.covariance[2, 2]) == pytest.approx(PARAMS.heading_reset_sigma_rad)
    assert np.all(s.covariance[2, [0, 1, 3, 4]] == 0.0) and np.all(s.covariance[[0, 1, 3, 4], 2] == 0.0)
    _straight_frames(f, 1.1, 5.0, compass=None)
    assert math.degrees(f.filter.state().theta) == pytest.approx(-20.0, abs=0.01)
    assert Degraded.HEADING_RESET in f.degraded_reasons()


def test_heading_reset_takes_the_estimated_compass_bias_off_the_reading() -> None:
    bias = math.radians(4.0)
    f = _with_known_bias(Fusion(0.0, 0.0, math.radians(60.0), PARAMS, t0=0.0), bias)  # then lost its heading
    _straight_frames(f, 0.0, PARAMS.heading_reset_after + 0.5, compass=bias)  # truth: heading 0
    assert f.counters["heading_resets"] == 1
    s = f.filter.state()
    # heading = reading - bias (the replay since fused the compass, on that heading)
    assert abs(math.degrees(s.theta)) < 0.5, math.degrees(s.theta)
    assert math.degrees(s.compass_bias) == pytest.approx(4.0, abs=0.5)
    # and the run was replayed on it: the position ran north from the first compass reading on,
    # only the step before it (t = 0 to 1 s) ran 60 deg east of north; the step after the reset,
    # on a heading sigma of 30 deg, the unscented transform shortens by 1 - E[cos] (0.27 m)
    assert s.y == pytest.approx(SPEED * math.sin(math.radians(60.0)), abs=0.1)
    assert s.x == pytest.approx(SPEED * (math.cos(math.radians(60.0)) + 14.0), abs=0.35)


def test_held_dvl_velocity_grows_an_along_track_error_that_bounds_a_speed_change() -> None:
    # the DVL loses lock for 60 s on a lane while the vehicle slows by 0.15 m/s (1.5 sigma of the model)
    sc = Scenario(160.0, lawnmower(300.0), no_lock=(40.0, 100.0),
                  speed=lambda t: SPEED - 0.15 if 40.0 <= t < 100.0 else SPEED)
    run = simulate(sc)
    f = run.fusion
    assert f.counters["dvl_gaps"] == 1
    assert f.counters["dvl_no_lock"] == 300
    by_time = {s.time: s for s in run.states}
    for t in range(44, 101):
        assert Degraded.DVL_STALE in run.reasons[float(t)], t
    assert not run.degraded(by_time[101.0])
    end = by_time[100.0]
    along = run.position_error(end)  # the estimate ran on at 2 m/s: about 9 m ahead
    sigma_along = math.sqrt(end.covariance[0, 0])
    held = 100.0 - 40.0 - PARAMS.dvl_gap_s
    # the along-track variance grew as (sigma_v T)^2, a constant speed error, not as T
    grown = end.covariance[0, 0] - by_time[40.0].covariance[0, 0]
    assert grown == pytest.approx((PARAMS.held_speed_sigma_mps * held) ** 2, rel=0.1)
    print(f"\nDVL held 60 s through a 0.15 m/s slow-down: error {along:.1f} m, along-track sigma {sigma_along:.1f} m")
    assert 7.0 < along < 3.0 * sigma_along
    assert three_sigma_or_degraded(run) >= 0.99


def test_a_frame_older_than_the_last_step_is_counted_not_integrated() -> None:
    f = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0)
    _straight_frames(f, 0.0, 10.0, compass=0.0)
    before = f.filter.snapshot()
    assert f.on_frame(ImuRate(yaw_rate=0.5, pitch_rate=0.0, roll_rate=0.0, sample_count=3), 9.5) == []
    assert f.on_frame(DvlVelocity(vx=40.0, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                  sample_count=3), 0.3) == []
    assert f.counters["late_frames"] == 2
    _straight_frames(f, 10.1, 12.0, compass=0.0)
    s = f.filter.state()
    assert s.x == pytest.approx(before[1][0] + 2.0 * SPEED, abs=0.05)
    assert abs(s.theta) < math.radians(0.1)


def test_nis_above_its_band_is_degraded() -> None:
    # the same sensors, a filter that believes its compass 3 times better than it is
    overconfident = FilterParams(**{**{k: getattr(PARAMS, k) for k in PARAMS.__dataclass_fields__},
                                    "sigma_compass": PARAMS.sigma_compass / 3.0})
    sc = Scenario(200.0, lawnmower(40.0), seed=3)
    tuned = simulate(sc)
    bad = simulate(sc, fusion=Fusion(0.0, 0.0, 0.0, overconfident, t0=0.0))
    share = sum(Degraded.NIS_HIGH in r for r in bad.reasons.values()) / len(bad.reasons)
    print(f"\nNIS: a compass believed 3x better flags nis_high at {100 * share:.0f} % of steps, the tuned filter at "
          f"{100 * sum(Degraded.NIS_HIGH in r for r in tuned.reasons.values()) / len(tuned.reasons):.0f} %")
    assert share > 0.8
    assert not any(Degraded.NIS_HIGH in r for r in tuned.reasons.values())


def test_recovery_parameters_are_read_with_limits() -> None:
    from protocols.settings import SettingsError

    params = FilterParams.from_dict({"heading_reset_after": 20, "max_yaw_rate_rad_s": 0.3})
    assert (params.heading_reset_after, params.max_yaw_rate_rad_s) == (20, 0.3)
    for field_name, value in (("heading_reset_after", 0), ("heading_reset_after", 2.5), ("imu_gap_s", 0.0),
                              ("position_reset_after", 1), ("held_speed_sigma_mps", -0.1)):
        with pytest.raises(SettingsError, match=field_name):
            FilterParams.from_dict({field_name: value})


def test_thirty_seconds_of_rejected_fixes_that_disagree_with_each_other_do_not_reset_the_position() -> None:
    # multipath from the start of a pass (the gate is tightest there): every fix's bearing wild its own way
    garbage = np.random.default_rng(5)
    wild = {t: (float(garbage.uniform(-20.0, 20.0)), float(garbage.choice([-1.0, 1.0]) * garbage.uniform(1.5, 3.1)))
            for t in range(4, 35)}
    sc = Scenario(100.0, lawnmower(150.0), jump=(0.0, 0.0, 150.0), beacons=(BEACON,), wild=wild)
    run = simulate(sc, x0=(0.0, 150.0, 0.0))
    f = run.fusion
    assert f.counters["fixes_rejected"] >= 28  # rejected in a row for longer than a reset needs
    assert f.counters["position_resets"] == 0
    worst = max(run.position_error(s) for s in run.states)
    print(f"\nmultipath spell: {f.counters['fixes_rejected']} of {len(wild)} rejected, no reset, "
          f"worst position error {worst:.1f} m")
    assert worst < 10.0


def test_the_smallest_nis_window_is_judged_too() -> None:
    """nis_window = 2, the least FilterParams allows: the window is judged once it is full (two
    updates), so a compass believed 3 times better than it is still shows (the gate opened to
    99.999 % so that its large innovations are fused, and counted, rather than rejected)."""
    overconfident = FilterParams(**{**{k: getattr(PARAMS, k) for k in PARAMS.__dataclass_fields__},
                                    "sigma_compass": PARAMS.sigma_compass / 3.0, "nis_window": 2,
                                    "gate_probability": 0.99999})
    bad = simulate(Scenario(60.0, lawnmower(40.0), seed=3), fusion=Fusion(0.0, 0.0, 0.0, overconfident, t0=0.0))
    share = sum(Degraded.NIS_HIGH in r for r in bad.reasons.values()) / len(bad.reasons)
    assert share > 0.1
