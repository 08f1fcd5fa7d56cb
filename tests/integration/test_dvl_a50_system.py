"""sim_vehicle's DVL as an A50 (and USBL as an S2C modem), bridged by the real driver processes the launcher starts.

Run as ``auvgw netns -- python -m pytest -q -p no:cacheprovider tests/integration/test_dvl_a50_system.py``.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from pathlib import Path

import pytest

from gateway.launcher import System, SystemConfig
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from links.can_port import CanConfig, CanPort
from protocols.can_frames import DVL_STATUS_ID, DVL_VELOCITY_ID, DvlVelocity, decode
from protocols.settings import SettingsError
from sim_vehicle.__main__ import AuvSimConfig

CHANNEL = "239.74.163.31"


@pytest.mark.integration
@pytest.mark.asyncio
@pytest.mark.timeout(90)
async def test_the_driver_bridges_the_emulated_a50_to_can_with_the_simulators_counts(
        tmp_path: Path, isolated_netns: None) -> None:
    scenario = load_scenario("quick")
    rate = scenario.sensors.dvl_rate_hz
    config = SystemConfig(tmp_path, scenario, make_plan(scenario), scale=5.0, seed=1, can_channel=CHANNEL,
                          devices="real-protocols")
    velocities: list[tuple[float, DvlVelocity]] = []
    statuses = 0
    async with CanPort(CanConfig("udp_multicast", CHANNEL)) as can:
        async with System(config, with_gateway=False) as system:
            assert system.drivers == ["dvl-a50", "usbl-evologics"]
            ready = system.processes["sim_vehicle"].ready
            assert (ready["dvl_a50_port"], ready["usbl_s2c_port"]) == (config.dvl_a50_port, config.usbl_s2c_port)
            async with asyncio.timeout(30):
                while len(velocities) < 10:
                    msg = await can.receive()
                    if msg.arbitration_id == DVL_VELOCITY_ID:
                        frame = decode(msg.arbitration_id, bytes(msg.data))
                        assert isinstance(frame, DvlVelocity)
                        velocities.append((system_clock(system), frame))
                    statuses += msg.arbitration_id == DVL_STATUS_ID
        driver = system.summary("dvl_a50")
        auv = system.summary("sim_vehicle")
    counts = [f.sample_count for _, f in velocities]
    # consecutive pings, one count apart: the counter derived from time_of_validity is the simulator's own
    assert all(b - a == 1 for a, b in itertools.pairwise(counts)), counts
    # and it is the sample's mission time times the rate: within a second (plus transport) of the clock
    for mission_time, frame in velocities:
        assert abs(frame.sample_count / rate - mission_time % (2**14 / rate)) < 2.0
    assert statuses >= 9
    assert driver["pings"] >= 10 and driver["dropped"] == {} and driver["connects"] == 1
    assert driver["pings"] <= auv["dvl_a50_reports"]
    assert auv["can_frames_sent"] > 0  # the IMU and depth still go out on CAN from the simulator


def system_clock(system: System) -> float:
    return (time.time() - system.t0) * system.config.scale


def test_an_unknown_dvl_device_is_refused_naming_the_field(tmp_path: Path) -> None:
    scenario = load_scenario("quick")
    config = SystemConfig(tmp_path, scenario, make_plan(scenario), scale=1.0, seed=1, devices="real-protocols")
    paths = config.write()
    auv = AuvSimConfig.read(paths["auv"])
    assert (auv.dvl_device, auv.usbl_device) == ("a50", "s2c")
    assert f"port = {config.usbl_s2c_port}" in paths["usbl_driver"].read_text()
    text = paths["auv"].read_text().replace('dvl = "a50"', 'dvl = "a51"')
    paths["auv"].write_text(text)
    with pytest.raises(SettingsError, match=r"'devices\.dvl'"):
        AuvSimConfig.read(paths["auv"])
