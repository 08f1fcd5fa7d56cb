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
from gateway.nav.filter import FilterParams, NavFilter
from gateway.nav.fusion import Beacon, Degraded, Fusion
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
    var_east: float  # the position variance towards the beacon


def _fix_by_fix(fixes: int, west: float = 0.0, sigma_xy0: float = 1.0, dead_reckoning_s: int = 0,
                multipath: np.random.Generator | None = None) -> tuple[Fusion, list[FixOutcome]]:
    """A straight run north at SPEED with an exact gyro, compass and DVL; the filter starts ``west`` m
    west of the truth with a ``sigma_xy0`` sigma; after ``dead_reckoning_s`` s, ``fixes`` noise-free
    pings, one a second at mid-step, from a beacon 150 m east of the track. A fix waits for the frame
    that closes its step, so each outcome is taken on the step's close. ``multipath`` turns each
    bearing by 1.5 to 3.1 rad either way.

    Every frame is sent at its own time: none may be dropped as late (a frame half a step early
    would close the step and make the rest of that step's frames late)."""
    fusion = Fusion(0.0, -west, 0.0, PARAMS, t0=0.0, sigma_xy0=sigma_xy0)
    lat, lon = FRAME.to_geo(0.0, 150.0)
    bx, by = FRAME.to_local(lat, lon)
    beacon = Beacon(7, bx, by, BEACON_DEPTH)
    dz = BEACON_DEPTH - AUV_DEPTH
    out: list[FixOutcome] = []
    fix_time: float | None = None  # of the fix waiting for its step to close
    accepted = 0
    for k in range((dead_reckoning_s + fixes) * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        frames: list[SensorFrame] = [ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k),
                                     ImuAttitude(heading=0.0, roll=0.0, pitch=0.0, sample_count=k)]
        if k % 2 == 0:
            frames.append(DvlVelocity(vx=SPEED, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                      sample_count=k // 2))
        if k % TICKS_PER_S == 0:
            frames.append(Depth(depth=AUV_DEPTH, sample_count=k // TICKS_PER_S))
        closed = [s for frame in frames for s in fusion.on_frame(frame, t)]
        if closed and fix_time is not None:
            now_accepted = fusion.counters["fixes_accepted"] > accepted
            accepted = fusion.counters["fixes_accepted"]
            out.append(FixOutcome(fix_time, fusion.counters["position_resets"], now_accepted,
                                  Degraded.POSITION_RESET in fusion.degraded_reasons(),
                                  float(closed[-1].covariance[1, 1])))
            fix_time = None
        if k > dead_reckoning_s * TICKS_PER_S and k % TICKS_PER_S == TICKS_PER_S // 2:
            dx, dy = bx - SPEED * t, by
            slant = math.sqrt(dx * dx + dy * dy + dz * dz)
            ping = UsblPing(beacon_id=7, beacon_lat=lat, beacon_lon=lon, beacon_depth=BEACON_DEPTH,
                            tx_time=t - slant / PARAMS.usbl.sound_speed, rx_time=t,
                            azimuth=math.atan2(dy, dx), elevation=math.asin(dz / slant), quality=1.0)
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
    assert Degraded.FIXES_REJECTED not in fusion.degraded_reasons(now=last + 121.0)


def test_an_aligned_heading_is_converged_on_the_fifth_accepted_compass_update() -> None:
    """A 60 deg prior is aligned on the first compass reading (a heading reset); the heading is
    trusted again after converged_after (5) accepted updates in a row, the sigma being below 5 deg
    from the first (an exact compass, a 1.5 deg bias prior)."""
    fusion = Fusion(0.0, 0.0, 0.0, PARAMS, t0=0.0, sigma_theta0=math.radians(60.0))
    flags = []
    for k in range(10 * TICKS_PER_S + 1):
        t = k / TICKS_PER_S
        frames: list[SensorFrame] = [ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k),
                                     ImuAttitude(heading=0.0, roll=0.0, pitch=0.0, sample_count=k)]
        if k % 2 == 0:
            frames.append(DvlVelocity(vx=SPEED, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                      sample_count=k // 2))
        for frame in frames:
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
        frames: list[SensorFrame] = [ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k),
                                     ImuAttitude(heading=0.0, roll=0.0, pitch=0.0, sample_count=k)]
        if k % 2 == 0:
            frames.append(DvlVelocity(vx=SPEED if lock else 0.0, vy=0.0, vz=0.0, bottom_lock=lock,
                                      velocity_valid=lock, sample_count=k // 2))
        for frame in frames:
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
        frames: list[SensorFrame] = [ImuRate(yaw_rate=0.0, pitch_rate=0.0, roll_rate=0.0, sample_count=k),
                                     ImuAttitude(heading=heading, roll=0.0, pitch=0.0, sample_count=k)]
        if k % 2 == 0:
            frames.append(DvlVelocity(vx=SPEED, vy=0.0, vz=0.0, bottom_lock=True, velocity_valid=True,
                                      sample_count=k // 2))
        for frame in frames:
            for _ in fusion.on_frame(frame, t):
                flags.append(Degraded.HEADING_RESET in fusion.degraded_reasons())
    assert fusion.counters["compass_rejected"] >= 1 and fusion.counters["heading_resets"] == 1
    # steps 1 (align), 2-3 good, 4 off, 5-8 good: still degraded; 9, the fifth good after it: trusted
    assert flags[:10] == [True] * 8 + [False, False]
