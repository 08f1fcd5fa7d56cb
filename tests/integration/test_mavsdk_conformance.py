"""Conformance against a MAVLink peer nobody here wrote: MAVSDK (docs/architecture.md, "MAVLink").

1. MAVSDK's ``mission_raw`` client uploads to and downloads from the real
   simulator processes (sim_vehicle as the AUV, sim_usv as the USV), and
   gets back exactly what it uploaded; it discovers them as ArduPilot
   autopilots with the right system ids and vehicle types.
2. MAVSDK's ``mission_raw_server`` (two instances, as the AUV and the USV)
   accepts the real gateway process's uploads item for item, and the
   gateway's own download-back check passes against it.

Run inside the loopback-only namespace (the simulators and the gateway open
a udp_multicast CAN bus):
``auvgw netns -- python -m pytest tests/integration/test_mavsdk_conformance.py -q``
"""

from __future__ import annotations

import asyncio
import json
import re
import time
import tomllib
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.autopilot import Autopilot
from mavsdk.vehicle import Vehicle
from mavsdk_helpers import (
    MavsdkAutopilot,
    assert_same_items,
    mavsdk_autopilots_fixture,  # noqa: F401  (the mavsdk_autopilots fixture)
    mavsdk_client,
    mavsdk_native_threads,
    new_native_threads,
    route_mavsdk_logs,
    to_mavsdk,
    wire_fields,
)

from gateway.launcher import ManagedProcess, System, SystemConfig, endpoint, free_udp_port, spawn
from gateway.planning.missions import auv_mission, usv_mission
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from links.mavlink_link import MavlinkLink
from links.vehicle_client import VehicleClient, heartbeat_message
from links.zenoh_port import ZenohConfig, ZenohPort
from protocols import payloads
from protocols.mavlink_codec import MavlinkCodec, mavlink
from protocols.mission import MissionItem
from protocols.telemetry import STATUS_KEY, GatewayStatus

DISCOVERY_TIMEOUT_S = 15.0
MISSION_TIMEOUT_S = 30.0

AUV, USV = "auv", "usv"
VEHICLES = {
    # name: (system id, MAV_TYPE, mission builder, port attribute of Ports)
    AUV: (1, mavlink.MAV_TYPE_SUBMARINE, auv_mission, "mavlink_auv"),
    USV: (2, mavlink.MAV_TYPE_SURFACE_BOAT, usv_mission, "mavlink_usv"),
}


@pytest.fixture(autouse=True)
def mavsdk_logs() -> Iterator[None]:
    with route_mavsdk_logs():
        yield


@pytest.fixture
def no_mavsdk_threads_left() -> Iterator[None]:
    before = mavsdk_native_threads()
    yield
    left = new_native_threads(before)
    assert not left, f"MAVSDK left native threads behind: {sorted(left)}"


def quick_config(out: Path) -> SystemConfig:
    scenario = load_scenario("quick")
    return SystemConfig(out=out, scenario=scenario, plan=make_plan(scenario), scale=1.0, seed=1)


async def raw_heartbeat(port: int, system_id: int) -> Any:
    """The vehicle's HEARTBEAT as pymavlink decodes it (udpin: it answers once it heard us)."""
    async with MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkCodec(250, 190)) as link:
        waiter = asyncio.ensure_future(VehicleClient(link, system_id, 1, "raw").wait_heartbeat(10.0))
        await asyncio.sleep(0)  # let it register its listener before anything can arrive
        link.send(heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID))
        return await waiter


# --------------------------------------------------------------------------
# 1. MAVSDK client <-> our simulators
# --------------------------------------------------------------------------


@pytest.mark.asyncio
@pytest.mark.integration
@pytest.mark.parametrize("vehicle", [AUV, USV])
async def test_mavsdk_client_round_trips_mission_with_simulator(
        vehicle: str, tmp_path: Path, isolated_netns: None, no_mavsdk_threads_left: None) -> None:
    system_id, mav_type, build, port_name = VEHICLES[vehicle]
    config = quick_config(tmp_path)
    expected = build(config.plan)
    assert len(expected) > 1
    if vehicle == USV:
        assert any(i.command == mavlink.MAV_CMD_DO_GRIPPER for i in expected)

    async with System(config, with_gateway=False):
        port = getattr(config.ports, port_name)

        # What MAVSDK makes of the heartbeat ...
        async with mavsdk_client(port, DISCOVERY_TIMEOUT_S) as client:
            system = client.system
            assert await system.get_system_id() == system_id
            assert await system.component_ids() == [1]
            assert await system.autopilot_type() == Autopilot.ARDUPILOT
            if vehicle == AUV:
                assert await system.vehicle_type() == Vehicle.SUBMARINE
            # (MAVSDK's Vehicle enum has no surface boat; the raw check below covers it.)

            mission_raw = MissionRawAsync(system)
            uploaded = [to_mavsdk(i) for i in expected]
            assert_same_items(expected, uploaded, "conversion to MAVSDK items")
            await mission_raw.upload_mission(uploaded)  # raises MissionRawError on failure
            downloaded = await mission_raw.download_mission()
            assert_same_items(uploaded, downloaded, f"{vehicle} mission downloaded by MAVSDK")
            assert [wire_fields(i) for i in downloaded] == [wire_fields(i) for i in expected]

        # ... and the exact heartbeat fields, as pymavlink decodes them.
        heartbeat = await raw_heartbeat(port, system_id)
        assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert heartbeat.type == mav_type


# --------------------------------------------------------------------------
# 2. Our gateway -> MAVSDK's mission server
# --------------------------------------------------------------------------


