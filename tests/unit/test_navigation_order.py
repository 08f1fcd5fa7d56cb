"""The input path's reorder window: a sensor behind a slower path is fused in time order, not late.

The DVL's frames reach the gateway through a driver process, later than the
IMU's on the bus. Without a window (``reorder_s = 0``) a DVL frame whose
filter step another sensor's frame already closed is late: counted, not
integrated. With a window longer than the lag, the same frames fused in the
same order of time give exactly the estimates an in-order feed gives.
"""

from __future__ import annotations

import math
from collections import Counter

import pytest

from gateway.config import NavigationSettings, SensorTimeConfig
from gateway.nav.filter import NavState
from gateway.navigation import Navigation, RawFrame
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from protocols import can_frames
from protocols.can_frames import DvlVelocity, ImuAttitude, ImuRate, SensorFrame

SECONDS = 30.0
DVL_LAG_S = 0.35  # the DVL's frames arrive this much sensor time after the IMU frames of their time


@pytest.fixture(scope="module")
def plan():  # type: ignore[no-untyped-def]
    return make_plan(load_scenario("quick"), seed=0, use_beacons=False)


def _frames(heading: float) -> list[tuple[float, SensorFrame]]:
    """(time of validity, frame): a gentle turn, IMU at 10 Hz, DVL at 5 Hz with a speed change."""
    out: list[tuple[float, SensorFrame]] = []
    for step in range(int(SECONDS * 10)):
        t = step * 0.1
        rate = 0.02 if 10.0 <= t < 20.0 else 0.0
        out.append((t, ImuRate(0.0, 0.0, rate, step)))
        out.append((t, ImuAttitude(heading + 0.02 * min(max(t - 10.0, 0.0), 10.0), 0.0, 0.0, step)))
        if step % 2 == 0:
            out.append((t, DvlVelocity(2.0 if t < 15.0 else 1.5, 0.0, 0.0, True, True, step // 2)))
    return out


def _run(plan, feed: list[tuple[float, SensorFrame]], reorder_s: float) -> tuple[list[NavState], Counter[str]]:  # type: ignore[no-untyped-def]
    settings = NavigationSettings(sensor_time=SensorTimeConfig(sync="mission", reorder_s=reorder_s))
    counters: Counter[str] = Counter()
    nav = Navigation(plan, settings, lambda kind, reason: counters.update([kind]), lambda k, m: None, counters)
    states: list[NavState] = []
    for t, frame in feed:
        arbitration_id, data = can_frames.encode(frame)
        result = nav.on_can(RawFrame(arbitration_id, data), t)
        assert result.outcome == "accepted"
        states += result.states
    assert nav.fusion is not None
    counters.update(nav.fusion.counters)
    return states, counters


def _lagged(feed: list[tuple[float, SensorFrame]]) -> list[tuple[float, SensorFrame]]:
    """The same frames in the order they arrive when the DVL's come DVL_LAG_S late."""
    arrival = [(t + (DVL_LAG_S if isinstance(f, DvlVelocity) else 0.0), i) for i, (t, f) in enumerate(feed)]
    return [feed[i] for _, i in sorted(arrival)]


def test_without_a_window_a_lagging_dvl_is_late_and_the_track_differs(plan) -> None:  # type: ignore[no-untyped-def]
    feed = _frames(math.radians(plan.auv_start_heading_deg))
    in_order, _ = _run(plan, feed, 0.0)
    lagged, counters = _run(plan, _lagged(feed), 0.0)
    # the DVL frames 0.35 s before a step boundary (0.8 s into each second) are passed by the step's
    # closing IMU frame: one a second, and the speed change at 15 s reaches the filter late
    assert counters["late_frames"] >= SECONDS - 2
    assert max(abs(a.x - b.x) + abs(a.y - b.y) for a, b in zip(in_order, lagged, strict=False)) > 0.05


def test_a_window_longer_than_the_lag_fuses_the_same_estimates_as_an_in_order_feed(plan) -> None:  # type: ignore[no-untyped-def]
    feed = _frames(math.radians(plan.auv_start_heading_deg))
    in_order, _ = _run(plan, feed, 0.0)
    lagged, counters = _run(plan, _lagged(feed), 0.5)
    assert counters["late_frames"] == 0
    # the window holds the last 0.5 s back: every step it closed is the in-order run's, to the bit
    assert len(in_order) - 1 <= len(lagged) <= len(in_order)
    for a, b in zip(in_order, lagged, strict=False):
        assert (a.time, a.x, a.y, a.theta) == (b.time, b.x, b.y, b.theta)


def test_in_lockstep_the_gateway_is_done_only_up_to_the_sensor_that_lags() -> None:
    """What the gateway reports as done: the least of each stream's latest time plus its period,
    a stream silent for 2 s of wall time no longer holding the run."""
    from gateway.service import StreamProgress

    streams = StreamProgress({"IMU_RATE": 10.0, "DVL_VELOCITY": 5.0, "DEPTH": 1.0})
    assert streams.complete_until(0.0) == math.inf  # nothing heard: nothing to wait for
    streams.heard("IMU_RATE", 100.0, wall=0.0)
    streams.heard("DEPTH", 99.5, wall=0.0)  # 1 Hz: its next sample is at 100.5 at the earliest
    streams.heard("DVL_VELOCITY", 99.2, wall=0.0)  # behind its driver
    assert streams.complete_until(0.5) == pytest.approx(99.4)
    streams.heard("DVL_VELOCITY", 99.0, wall=0.6)  # an older frame (reordered) moves nothing back
    assert streams.complete_until(0.6) == pytest.approx(99.4)
    streams.heard("DVL_VELOCITY", 100.0, wall=0.7)
    assert streams.complete_until(0.7) == pytest.approx(100.1)  # now the IMU is the least
    streams.heard("IMU_RATE", 104.0, wall=3.0)
    streams.heard("DEPTH", 103.5, wall=3.0)
    # the DVL has been silent for 2.3 s of wall time: it no longer holds the others
    assert streams.complete_until(3.0) == pytest.approx(104.1)
