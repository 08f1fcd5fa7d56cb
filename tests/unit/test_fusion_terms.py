"""Terms of the filter and the fusion that the easy case leaves untested (issue 16).

Each test feeds the case that exercises its term: a turning vehicle for the
gyro carry of compass readings, measurements just either side of the gate for
the gate, a long pass by one beacon for the weighting of repeated fixes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from scipy.stats import chi2

from gateway.nav import models
from gateway.nav.filter import FilterParams, NavFilter, NavState
from gateway.nav.fusion import HISTORY_S, Beacon, Degraded, Fusion
from protocols.acoustic import UsblPing
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate, SensorFrame
from protocols.geodesy import LocalFrame

PARAMS = FilterParams()
# The gate the README and FilterParams promise: 99.9 % of the chi-square of the measurement's dimension.
GATE_PROBABILITY = 0.999
TICKS_PER_S = 10
SPEED = 2.0
AUV_DEPTH = 30.0
BEACON_DEPTH = 130.0
FRAME = LocalFrame(43.2, 5.3)


# --------------------------------------------------------------------------
# compass readings carried to the step's end by the gyro


def _turning_run(yaw_rate: float, seconds: float) -> tuple[Fusion, list[tuple[float, float, float, float]]]:
    """A vehicle at SPEED turning at ``yaw_rate``; an exact compass read once per step, at the
    step's start (the reading furthest from the step's end, so the carry is a whole step's turn).

    Returns the fusion and, per closed step, (time, estimated heading, estimated x, estimated y).
    """
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0)
    out = []
    for k in range(round(seconds * TICKS_PER_S) + 1):
        t = k / TICKS_PER_S
        frames: list[SensorFrame] = [ImuRate(yaw_rate=yaw_rate, pitch_rate=0.0, roll_rate=0.0, sample_count=k)]
        if k % TICKS_PER_S == 0:
            heading = float(models.wrap_angle(yaw_rate * t))
            frames.append(ImuAttitude(heading=heading, roll=0.0, pitch=0.0, sample_count=k))
            frames.append(Depth(depth=AUV_DEPTH, sample_count=k // TICKS_PER_S))
        if k % 2 == 0:
            frames.append(DvlVelocity(vx=SPEED, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                      sample_count=k // 2))
        for frame in frames:
            for s in fusion.on_frame(frame, t):
                out.append((s.time, s.theta, s.x, s.y))
    return fusion, out


@pytest.mark.parametrize("yaw_rate", [0.1, -0.15])
def test_compass_on_a_turning_vehicle_is_carried_to_the_step_end_by_the_gyro(yaw_rate: float) -> None:
    """A reading taken at a step's start is ``yaw_rate * 1 s`` behind the heading at its end
    (6 to 9 deg here, against a 1.8 deg compass sigma). Carried the right way by the gyro it
    agrees with the estimate: every reading is accepted and the heading follows the truth.
    Carried the wrong way it is twice the turn off: rejected, or pulling the heading back."""
    fusion, states = _turning_run(yaw_rate, 60.0)
    assert fusion.counters["compass_rejected"] == 0
    assert fusion.counters["compass_accepted"] == 60
    assert fusion.counters["heading_resets"] == 0
    # the reference: the motion model (turn, then step) run on the true inputs, one step a second
    ref = np.zeros(5)
    for t, theta, x, y in states:
        ref = models.motion(ref, np.array([SPEED, yaw_rate]))
        assert abs(float(models.wrap_angle(theta - yaw_rate * t))) < math.radians(0.5), t
        assert abs(float(models.wrap_angle(theta - ref[2]))) < math.radians(0.5), t
        assert math.dist((x, y), (ref[0], ref[1])) < 0.2, t
    assert fusion.health() == "ok"


# --------------------------------------------------------------------------
# the gate, from both sides


def test_compass_gate_is_the_chi_square_quantile_from_both_sides() -> None:
    p0 = np.diag([1.0, 1.0, math.radians(2.0) ** 2, math.radians(1.5) ** 2, PARAMS.sigma_scale**2])
    f = NavFilter(np.zeros(5), p0, PARAMS)
    # the compass is linear in the state: the innovation variance is exact
    s = p0[2, 2] + p0[3, 3] + PARAMS.sigma_compass**2
    edge = math.sqrt(chi2.ppf(GATE_PROBABILITY, 1) * s)  # 3.29 sigma, about 9 deg
    before = f.snapshot()
    outside = f.update_compass(edge * 1.01)
    assert not outside.accepted
    assert outside.mahalanobis2 == pytest.approx((edge * 1.01) ** 2 / s, rel=1e-6)
    np.testing.assert_array_equal(f.snapshot()[1], before[1])
    inside = f.update_compass(edge * 0.99)
    assert inside.accepted
    assert f.state().theta + f.state().compass_bias > 0.5 * edge  # fused: the estimate moved towards it


BEACON_XY = (80.0, 60.0)
DZ = 30.0


def _fix_at(f: NavFilter, target_d2: float) -> tuple[float, float, float]:
    """A [slant, azimuth] along the innovation of a fix 20 m off whose squared Mahalanobis
    distance is within 0.5 % of ``target_d2``, and that distance (the filter left as it was).

    For a given predicted mean and spread, d2 scales as the innovation squared; R depends a
    little on the measurement itself, so a few fixed-point steps find the scale.
    """
    snap = f.snapshot()
    z = models.usbl_h(np.array([0.0, 20.0, 0.0, 0.0, 0.0]), np.asarray(BEACON_XY), DZ)
    probe = f.update_usbl(float(z[0]), float(z[1]), np.array(BEACON_XY), DZ)
    f.restore(snap)
    predicted, innovation, factor, d2 = z - probe.innovation, probe.innovation, 1.0, probe.mahalanobis2
    for _ in range(20):
        factor *= math.sqrt(target_d2 / d2)
        slant, azimuth = (float(v) for v in predicted + factor * innovation)
        d2 = f.update_usbl(slant, azimuth, np.array(BEACON_XY), DZ).mahalanobis2
        f.restore(snap)
        if abs(d2 / target_d2 - 1.0) < 0.005:
            return slant, azimuth, d2
    raise AssertionError(f"no fix at d2 {target_d2} (last {d2})")


def test_usbl_gate_is_the_chi_square_quantile_from_both_sides() -> None:
    p0 = np.diag([4.0, 4.0, math.radians(1.0) ** 2, math.radians(1.5) ** 2, PARAMS.sigma_scale**2])
    f = NavFilter(np.zeros(5), p0, PARAMS)
    snap = f.snapshot()
    gate = float(chi2.ppf(GATE_PROBABILITY, 2))  # 13.8
    for target, accepted in ((gate * 1.02, False), (gate * 0.98, True)):
        slant, azimuth, d2 = _fix_at(f, target)
        assert (d2 <= gate) is accepted
        result = f.update_usbl(slant, azimuth, np.array(BEACON_XY), DZ)
        assert result.mahalanobis2 == pytest.approx(d2)
        assert result.accepted is accepted
        assert bool(np.trace(f.snapshot()[2][:2, :2]) < np.trace(p0[:2, :2])) is accepted  # fused or not
        f.restore(snap)


# --------------------------------------------------------------------------
# fixes fed one a second, through Fusion


@dataclass(frozen=True)
class FixOutcome:
    """The fusion right after the step holding one fix closed."""

    time: float  # the fix's time of validity
    position_resets: int  # so far
    accepted: bool
    position_reset_degraded: bool  # Degraded.POSITION_RESET among the reasons
    var_east: float  # the position variance towards the beacon (across the track)


def _straight_tick(k: int, heading: float = 0.0, imu: bool = True, lock: bool = True) -> list[SensorFrame]:
    """Tick ``k``'s frames on a straight run at SPEED: gyro and compass (``imu``), and the DVL every
    other tick (``lock``: bottom lock and a valid velocity, else neither and no speed)."""
    frames: list[SensorFrame] = []
    if imu:
        frames += [ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k),
                   ImuAttitude(heading=heading, roll=0.0, pitch=0.0, sample_count=k)]
    if k % 2 == 0:
        frames.append(DvlVelocity(vx=SPEED if lock else 0.0, vy=0.0, vz=0.0, bottom_lock=lock, velocity_valid=lock,
                                  sample_count=k // 2))
    return frames


def _fix_by_fix(fixes: int, west: float = 0.0, sigma_xy0: float = 1.0, dead_reckoning_s: int = 0,
                multipath: np.random.Generator | None = None, jump_s: float = 0.0,
                bearing_errors: list[float] | None = None,
                heading: float = 0.0) -> tuple[Fusion, list[FixOutcome]]:
    """A straight run north (or on ``heading``: the whole scene turned about the origin, "west" and
    "east" then left and right of the track) at SPEED with an exact gyro, compass and DVL; the filter
    starts ``west`` m west of the truth with a ``sigma_xy0`` sigma (or, with ``jump_s``, where the
    truth is, and the truth jumps ``west`` m east at ``jump_s``); after ``dead_reckoning_s`` s,
    ``fixes`` noise-free pings, one a second at mid-step, from a beacon 150 m east of the track (after
    the jump). A fix waits for the frame that closes its step, so each outcome is taken on the step's
    close. ``multipath`` turns each bearing by 1.5 to 3.1 rad either way; ``bearing_errors`` adds its
    k-th entry to the k-th bearing.

    Every frame is sent at its own time: none may be dropped as late (a frame half a step early
    would close the step and make the rest of that step's frames late)."""
    c, s = math.cos(heading), math.sin(heading)

    def scene(along: float, right: float) -> tuple[float, float]:
        return along * c - right * s, along * s + right * c

    fusion = Fusion(*scene(0.0, -west), heading, PARAMS, t0=0.0, sigma_xy0=sigma_xy0)
    lat, lon = FRAME.to_geo(*scene(0.0, 150.0))
    bx, by = FRAME.to_local(lat, lon)
    right = np.array([-s, c])  # the beacon's side
    beacon = Beacon(7, bx, by, BEACON_DEPTH)
    dz = BEACON_DEPTH - AUV_DEPTH
    out: list[FixOutcome] = []
    fix_time: float | None = None  # of the fix waiting for its step to close
    accepted = 0
    for k in range((dead_reckoning_s + fixes) * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        frames = _straight_tick(k, heading)
        if k % TICKS_PER_S == 0:
            frames.append(Depth(depth=AUV_DEPTH, sample_count=k // TICKS_PER_S))
        closed = [state for frame in frames for state in fusion.on_frame(frame, t)]
        if closed and fix_time is not None:
            now_accepted = fusion.counters["fixes_accepted"] > accepted
            accepted = fusion.counters["fixes_accepted"]
            out.append(FixOutcome(fix_time, fusion.counters["position_resets"], now_accepted,
                                  Degraded.POSITION_RESET in fusion.degraded_reasons(),
                                  float(right @ closed[-1].covariance[:2, :2] @ right)))
            fix_time = None
        if k > dead_reckoning_s * TICKS_PER_S and k % TICKS_PER_S == TICKS_PER_S // 2:
            tx, ty = scene(SPEED * t, -west if t < jump_s else 0.0)
            dx, dy = bx - tx, by - ty
            slant = math.sqrt(dx * dx + dy * dy + dz * dz)
            ping = UsblPing(beacon_id=7, beacon_lat=lat, beacon_lon=lon, beacon_depth=BEACON_DEPTH,
                            tx_time=t - slant / PARAMS.usbl.sound_speed, rx_time=t,
                            azimuth=float(models.wrap_angle(math.atan2(dy, dx) - heading)),
                            elevation=math.asin(dz / slant), quality=1.0)
            if bearing_errors is not None:
                error = bearing_errors[len(out)]
                ping = replace(ping, azimuth=float(models.wrap_angle(ping.azimuth + error)))
            if multipath is not None:
                wild = float(multipath.choice([-1.0, 1.0]) * multipath.uniform(1.5, 3.1))
                ping = replace(ping, azimuth=float(models.wrap_angle(ping.azimuth + wild)))
            assert fusion.on_usbl(ping, beacon) == []  # in the open step: it waits for the step's close
            fix_time = t
    assert len(out) == fixes
    assert fusion.counters["late_frames"] == 0
    assert fusion.counters["fixes_accepted"] + fusion.counters["fixes_rejected"] == fixes
    return fusion, out


def test_a_pass_by_one_beacon_cannot_average_its_constant_error_away() -> None:
    """The fixes of a pass share the beacon's constant error: with random and constant parts
    equal (random_to_constant 1), k fixes hold at most the information of ``1 / (1/2 + 1/(2k))``
    fixes, so 20 fixes leave at least about half the variance one fix leaves (0.525 of it with
    a flat prior and a fixed geometry). Fused as independent, 20 would leave a twentieth."""
    fusion, run = _fix_by_fix(20, sigma_xy0=20.0, dead_reckoning_s=10)
    assert fusion.counters["fixes_rejected"] == 0
    variances = [r.var_east for r in run]
    assert PARAMS.usbl.random_to_constant == 1.0
    first, last = variances[0], variances[-1]
    assert last < first  # a pass still helps
    assert last > 0.4 * first
    # and it saturates: the last five fixes change the variance by little
    assert variances[-5] - last < 0.1 * first


# --------------------------------------------------------------------------
# a position reset and its reconvergence, fix by fix (issue 16: mutants of the counts)


def test_the_position_resets_on_the_fix_that_spans_20_s_and_reconverges_on_the_fifth_accepted() -> None:
    """FilterParams' promise: position_reset_after (15) rejected fixes agreeing with each other over
    at least position_reset_min_span_s (20 s) reset the position; it is converged again after
    converged_after (5) accepted fixes in a row."""
    assert (PARAMS.position_reset_after, PARAMS.position_reset_min_span_s, PARAMS.converged_after) == (15, 20.0, 5)
    _, run = _fix_by_fix(40, west=400.0)
    first = run[0].time
    assert not any(r.accepted for r in run[:20])  # 400 m off: rejected from the first fix on
    reset = next(i for i, r in enumerate(run) if r.position_resets == 1)
    assert run[reset].time - first == 20.0  # the 21st fix: the first whose run spans 20 s (not 15 fixes, 14 s)
    assert all(r.position_resets == 1 for r in run[reset:])  # once
    after = run[reset + 1:]
    assert all(r.accepted for r in after)  # fused from the next fix on
    assert [r.position_reset_degraded for r in after[:6]] == [True, True, True, True, False, False]


def test_a_wide_heading_prior_in_a_gyro_gap_is_capped_at_a_resets_sigma() -> None:
    """A heading sigma past a reset's (30 deg) means nothing to the unscented transform (NavFilter.
    limit_heading_variance): a vehicle that dives with a 60 deg prior and no gyro yet reports 30 deg."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0, sigma_theta0=math.radians(60.0))
    states = []
    for k in range(3 * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        if k % 2 == 0:  # the DVL alone: no gyro, no compass
            states += fusion.on_frame(DvlVelocity(vx=SPEED, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                                  sample_count=k // 2), t)
    assert len(states) == 3
    for s in states:
        assert math.sqrt(s.covariance[2, 2]) == pytest.approx(PARAMS.heading_reset_sigma_rad, rel=1e-9)
    assert PARAMS.heading_reset_sigma_rad == pytest.approx(math.radians(30.0))


def test_rejected_fixes_stop_counting_against_the_estimate_after_a_silence_of_120_s() -> None:
    """PASS_GAP_S: a run of rejected fixes is news for two minutes after the last one, then stale."""
    fusion, run = _fix_by_fix(3, west=400.0)
    last = run[-1].time
    assert not any(r.accepted for r in run)
    assert Degraded.FIXES_REJECTED in fusion.degraded_reasons(now=last + 119.0)
    assert Degraded.FIXES_REJECTED in fusion.degraded_reasons(now=last + 120.0)  # within 120 s: still news
    assert Degraded.FIXES_REJECTED not in fusion.degraded_reasons(now=last + 121.0)


def test_an_aligned_heading_is_converged_on_the_fifth_accepted_compass_update() -> None:
    """A 60 deg prior is aligned on the first compass reading (a heading reset); the heading is
    trusted again after converged_after (5) accepted updates in a row, the sigma being below 5 deg
    from the first (an exact compass, a 1.5 deg bias prior)."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0, sigma_theta0=math.radians(60.0))
    flags = []
    for k in range(10 * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        for frame in _straight_tick(k):
            for s in fusion.on_frame(frame, t):
                flags.append((s.time, Degraded.HEADING_RESET in fusion.degraded_reasons(),
                              math.degrees(math.sqrt(s.covariance[2, 2]))))
    assert fusion.counters["heading_resets"] == 1
    # step 1 aligns, steps 2..6 update: degraded through the 4th update, trusted from the 5th
    assert [f[1] for f in flags[:7]] == [True, True, True, True, True, False, False]
    assert all(f[2] < 5.0 for f in flags[1:])


def test_a_second_dvl_gap_grows_the_along_track_variance_as_much_as_the_first() -> None:
    """A held velocity's error is a bound from the gap's start ((sigma T)^2, T since the last good
    velocity): a good velocity in between starts T again, so two gaps of 5 s add the same."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0)
    p_xx: dict[float, float] = {}
    for k in range(25 * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        lock = not (5.0 <= t < 10.0 or 15.0 <= t < 20.0)
        for frame in _straight_tick(k, lock=lock):
            for s in fusion.on_frame(frame, t):
                p_xx[round(s.time)] = float(s.covariance[0, 0])
    first, second, good = p_xx[10] - p_xx[5], p_xx[20] - p_xx[15], p_xx[25] - p_xx[20]
    # the last good velocity at 4.8 s is held past 4.8 + dvl_gap_s until 10 s: (sigma T)^2 from T = 0
    held = (PARAMS.held_speed_sigma_mps * (10.0 - 4.8 - PARAMS.dvl_gap_s)) ** 2
    assert first - good == pytest.approx(held, rel=0.1)  # the rest is what 5 s of good velocity add
    assert second == pytest.approx(first, abs=0.1 * held)


def test_rejected_fixes_that_disagree_in_bearing_never_reset_the_position() -> None:
    """The same 400 m error, but each bearing wild its own way (multipath): the implied positions
    scatter by hundreds of metres against their few metres of noise and the heading's lever arm,
    so no run agrees for 20 s and the position is never reset."""
    _, run = _fix_by_fix(40, west=400.0, multipath=np.random.default_rng(5))
    assert not any(r.accepted for r in run)
    assert run[-1].position_resets == 0


def test_a_large_compass_innovation_restarts_the_count_to_convergence() -> None:
    """After the alignment, two good updates, then a reading 10 deg off (rejected): the count of
    accepted updates in a row starts again, so the heading is trusted on the fifth after it."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0, sigma_theta0=math.radians(60.0))
    flags = []
    for k in range(12 * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        heading = math.radians(10.0) if 3.0 <= t < 4.0 else 0.0  # the step ending at 4 s reads 10 deg
        for frame in _straight_tick(k, heading):
            for _ in fusion.on_frame(frame, t):
                flags.append(Degraded.HEADING_RESET in fusion.degraded_reasons())
    assert fusion.counters["compass_rejected"] >= 1 and fusion.counters["heading_resets"] == 1
    # steps 1 (align), 2-3 good, 4 off, 5-8 good: still degraded; 9, the fifth good after it: trusted
    assert flags[:10] == [True] * 8 + [False, False]


def test_a_truth_jump_resets_the_position_from_the_runs_oldest_fix_not_from_an_older_accepted_one() -> None:
    """Ten fixes agree with the estimate, then the truth jumps 400 m east (a vehicle dragged, a beacon
    re-surveyed): the reset on the fix whose run spans 20 s inflates the position at the run's oldest
    fix (10.5 s) and replays from there, so every later fix is fused. Inflated at an older fix, one
    from before the jump (still in the 30 s history), the replay would fuse that fix first, be
    confident again on the old position, and reject the run once more."""
    fusion, run = _fix_by_fix(45, west=400.0, jump_s=10.0)
    assert all(r.accepted for r in run[:10]) and not any(r.accepted for r in run[10:21])
    reset = next(i for i, r in enumerate(run) if r.position_resets == 1)
    assert run[reset].time == 30.5  # the run from 10.5 s spans 20 s
    assert all(r.accepted for r in run[reset + 1:])
    assert run[-1].position_resets == 1
    assert abs(fusion.filter.state().y) < 1.0  # on the truth after its jump (the estimate started 400 m west)


@pytest.mark.parametrize("heading", [0.0, 1.0, -2.5])
def test_rejected_fixes_scattered_across_the_line_of_sight_beyond_the_heading_lever_arm_never_agree(
        heading: float) -> None:
    """A fix's implied position turns about the beacon with the estimated heading: its covariance
    holds the lever arm ``range * sigma_theta`` across the line of sight (150 m * 0.87 deg = 2.3 m
    here, the fixes' own noise, 0.45 m across, beside it). Bearings alternating by +-0.05 rad put the
    implied positions 7.5 m either side of the line: no run agrees, the position is never reset. By
    +-0.02 rad (3 m, 1.3 lever arms) the same 400 m error is reset as usual. The same on any heading:
    the lever arm turns with the line of sight."""
    for bearing, resets in ((0.05, 0), (0.02, 1)):
        fusion, run = _fix_by_fix(40, west=400.0, bearing_errors=[bearing * (-1) ** k for k in range(40)],
                                  heading=heading)
        assert run[-1].position_resets == resets, bearing
        if not resets:
            # the heading sigma the fixes were taken through (the compass is exact; no fix was fused)
            lever = 150.0 * math.sqrt(fusion.filter.state().covariance[2, 2])
            assert 2.0 < lever < 2.6
            assert 150.0 * bearing > 3.0 * lever > 2.0 * 150.0 * 0.02


# --------------------------------------------------------------------------
# a heading the filter cannot hold: its position error goes to the position variance


def test_after_the_gap_bound_fills_the_position_variance_grows_as_the_distance_run_squared() -> None:
    """No gyro and no compass from the dive until 5.8 s, the DVL at 2 m/s all along. The gyro is held
    imu_gap_s (0.5 s) past its last sample (none: t0), then the heading's bound grows as (r T)^2 / 3
    up to GAP_HEADING_SIGMA (15 deg), which takes sqrt(3) * 15 deg / 0.2 rad/s = 2.27 s: it is full
    at 2.77 s. From then on the heading is unknown and the position variance grows by D^2, D the
    distance run since (module docstring), until the compass comes back and aligns the heading at
    the step ending 6 s: D = 2 m/s * (6 - 2.77) s = 6.47 m, 41.8 m^2, whatever part of the last step
    the gyro was back for."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0)
    states = {}
    for k in range(8 * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        for frame in _straight_tick(k, imu=t >= 5.8):
            for s in fusion.on_frame(frame, t):
                states[round(s.time)] = s
    full = PARAMS.imu_gap_s + math.sqrt(3.0) * math.radians(15.0) / PARAMS.max_yaw_rate_rad_s
    assert full == pytest.approx(2.767, abs=1e-3)
    # while the bound is full the heading holds its prior (1 deg), the bound and four steps of ARW
    assert math.degrees(math.sqrt(states[4].covariance[2, 2])) == pytest.approx(
        math.sqrt(1.0 + 15.0**2 + 4 * math.degrees(PARAMS.sigma_omega) ** 2), abs=1e-3)
    assert fusion.counters["imu_gaps"] == 1 and fusion.counters["heading_resets"] == 1  # the alignment
    assert math.sqrt(states[6].covariance[2, 2]) == pytest.approx(PARAMS.heading_reset_sigma_rad)
    distance = SPEED * (6.0 - full)
    # along track the unknown heading adds little else (under 0.1 m^2: the DVL's noise, the
    # unscented transform's spread of cos over a 15 deg sigma)
    grown = states[6].covariance[0, 0] - states[2].covariance[0, 0]
    assert grown == pytest.approx(distance**2, abs=0.1)
    # aligned (and the step after the alignment run on its 30 deg sigma): it stops growing
    assert states[8].covariance[0, 0] - states[7].covariance[0, 0] < 0.01


def test_a_heading_reset_adds_the_error_of_the_run_steps_older_than_the_history_to_the_position() -> None:
    """A compass read every 3 s, always 10 deg off the (exact) estimate: every reading is rejected,
    and 15 of them in a row (0.5 s to 42.5 s) reset the heading at the step ending 43 s. The history
    holds the steps ending 13 s and later: the run's four steps before (ending 1, 4, 7 and 10 s,
    1.2 m each at 1.2 m/s) cannot be replayed, and the position error a 10 deg heading change could
    have caused over their 4.8 m, (2 sin(5 deg) 4.8 m)^2 = 0.70 m^2, is added to both position
    variances. The vehicle has stopped from 12 s on, so nothing else moves the position's variances
    but the DVL noise: the reset's step adds sigma_d^2 + 2 * 0.70 m^2 to their sum, to round-off."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0)
    trace: dict[int, float] = {}
    for k in range(45 * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        frames: list[SensorFrame] = [ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k)]
        if k % (3 * TICKS_PER_S) == TICKS_PER_S // 2:
            frames.append(ImuAttitude(heading=math.radians(10.0), roll=0.0, pitch=0.0, sample_count=k))
        if k % 2 == 0:
            frames.append(DvlVelocity(vx=1.2 if t < 12.0 else 0.0, vy=0.0, vz=0.0, bottom_lock=True,
                                      velocity_valid=True, sample_count=k // 2))
        for frame in frames:
            for s in fusion.on_frame(frame, t):
                trace[round(s.time)] = float(s.covariance[0, 0] + s.covariance[1, 1])
                assert fusion.counters["heading_resets"] == (1 if s.time >= 43.0 else 0), s.time
    assert fusion.counters["compass_rejected"] == 15 and fusion.counters["compass_accepted"] == 0
    assert math.degrees(fusion.filter.state().theta) == pytest.approx(10.0)  # the reading, less no bias
    lost = (2.0 * math.sin(math.radians(10.0) / 2.0) * 4 * 1.2) ** 2
    assert lost == pytest.approx(0.70, abs=0.005)
    assert trace[43] - trace[42] == pytest.approx(PARAMS.sigma_d**2 + 2.0 * lost, rel=1e-9)
    assert trace[45] - trace[43] == pytest.approx(2 * PARAMS.sigma_d**2, rel=1e-9)


# --------------------------------------------------------------------------
# bookkeeping at the edges: boundaries, the grid of steps, windows, counts


def _frames(fusion: Fusion, t_from: float, t_to: float, compass: dict[float, float] | float | None = 0.0,
            gyro_from: float = 0.0, depth: bool = True, speed: float = SPEED) -> list[NavState]:
    """Noise-free frames of a vehicle heading north at ``speed`` from ``t_from`` to ``t_to`` (10 Hz
    gyro from ``gyro_from``, 5 Hz DVL, 1 Hz depth); the compass reads ``compass`` at every tick, or
    ``compass[t]`` at the ticks it names, or never. Returns the steps closed."""
    closed = []
    for k in range(round(t_from * TICKS_PER_S), round(t_to * TICKS_PER_S) + 1):
        t = k / TICKS_PER_S
        frames: list[SensorFrame] = []
        if t >= gyro_from:
            frames.append(ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k))
        reading = compass.get(t) if isinstance(compass, dict) else compass
        if reading is not None:
            frames.append(ImuAttitude(heading=reading, roll=0.0, pitch=0.0, sample_count=k))
        if k % 2 == 0:
            frames.append(DvlVelocity(vx=speed, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                      sample_count=k // 2))
        if depth and k % TICKS_PER_S == 0:
            frames.append(Depth(depth=AUV_DEPTH, sample_count=k // TICKS_PER_S))
        for frame in frames:
            closed += fusion.on_frame(frame, t)
    return closed


def _exact_ping(t: float, auv_xy: tuple[float, float], auv_depth: float = AUV_DEPTH) -> tuple[UsblPing, Beacon]:
    """A noise-free ping at ``t`` of the beacon 150 m east of the origin, heard by an AUV heading north."""
    lat, lon = FRAME.to_geo(0.0, 150.0)
    bx, by = FRAME.to_local(lat, lon)
    dx, dy, dz = bx - auv_xy[0], by - auv_xy[1], BEACON_DEPTH - auv_depth
    slant = math.sqrt(dx * dx + dy * dy + dz * dz)
    ping = UsblPing(beacon_id=7, beacon_lat=lat, beacon_lon=lon, beacon_depth=BEACON_DEPTH,
                    tx_time=t - slant / PARAMS.usbl.sound_speed, rx_time=t, azimuth=math.atan2(dy, dx),
                    elevation=math.asin(dz / slant), quality=1.0)
    return ping, Beacon(7, bx, by, BEACON_DEPTH)


def test_before_the_first_depth_frame_the_auv_is_taken_at_the_surface() -> None:
    """A fix heard before any depth frame is fused with the AUV at 0 m: exactly as if a depth frame
    had said 0 m (for an AUV at the surface; a 1 m error would move a fix by about 0.6 m here, as
    130 m of its 200 m slant are vertical)."""
    states = []
    for depth_frame in (False, True):
        fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0, sigma_xy0=20.0)
        if depth_frame:
            fusion.on_frame(Depth(depth=0.0, sample_count=0), 0.0)
        _frames(fusion, 0.0, 0.4, speed=0.0, depth=False)
        assert fusion.on_usbl(*_exact_ping(0.5, (0.0, 0.0), auv_depth=0.0)) == []
        _frames(fusion, 0.5, 1.0, speed=0.0, depth=False)
        assert fusion.counters["fixes_accepted"] == 1
        states.append(fusion.filter.snapshot())
    assert states[0][2][1, 1] < 0.1 * 20.0**2  # the fix was fused with its weight
    np.testing.assert_array_equal(states[0][1], states[1][1])
    np.testing.assert_array_equal(states[0][2], states[1][2])


def test_a_fix_exactly_on_a_step_boundary_is_fused_once() -> None:
    """A fix valid at 3.0 s, the end of the step (2, 3], belongs to that step alone: fused at its
    close, not again with the next step."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0, sigma_xy0=5.0)
    _frames(fusion, 0.0, 2.5)
    fusion.on_usbl(*_exact_ping(3.0, (3.0 * SPEED, 0.0)))
    _frames(fusion, 2.6, 6.0)
    assert fusion.counters["fixes_accepted"] + fusion.counters["fixes_rejected"] == 1
    assert fusion.counters["fixes_accepted"] == 1


def test_a_fix_exactly_history_s_old_is_still_applied() -> None:
    """HISTORY_S is how far back a late fix can be applied: one valid exactly 30 s before the filter's
    time is replayed, one valid in a step that closed more than 30 s before is stale."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0, sigma_xy0=5.0)
    _frames(fusion, 0.0, 40.0)
    assert fusion.filter.time == 40.0
    old = 40.0 - HISTORY_S
    assert len(fusion.on_usbl(*_exact_ping(old, (old * SPEED, 0.0)))) == 1
    assert fusion.counters["fixes_replayed"] == 1 and fusion.counters["fixes_accepted"] == 1
    older = 40.0 - HISTORY_S - 1.5
    assert fusion.on_usbl(*_exact_ping(older, (older * SPEED, 0.0))) == []
    assert fusion.counters["fixes_stale"] == 1


def test_steps_lie_on_the_grid_of_mission_time_whatever_the_start() -> None:
    """With 0.5 s steps and a start at 3.2 s the first step is short and ends at 3.5 s; then every 0.5 s."""
    params = replace(PARAMS, step_s=0.5)
    fusion = Fusion(0.0, 0.0, 0.0, params, t0=3.2)
    closed = _frames(fusion, 3.2, 5.0)
    assert [s.time for s in closed] == [3.5, 4.0, 4.5, 5.0]
    assert closed[0].x == pytest.approx(0.3 * SPEED, abs=1e-3)  # 0.3 s run


def test_the_nis_of_an_odd_window_is_judged_once_half_of_it_rounded_down_is_full() -> None:
    """nis_window = 5: judged from 5 // 2 = 2 accepted updates. Two compass updates, by hand (the
    compass is linear, sigma^2 in deg^2: heading 1, bias 2.25, compass 1): a reading of 5.5 deg has
    s = 4.25 and NIS 7.12; it moves theta + b by 5.5 * 3.25 / 4.25 = 4.21 deg and leaves it a variance
    of 3.25 - 3.25^2 / 4.25 = 0.76, so a reading of 0 deg next has NIS 4.21^2 / 1.77 = 10.0 (both
    inside the 10.8 gate). Their sum, 17.1, is past chi2(99.9 %, 2) = 13.8: NIS high, on the
    second update already."""
    fusion = Fusion(0.0, 0.0, 0.0, replace(PARAMS, nis_window=5), t0=0.0)
    first = _frames(fusion, 0.0, 1.0, compass={0.5: math.radians(5.5)})
    assert Degraded.NIS_HIGH not in fusion.degraded_reasons()
    second = _frames(fusion, 1.1, 2.0, compass={1.5: 0.0})
    assert [s.time for s in first + second] == [1.0, 2.0]
    assert fusion.counters["compass_accepted"] == 2
    s1 = 1.0 + 2.25 + 1.0
    moved = 5.5 * 3.25 / s1
    s2 = 3.25 - 3.25**2 / s1 + 1.0
    total = 5.5**2 / s1 + moved**2 / s2
    assert total == pytest.approx(17.1, abs=0.1)
    assert total > chi2.ppf(0.999, 2)
    assert Degraded.NIS_HIGH in fusion.degraded_reasons()


def test_two_rejected_fixes_that_disagree_are_no_run() -> None:
    """fixes_rejected means two or more rejected fixes that agree with each other: two rejected
    fixes whose bearings differ by 2.5 rad (multipath) are two outliers, not a run."""
    for second_bearing, flagged in ((0.0, True), (2.5, False)):
        fusion, run = _fix_by_fix(2, west=400.0, bearing_errors=[0.0, second_bearing])
        assert not any(r.accepted for r in run)
        assert (Degraded.FIXES_REJECTED in fusion.degraded_reasons()) is flagged, second_bearing


def test_after_a_gyro_gap_that_could_hide_a_turn_the_heading_is_trusted_on_the_fifth_update_after_it() -> None:
    """No gyro until 5.8 s (the compass reads all along): a turn of up to 0.2 rad/s * 5.3 s = 61 deg
    may have been missed, beyond the converged sigma (5 deg), so imu_gap stays until converged_after
    (5) compass updates in a row have been accepted with the gyro back: those of the steps ending
    6 to 10 s (updates during the gap do not count)."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0)
    flagged = {}
    for k in range(1, 13):
        for s in _frames(fusion, 0.0 if k == 1 else k - 0.9, float(k), gyro_from=5.8):
            flagged[round(s.time)] = Degraded.IMU_GAP in fusion.degraded_reasons()
    assert fusion.counters["imu_gaps"] == 1 and fusion.counters["compass_accepted"] == 12
    assert fusion.counters["heading_resets"] == 0  # the compass held the heading: no alignment
    assert [flagged[t] for t in range(1, 13)] == [True] * 9 + [False] * 3


@pytest.mark.parametrize(("reading_at", "aligned"), [(2.5, False), (3.5, True)])
def test_a_heading_bound_just_full_is_updated_and_one_past_full_is_aligned(reading_at: float, aligned: bool) -> None:
    """Parameters under which the gap's bound fills at a step's end exactly: no gyro at all, the rate
    held imu_gap_s = 1 s, a bound of heading_reset_sigma = 0.25 / sqrt(3) rad (8.3 deg, under
    GAP_HEADING_SIGMA), a fastest turn of 0.125 rad/s: (r T)^2 / 3 reaches the bound at T = 2 s of
    unobserved time, at 3 s. A bound that is full, not past full, is still a Gaussian heading: the
    first compass reading, in the step ending 3 s, updates it. In the step after, past full, it is
    an alignment (a heading reset). DVL frames at 2 Hz keep every time exact in binary."""
    sigma = 0.25 / math.sqrt(3.0)
    params = replace(PARAMS, heading_reset_sigma_rad=sigma, max_yaw_rate_rad_s=0.125, imu_gap_s=1.0)
    assert math.sqrt(3.0 * sigma**2) / params.max_yaw_rate_rad_s == 2.0  # exact: the boundary is hit
    fusion = Fusion(0.0, 0.0, 0.0, params, t0=0.0)
    for k in range(1, 9):
        t = k / 2.0
        if t == reading_at:
            fusion.on_frame(ImuAttitude(heading=0.0, roll=0.0, pitch=0.0, sample_count=k), t)
        fusion.on_frame(DvlVelocity(vx=SPEED, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                    sample_count=k), t)
    assert fusion.counters["imu_gaps"] == 1
    assert fusion.counters["heading_resets"] == (1 if aligned else 0)
    assert fusion.counters["compass_accepted"] == (0 if aligned else 1)