def point_gateway_at(path: Path, auv_port: int, usv_port: int) -> None:
    """Rewrite the launcher's gateway.toml: vehicles on our ports, and not started."""
    text = path.read_text()
    text, n_auv = re.subn(r'^auv_url = ".*"$', f'auv_url = "udpout:127.0.0.1:{auv_port}"', text, flags=re.M)
    text, n_usv = re.subn(r'^usv_url = ".*"$', f'usv_url = "udpout:127.0.0.1:{usv_port}"', text, flags=re.M)
    assert n_auv == n_usv == 1, f"unexpected gateway.toml:\n{text}"
    text, n_start = re.subn(r"^start_vehicles = .*$", "start_vehicles = false", text, flags=re.M)
    if n_start == 0:  # top-level keys must precede the first [table]
        text, n_version = re.subn(r"^version = 1$", "version = 1\nstart_vehicles = false", text,
                                  count=1, flags=re.M)
        assert n_version == 1, f"unexpected gateway.toml:\n{text}"
    path.write_text(text)
    parsed = tomllib.loads(text)
    assert parsed["start_vehicles"] is False
    assert parsed["mavlink"]["auv_url"] == f"udpout:127.0.0.1:{auv_port}"
    assert parsed["mavlink"]["usv_url"] == f"udpout:127.0.0.1:{usv_port}"


async def wait_uploads_verified(config: SystemConfig, timeout: float) -> GatewayStatus | None:
    """Watch the gateway's Zenoh status until both missions are uploaded *and* verified.

    The gateway sets ``mission.*_uploaded`` only after downloading each
    mission back from MAVSDK and comparing it; it stops waiting early if the
    gateway reports an upload failure. Returns the last status seen.
    """
    observer = ZenohConfig(listen=(endpoint(config.ports.zenoh_observer),),
                           connect=(endpoint(config.ports.zenoh_gateway),))
    status: GatewayStatus | None = None
    async with ZenohPort(observer) as port:
        subscription = port.subscribe(STATUS_KEY)
        try:
            async with asyncio.timeout(timeout):
                async for _, payload in subscription:
                    status = payloads.decode(payload, GatewayStatus)
                    if status.counters.get("mission_upload_failures"):
                        break
                    if status.mission.get("auv_uploaded") and status.mission.get("usv_uploaded"):
                        break
        except TimeoutError:
            pass  # the summary assertions below say what is missing
    return status


def expected_wire(items: list[MissionItem]) -> tuple[tuple[Any, ...], ...]:
    return tuple(wire_fields(i) for i in items)


@pytest.mark.asyncio
@pytest.mark.integration
async def test_mavsdk_mission_server_accepts_gateway_uploads(
        tmp_path: Path, isolated_netns: None, no_mavsdk_threads_left: None,
        mavsdk_autopilots: Callable[[int, int], Awaitable[MavsdkAutopilot]]) -> None:
    config = quick_config(tmp_path)
    plan: Plan = config.plan
    paths = config.write()
    auv_port = free_udp_port()
    usv_port = free_udp_port()
    while usv_port == auv_port:
        usv_port = free_udp_port()
    auv = await mavsdk_autopilots(auv_port, 1)
    usv = await mavsdk_autopilots(usv_port, 2)
    point_gateway_at(paths["gateway"], auv_port, usv_port)

    gateway: ManagedProcess = await spawn(
        "gateway", ["-m", "gateway.cli", "gateway", "--config", str(paths["gateway"]),
                    "--t0", repr(time.time()), "--scale", "1.0"], tmp_path)
    try:
        await gateway.wait_ready()
        got_usv = await usv.wait_mission(MISSION_TIMEOUT_S)
        got_auv = await auv.wait_mission(MISSION_TIMEOUT_S)
        status = await wait_uploads_verified(config, MISSION_TIMEOUT_S)
    finally:
        code = await gateway.stop()
    log_tail = gateway.log_path.read_text()[-3000:]
    assert code == 0, f"gateway exited with {code}; its log ends:\n{log_tail}"

    assert_same_items(auv_mission(plan), got_auv.items, "AUV mission as MAVSDK's server received it")
    assert_same_items(usv_mission(plan), got_usv.items, "USV mission as MAVSDK's server received it")
    assert got_usv.items == expected_wire(usv_mission(plan))
    assert got_auv.items == expected_wire(auv_mission(plan))
    assert any(i[2] == mavlink.MAV_CMD_DO_GRIPPER for i in got_usv.items)
    assert got_usv.at < got_auv.at, "the gateway uploads the USV mission first"
    # One upload each: the first one was verified, nothing was retried.
    for name, autopilot in ((AUV, auv), (USV, usv)):
        results = [(r.result.name, len(r.items)) for r in autopilot.received]
        assert results == [("SUCCESS", len(got_auv.items if name == AUV else got_usv.items))], results

    summary_path = tmp_path / "gateway_summary.json"
    assert summary_path.exists(), f"no gateway_summary.json; gateway log ends:\n{log_tail}"
    summary = json.loads(summary_path.read_text())
    assert summary["mission"]["auv"]["state"] == "uploaded", (summary, status, log_tail)
    assert summary["mission"]["usv"]["state"] == "uploaded", (summary, status, log_tail)
    assert not summary["counters"].get("mission_upload_failures"), (summary["counters"], log_tail)
    assert summary["mission"]["auv"]["started"] is False and summary["mission"]["usv"]["started"] is False
    assert summary["alarms"] == [], summary["alarms"]
    assert gateway.summary is not None and gateway.summary["mission"] == summary["mission"]
