"""The simulated AUV pairs each navigation feed and each beacon's wave with the true pose at its own
time, even when it arrives ahead of the physics (a process left behind by the machine's load, or by
lockstep's window): the error it carries, and the geometry a ping is heard from, do not depend on
how far behind the physics was."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from links.clock import ClockConfig
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import mavlink
from sim_vehicle.__main__ import AuvSim, AuvSimConfig

ORIGIN = (43.2, 5.3)


def _sim(tmp_path: Path) -> AuvSim:
    path = tmp_path / "sim_auv.toml"
    path.write_text('version = 1\nmavlink_url = "udpin:127.0.0.1:14550"\n'
                    f"origin = [{ORIGIN[0]}, {ORIGIN[1]}]\ndepth_m = 30.0\n[usbl]\nd_max_m = 120.0\n")
    return AuvSim(AuvSimConfig.read(path), ClockConfig(t0=0.0))


def _feed(t: float, north: float, east: float) -> mavlink.MAVLink_gps_input_message:
    lat, lon = LocalFrame(*ORIGIN).to_geo(north, east)
    return mavlink.MAVLink_gps_input_message(round(t * 1e6), 0, 0, 0, 0, 3, round(lat * 1e7), round(lon * 1e7),
                                             0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0, 0)


def _move_to(sim: AuvSim, t: float, x: float, y: float) -> None:
    sim.body.x, sim.body.y = x, y
    sim._record(t)


def test_a_feed_ahead_of_the_physics_waits_for_the_truth_at_its_time(tmp_path: Path) -> None:
    sim = _sim(tmp_path)
    _move_to(sim, 0.0, 0.0, 0.0)
    sim.on_message(_feed(1.0, 103.0, 4.0))  # valid at 1 s: 3 m north and 4 m east of where the AUV will be
    assert sim.nav_feeds == 1 and sim.nav_xy is None  # not taken against the truth at 0 s
    _move_to(sim, 0.5, 50.0, 0.0)
    assert sim.nav_xy is None
    _move_to(sim, 1.0, 100.0, 0.0)
    _move_to(sim, 1.5, 150.0, 0.0)
    assert sim.autopilot_position() == pytest.approx((153.0, 4.0), abs=0.02)
    # a late feed is taken at once, against the truth at its own time (between two poses)
    sim.on_message(_feed(0.25, 20.0, 0.0))
    assert sim.autopilot_position() == pytest.approx((150.0 - 5.0, 0.0), abs=0.02)


def test_a_feed_behind_one_still_waiting_waits_too(tmp_path: Path) -> None:
    """Feeds are taken in the order they came: a late one never overtakes an earlier one that waits."""
    sim = _sim(tmp_path)
    _move_to(sim, 0.0, 0.0, 0.0)
    sim.on_message(_feed(1.0, 110.0, 0.0))  # waits for 1 s
    sim.on_message(_feed(0.0, 1.0, 0.0))  # valid now, but behind it
    assert sim.nav_xy is None
    _move_to(sim, 1.0, 100.0, 0.0)
    assert sim.autopilot_position() == pytest.approx((100.0 + 1.0, 0.0), abs=0.02)  # the later came last


@pytest.mark.asyncio
async def test_the_truth_at_a_time_ahead_of_the_physics_is_given_once_the_physics_is_there(tmp_path: Path) -> None:
    sim = _sim(tmp_path)
    _move_to(sim, 0.0, 0.0, 0.0)
    asked = asyncio.create_task(sim._truth_at(1.25))
    try:
        for t, x in ((0.5, 50.0), (1.0, 100.0)):
            await asyncio.sleep(0)  # the task runs up to its wait
            assert not asked.done()
            _move_to(sim, t, x, 0.0)
        await asyncio.sleep(0)
        assert not asked.done()
        _move_to(sim, 1.5, 150.0, 0.0)
        x, y, _ = await asyncio.wait_for(asked, 5.0)
        assert (x, y) == pytest.approx((125.0, 0.0))  # interpolated, not the newest pose
    finally:
        asked.cancel()
    assert await sim._truth_at(0.5) == pytest.approx((50.0, 0.0, sim.body.theta))


def test_a_feed_from_far_ahead_is_refused_and_blocks_none_after_it(tmp_path: Path) -> None:
    """A stamp no lag explains (a wrong clock, a corrupt field) is counted and dropped: queued, every
    later feed would have waited behind it for ever."""
    sim = _sim(tmp_path)
    _move_to(sim, 10.0, 0.0, 0.0)
    sim.on_message(_feed(10.0 + 1000.0, 5.0, 0.0))
    assert sim.nav_feeds_refused == 1
    sim.on_message(_feed(10.0, 2.0, 0.0))
    assert sim.autopilot_position() == pytest.approx((2.0, 0.0), abs=0.02)
    sim.on_message(_feed(10.0 + 100.0, 3.0, 0.0))  # far ahead, but a lag could explain it: it waits
    assert sim.nav_feeds_refused == 1 and sim.autopilot_position() == pytest.approx((2.0, 0.0), abs=0.02)


def test_the_gyro_reports_the_mean_rate_over_its_interval_so_no_turn_is_lost(tmp_path: Path) -> None:
    """The physics steps at 20 Hz, the gyro samples at 10 Hz. Steering that changes every step (a
    weave, or a new navigation feed each second) must still integrate to the heading the body turned:
    the last step's rate alone counts every other step twice and loses the rest."""
    sim = _sim(tmp_path)
    dt, every = 0.05, 2  # physics step; gyro samples every other step
    sim._advance_body(0.0, dt, 0.0)
    sim._mean_yaw_rate()  # the first sample: the turn is counted from here
    start = sim.body.theta
    integrated = instantaneous = 0.0
    for n in range(1, 401):
        sim._advance_body(n * dt, dt, math.radians(10.0) if n % 2 else math.radians(-10.0))  # a weave
        if n % every == 0:
            integrated += sim._mean_yaw_rate() * every * dt
            instantaneous += sim.body.yaw_rate * every * dt
    turned = math.remainder(sim.body.theta - start, 2.0 * math.pi)
    assert integrated == pytest.approx(turned, abs=1e-9)
    assert abs(instantaneous - turned) > 0.5  # radians: what sampling the last step's rate gave
