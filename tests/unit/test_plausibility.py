"""Physical plausibility limits (gateway.nav.plausibility): each limit from both sides.

"Just inside" is the limit times (1 - 1e-6) and "just outside" is the
limit times (1 + 1e-6), each with both signs where the limit is on a
magnitude.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from gateway.nav.plausibility import Plausibility, PlausibilityLimits
from protocols.can_frames import Depth, DvlStatus, DvlVelocity, ImuAttitude, ImuRate, SensorFrame

LIM = PlausibilityLimits()
IN, OUT = 1.0 - 1e-6, 1.0 + 1e-6


def wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


def rate(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> ImuRate:
    return ImuRate(yaw, pitch, roll, 0)


def attitude(heading: float = 0.0, roll: float = 0.0, pitch: float = 0.0) -> ImuAttitude:
    return ImuAttitude(heading, roll, pitch, 0)


def dvl(vx: float = 1.0, vy: float = 0.0, vz: float = 0.0, usable: bool = True) -> DvlVelocity:
    return DvlVelocity(vx, vy, vz, usable, usable, 0)


# each row: a limit on a magnitude, and the frame holding that value
MAGNITUDES: list[tuple[str, float, Callable[[float], SensorFrame]]] = [
    ("yaw rate", LIM.max_yaw_rate_rad_s, lambda v: rate(yaw=v)),
    ("pitch rate", LIM.max_pitch_roll_rate_rad_s, lambda v: rate(pitch=v)),
    ("roll rate", LIM.max_pitch_roll_rate_rad_s, lambda v: rate(roll=v)),
    ("roll", LIM.max_roll_rad, lambda v: attitude(roll=v)),
    ("pitch", LIM.max_pitch_rad, lambda v: attitude(pitch=v)),
    ("vx", LIM.max_speed_mps, lambda v: dvl(vx=v)),
    ("vy", LIM.max_speed_mps, lambda v: dvl(vx=0.0, vy=v)),
    ("vz", LIM.max_vertical_speed_mps, lambda v: dvl(vz=v)),
]


@pytest.mark.parametrize("name, limit, make", MAGNITUDES, ids=[m[0] for m in MAGNITUDES])
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["+", "-"])
def test_each_magnitude_limit_from_both_sides(name: str, limit: float, make: Callable[[float], SensorFrame],
                                              sign: float) -> None:
    assert Plausibility().check(make(sign * limit * IN), 10.0) is None
    reason = Plausibility().check(make(sign * limit * OUT), 10.0)
    assert reason is not None and ("speed" in reason if name in ("vx", "vy") else name in reason)


def test_horizontal_speed_is_the_norm() -> None:
    """Both components within the limit, but the speed over ground beyond it."""
    v = LIM.max_speed_mps / math.sqrt(2.0)
    assert Plausibility().check(dvl(vx=v * IN, vy=-v * IN), 0.0) is None
    reason = Plausibility().check(dvl(vx=v * OUT, vy=-v * OUT), 0.0)
    assert reason is not None and "horizontal speed" in reason


def test_unusable_dvl_frame_is_plausible_and_its_velocity_is_not_checked() -> None:
    """No bottom lock: the zeros are not a velocity, and neither is garbage; nothing to judge."""
    p = Plausibility()
    assert p.check(dvl(0.0, 0.0, 0.0, usable=False), 0.0) is None
    assert p.check(dvl(30.0, -30.0, 30.0, usable=False), 0.1) is None
    lock_only = DvlVelocity(30.0, 0.0, 0.0, True, False, 0)  # bottom lock but no valid solution
    assert p.check(lock_only, 0.2) is None
    assert p.check(dvl(30.0), 0.3) is not None  # the same velocity, usable: checked


@pytest.mark.parametrize("bound", ["min", "max"])
def test_depth_bounds_from_both_sides(bound: str) -> None:
    if bound == "max":
        inside, outside = LIM.max_depth_m * IN, LIM.max_depth_m * OUT
    else:
        inside, outside = LIM.min_depth_m * IN, LIM.min_depth_m * OUT  # min is negative: IN is shallower
    assert Plausibility().check(Depth(inside, 0), 0.0) is None
    reason = Plausibility().check(Depth(outside, 0), 0.0)
    assert reason is not None and "outside" in reason


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["down", "up"])
@pytest.mark.parametrize("dt", [0.0, 1.0, 7.5])
def test_depth_rate_from_both_sides(sign: float, dt: float) -> None:
    allowed = LIM.max_depth_rate_mps * dt + LIM.depth_noise_m
    for factor, plausible in ((IN, True), (OUT, False)):
        p = Plausibility()
        assert p.check(Depth(50.0, 0), 100.0) is None
        reason = p.check(Depth(50.0 + sign * allowed * factor, 0), 100.0 + dt)
        assert (reason is None) == plausible, reason
        if not plausible:
            assert reason is not None and "DEPTH: depth changed" in reason


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["clockwise", "anticlockwise"])
@pytest.mark.parametrize("dt", [0.0, 0.1, 2.0])
def test_heading_rate_from_both_sides(sign: float, dt: float) -> None:
    allowed = LIM.max_heading_rate_rad_s * dt + LIM.heading_noise_rad
    for factor, plausible in ((IN, True), (OUT, False)):
        p = Plausibility()
        assert p.check(attitude(0.3), 50.0) is None
        reason = p.check(attitude(0.3 + sign * allowed * factor), 50.0 + dt)
        assert (reason is None) == plausible, reason


@pytest.mark.parametrize("start", [math.pi - 0.05, -math.pi + 0.05, math.pi, -math.pi])
def test_heading_rate_across_the_wrap(start: float) -> None:
    """From just below +pi to just above -pi is a small turn, not 6.2 rad; and beyond the
    allowance across the wrap is still rejected."""
    dt = 0.1
    allowed = LIM.max_heading_rate_rad_s * dt + LIM.heading_noise_rad
    toward = 1.0 if start > 0 else -1.0  # across the wrap
    for factor, plausible in ((IN, True), (OUT, False)):
        p = Plausibility()
        assert p.check(attitude(start), 0.0) is None
        nxt = wrap(start + toward * allowed * factor)
        assert (nxt > 0) != (start > 0) or abs(start) == math.pi  # it did cross (or started on pi)
        assert (p.check(attitude(nxt), dt) is None) == plausible


@given(h0=st.floats(-math.pi, math.pi), change=st.floats(-math.pi + 1e-6, math.pi - 1e-6),
       dt=st.floats(0.0, 20.0))
def test_heading_rate_is_judged_on_the_wrapped_change(h0: float, change: float, dt: float) -> None:
    allowed = LIM.max_heading_rate_rad_s * dt + LIM.heading_noise_rad
    assume(abs(abs(change) - allowed) > 1e-9)
    p = Plausibility()
    assert p.check(attitude(h0), 0.0) is None
    assert (p.check(attitude(wrap(h0 + change)), dt) is None) == (abs(change) < allowed)


def test_a_rejected_reading_does_not_move_the_reference() -> None:
    """A compass spike is rejected; the next reading is compared with the last accepted one."""
    p = Plausibility()
    assert p.check(attitude(1.0), 0.0) is None
    assert p.check(attitude(-2.0), 0.1) is not None  # spike
    assert p.check(attitude(1.02), 0.2) is None  # consistent with 1.0 (it would not be with -2.0)
    assert p.check(Depth(30.0, 0), 0.0) is None
    assert p.check(Depth(90.0, 0), 1.0) is not None
    assert p.check(Depth(30.1, 0), 2.0) is None
    assert p.reanchors == 0


def test_a_frame_rejected_for_roll_leaves_the_heading_reference() -> None:
    p = Plausibility()
    assert p.check(attitude(0.0), 0.0) is None
    assert p.check(attitude(2.5, roll=3.0), 0.1) is not None  # garbage: its heading must not count
    assert p.check(attitude(0.05), 0.2) is None


def test_a_wrong_first_reference_is_replaced_by_agreeing_readings() -> None:
    """The first heading was garbage (2.0 rad); the genuine ones (0.0, steady) agree with each other:
    after reanchor_after of them the checker re-anchors on them, well before dt alone would admit
    them ((2.0 - noise) / rate = 4.6 s)."""
    p = Plausibility()
    assert p.check(attitude(2.0), 0.0) is None
    verdicts = [p.check(attitude(0.001 * i), 0.1 * (i + 1)) for i in range(LIM.reanchor_after + 3)]
    assert all(v is not None for v in verdicts[: LIM.reanchor_after - 1])
    assert all(v is None for v in verdicts[LIM.reanchor_after - 1:])
    assert p.reanchors == 1


def test_readings_that_disagree_never_reanchor() -> None:
    """Random spikes do not agree with each other at the allowed rate: no new reference."""
    p = Plausibility()
    assert p.check(Depth(30.0, 0), 0.0) is None
    for i, d in enumerate([200.0, 5.0, 150.0, 60.0, 250.0, 100.0, 10.0, 300.0]):
        assert p.check(Depth(d, 0), 0.1 * (i + 1)) is not None
    assert p.reanchors == 0
    assert p.check(Depth(30.2, 0), 1.0) is None


def test_the_rate_checks_cannot_lock_out() -> None:
    """Even without re-anchoring, a true change is admitted once dt makes room for it."""
    lim = PlausibilityLimits(reanchor_after=10_000)
    p = Plausibility(lim)
    assert p.check(attitude(0.0), 0.0) is None
    t = 0.0
    while p.check(attitude(3.0), t) is not None:
        t += 0.1
    assert t <= (3.0 - lim.heading_noise_rad) / lim.max_heading_rate_rad_s + 0.1


@pytest.mark.parametrize("fom, plausible", [(LIM.max_figure_of_merit_mps * IN, True),
                                             (LIM.max_figure_of_merit_mps * OUT, False), (0.0, True)])
def test_figure_of_merit(fom: float, plausible: bool) -> None:
    assert (Plausibility().check(DvlStatus(fom, None, 0), 0.0) is None) == plausible


@pytest.mark.parametrize("altitude, plausible", [(None, True), (0.0, True), (LIM.max_altitude_m * IN, True),
                                                  (LIM.max_altitude_m * OUT, False)])
def test_altitude(altitude: float | None, plausible: bool) -> None:
    assert (Plausibility().check(DvlStatus(0.02, altitude, 0), 0.0) is None) == plausible


def test_the_issues_injected_values_are_rejected() -> None:
    """From the fault runs: a yaw rate of -1.76 rad/s, depths of 156 058 m and -446 200 m."""
    p = Plausibility()
    assert p.check(rate(yaw=-1.76), 0.0) is not None
    assert p.check(Depth(156_058.0, 0), 0.0) is not None
    assert p.check(Depth(-446_200.0, 0), 0.0) is not None
    assert p.check(rate(yaw=math.nan), 0.0) is not None


def test_for_vehicle_derives_the_limits() -> None:
    quick = PlausibilityLimits.for_vehicle(cruise_speed_mps=2.57, max_turn_rate_rad_s=math.radians(6.0),
                                           water_depth_m=60.0)
    assert quick.max_yaw_rate_rad_s == pytest.approx(2 * math.radians(6.0) + 0.05)
    assert quick.max_heading_rate_rad_s == quick.max_yaw_rate_rad_s
    assert quick.max_speed_mps == pytest.approx(1.5 * 2.57 + 1.5)
    assert quick.max_vertical_speed_mps == pytest.approx(0.5 * 2.57 + 0.5)
    assert quick.max_depth_m == pytest.approx(76.0) and quick.max_altitude_m == pytest.approx(76.0)
    assert quick.max_depth_rate_mps == pytest.approx(2.57 * math.sqrt(0.5) + 0.5)
    assert quick.max_figure_of_merit_mps == pytest.approx(0.25 * 2.57)
    # the fields the vehicle does not set keep their defaults
    assert (quick.min_depth_m, quick.heading_noise_rad, quick.reanchor_after) == (-2.0, 0.15, 5)
    # a vehicle at its cruise speed, turning at its limit, in its water, is plausible
    p = Plausibility(quick)
    assert p.check(dvl(vx=2.57), 0.0) is None
    assert p.check(rate(yaw=math.radians(6.0)), 0.0) is None
    assert p.check(Depth(59.0, 0), 0.0) is None


def test_defaults_are_the_small_auv() -> None:
    assert PlausibilityLimits() == PlausibilityLimits.for_vehicle(2.0, math.radians(10.0), 300.0)


def test_bad_configuration_names_the_field() -> None:
    with pytest.raises(ValueError, match="cruise_speed_mps"):
        PlausibilityLimits.for_vehicle(0.0, 0.1, 100.0)
    with pytest.raises(ValueError, match="max_turn_rate_rad_s"):
        PlausibilityLimits.for_vehicle(2.0, math.nan, 100.0)
    with pytest.raises(ValueError, match="water_depth_m"):
        PlausibilityLimits.for_vehicle(2.0, 0.1, -5.0)
    with pytest.raises(ValueError, match="min_depth_m"):
        PlausibilityLimits(min_depth_m=500.0)
    with pytest.raises(ValueError, match="max_speed_mps"):
        PlausibilityLimits(max_speed_mps=-1.0)


def test_bad_calls() -> None:
    with pytest.raises(ValueError, match="time"):
        Plausibility().check(rate(), math.nan)
    with pytest.raises(TypeError, match="cannot check"):
        Plausibility().check("IMU_RATE", 0.0)  # type: ignore[arg-type]


# --------------------------------------------------------------------------
# issue 16: mutants of plausibility.py that the relative tests above let through


def test_the_defaults_are_the_documented_small_auv_limits() -> None:
    """The numbers PlausibilityLimits' docstring promises (the tests above are relative to the
    defaults, so a changed default would pass them)."""
    lim = PlausibilityLimits()
    assert (lim.max_pitch_roll_rate_rad_s, lim.max_roll_rad, lim.max_pitch_rad) == (1.0, 0.8, 1.0)
    assert (lim.heading_noise_rad, lim.depth_noise_m, lim.reanchor_after, lim.min_depth_m) == (0.15, 0.5, 5, -2.0)
    assert lim.max_yaw_rate_rad_s == pytest.approx(0.399, abs=5e-4) == lim.max_heading_rate_rad_s
    assert (lim.max_speed_mps, lim.max_vertical_speed_mps) == pytest.approx((4.5, 1.5))
    assert (lim.max_depth_m, lim.max_altitude_m) == pytest.approx((340.0, 340.0))
    assert lim.max_depth_rate_mps == pytest.approx(1.91, abs=5e-3)
    assert lim.max_figure_of_merit_mps == pytest.approx(0.5)


def test_a_change_of_exactly_the_allowance_is_plausible() -> None:
    """"Up to" the rate: 10 m to 12.5 m in 2 s at 1 m/s plus 0.5 m of noise (exact in binary)."""
    p = Plausibility(PlausibilityLimits(max_depth_rate_mps=1.0, depth_noise_m=0.5))
    assert p.check(Depth(10.0, 0), 0.0) is None
    assert p.check(Depth(12.5, 0), 2.0) is None
    assert p.check(Depth(15.0 + 1e-9, 0), 4.0) is not None


def test_two_agreeing_rejections_is_the_fewest_that_may_reanchor() -> None:
    assert PlausibilityLimits(reanchor_after=2).reanchor_after == 2
    with pytest.raises(ValueError, match="reanchor_after"):
        PlausibilityLimits(reanchor_after=1)
