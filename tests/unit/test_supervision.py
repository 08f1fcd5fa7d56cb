"""Link health, mission states, alarms and beacon trust: the gateway's bookkeeping, without processes."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from gateway.config import parse_config
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from gateway.service import Gateway
from gateway.supervision import Alarms, LinkHealth, LinkLimits, LinkMonitor, MissionState, VehicleMission
from links.clock import ClockConfig
from protocols.acoustic import UsblPing
from protocols.geodesy import LocalFrame


def test_a_link_goes_stale_then_lost_at_its_limits_and_ok_when_heard() -> None:
    m = LinkMonitor("usv", LinkLimits(stale_s=2.5, lost_s=4.0))
    assert m.poll(100.0) is None and m.health is LinkHealth.LOST  # never heard: nothing to say yet
    assert m.hear(100.0) is LinkHealth.OK
    assert m.poll(102.49) is None
    assert m.poll(102.5) is LinkHealth.STALE
    assert m.poll(103.99) is None  # still stale: no second change
    assert m.poll(104.0) is LinkHealth.LOST
    assert "silent for 4.0 s" in m.reason
    assert m.hear(110.0) is LinkHealth.OK and m.reason == "heard"
    assert m.changes == 4


def test_a_failed_mission_says_why_and_the_others_say_their_state() -> None:
    v = VehicleMission("auv", items=12)
    assert v.label == "waiting"
    v.set(MissionState.FAILED, "upload abandoned after 5 attempts: no MISSION_REQUEST")
    assert v.label == "failed: upload abandoned after 5 attempts: no MISSION_REQUEST"
    v.set(MissionState.RUNNING)
    assert v.as_status()["state"] == "running"


def test_an_alarm_is_listed_once_and_its_repeats_counted() -> None:
    a = Alarms()
    for t in (1.0, 2.0, 3.0):
        a.raise_("mission_changed", "AUV now holds 1 items", t)
    a.raise_("beacon_spoof", "beacon 1", 4.0)
    assert [x["kind"] for x in a.raised] == ["mission_changed", "beacon_spoof"]
    assert a.raised[0]["time"] == 1.0
    assert a.repeats["mission_changed: AUV now holds 1 items"] == 3
    assert a.kinds() == "beacon_spoof,mission_changed"


@pytest.fixture(scope="module")
def gateway(tmp_path_factory: pytest.TempPathFactory) -> Gateway:
    plan = make_plan(load_scenario("quick"), seed=0)
    config = parse_config({"version": 1, "vehicle_id": "auv1", "plan": "plan.json", "beacon_tolerance_m": 25.0},
                          base=Path(tmp_path_factory.mktemp("gw")))
    return Gateway(config, plan, ClockConfig(time.time()))


def _ping(frame: LocalFrame, beacon_id: int, x: float, y: float, depth: float = 60.0) -> UsblPing:
    lat, lon = frame.to_geo(x, y)
    return UsblPing(beacon_id=beacon_id, beacon_lat=lat, beacon_lon=lon, beacon_depth=depth, tx_time=10.0,
                    rx_time=10.05, azimuth=0.1, elevation=0.5, quality=0.9)


def test_only_a_planned_deployed_beacon_is_trusted_at_its_deployed_position(gateway: Gateway) -> None:
    from gateway.nav.fusion import Beacon

    planned = gateway.plan.beacons[0]
    frame = gateway.frame
    gateway.nav.deployed.clear()
    assert gateway.nav._trusted_beacon(_ping(frame, planned.beacon_id, planned.x, planned.y))[0] is None
    assert gateway.counters["usbl_untrusted"] == 1  # planned but not deployed yet
    assert gateway.nav._trusted_beacon(_ping(frame, 999, planned.x, planned.y))[0] is None
    assert gateway.counters["usbl_untrusted"] == 2  # never planned
    # deployed a little off the planned point: the deployment, not the ping or the plan, is the truth
    deployed = Beacon(planned.beacon_id, planned.x + 7.0, planned.y - 3.0, 60.0)
    gateway.nav.deployed[planned.beacon_id] = deployed
    claimed_near = _ping(frame, planned.beacon_id, deployed.x + 20.0, deployed.y)  # within 25 m
    assert gateway.nav._trusted_beacon(claimed_near)[0] == deployed
    claimed_far = _ping(frame, planned.beacon_id, deployed.x + 26.0, deployed.y)  # beyond 25 m
    assert gateway.nav._trusted_beacon(claimed_far)[0] is None
    assert gateway.counters["usbl_spoofed"] == 1
    assert [a["kind"] for a in gateway.alarms.raised] == ["beacon_spoof"]
