"""The planner's exports read by tools nobody here wrote, and flown by the simulators."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk_helpers import FIELDS, assert_same_items, route_mavsdk_logs, wire_fields

from gateway.launcher import System, SystemConfig
from gateway.planning.export import read_wpl, write_plan_outputs
from gateway.planning.missions import auv_mission, usv_mission
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from links.mavlink_link import MavlinkLink
from links.vehicle_client import VehicleClient, heartbeat_message
from protocols.mavlink_codec import MavlinkCodec, mavlink

pytestmark = pytest.mark.integration


async def import_with_mavsdk(plan_file: Path) -> list[object]:
    """MAVSDK's QGroundControl plan importer, offline: it needs a System, so one
    ArduPilot heartbeat is fed through a raw:// connection (no socket)."""
    with route_mavsdk_logs():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            m._mavsdk.subscribe_raw_bytes_to_be_sent(lambda data: None)
            await m.add_any_connection("raw://")
            mav = mavlink.MAVLink(file=None, srcSystem=1, srcComponent=1)
            hb = mav.heartbeat_encode(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                      mavlink.MAV_STATE_STANDBY).pack(mav)
            waiting = asyncio.ensure_future(m.first_autopilot(timeout_s=5.0))
            await asyncio.sleep(0)
            m._mavsdk.pass_received_raw_bytes(hb)
            system = await waiting
            assert system is not None
            data = await MissionRawAsync(system).import_qgroundcontrol_mission(str(plan_file))
            return list(data.mission_items)


def without_current(item: object) -> tuple[int | float | str, ...]:
    fields = list(wire_fields(item))
    fields[FIELDS.index("current")] = 0
    return tuple(fields)


# the shipped scenarios; the paper's at a d_max that gives it beacons
SCENARIOS = [("quick", None), ("paper", 300.0)]


@pytest.mark.asyncio
@pytest.mark.parametrize(("name", "d_max"), SCENARIOS)
async def test_qgc_plans_load_in_mavsdk_as_the_missions_we_upload(tmp_path: Path, name: str,
                                                                  d_max: float | None) -> None:
    plan = make_plan(load_scenario(name), d_max=d_max)
    assert plan.beacons
    paths = write_plan_outputs(plan, tmp_path)
    for name, expected in (("auv.plan", auv_mission(plan)), ("usv.plan", usv_mission(plan))):
        imported = await import_with_mavsdk(paths[name])
        # MAVSDK puts plannedHomePosition in as item 0 for ArduPilot (in MAV_FRAME_GLOBAL_INT)
        # and marks the first plan item current; everything else must be ours, item for item.
        home = imported[0]
        assert (home.x, home.y, home.z) == (expected[0].x, expected[0].y, expected[0].z)
        assert_same_items([without_current(i) for i in expected[1:]], [without_current(i) for i in imported[1:]],
                          f"{name} through MAVSDK's importer")
    geo = json.loads(paths["plan.geojson"].read_text())
    kinds = [f["properties"]["kind"] for f in geo["features"]]
    assert kinds.count("lane") == sum(w.kind == "lane_start" for w in plan.auv_route)
    assert kinds.count("beacon") == len(plan.beacons) and kinds.count("usv_route") == 1
    lon, lat = geo["features"][0]["geometry"]["coordinates"][0][0]
    assert abs(lat - plan.origin[0]) < 0.1 and abs(lon - plan.origin[1]) < 0.1  # [lon, lat] order
    assert paths["plan.png"].stat().st_size > 20_000


@pytest.mark.asyncio
@pytest.mark.parametrize(("name", "d_max"), SCENARIOS)
async def test_wpl_files_upload_to_the_simulators_and_download_back_identical(
        tmp_path: Path, isolated_netns: None, name: str, d_max: float | None) -> None:
    scenario = load_scenario(name)
    plan = make_plan(scenario, d_max=d_max)
    paths = write_plan_outputs(plan, tmp_path / "plan")
    auv_items = read_wpl(paths["auv.waypoints"].read_text())
    usv_items = read_wpl(paths["usv.waypoints"].read_text())
    assert auv_items == auv_mission(plan) and usv_items == usv_mission(plan)
    config = SystemConfig(tmp_path / "run", scenario, plan, scale=1.0, seed=1, can_channel="239.74.163.13")
    async with System(config, with_gateway=False):
        for port, system_id, items in ((config.ports.mavlink_auv, 1, auv_items),
                                       (config.ports.mavlink_usv, 2, usv_items)):
            async with MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkCodec(245, 190)) as link:
                link.send(heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID))
                client = VehicleClient(link, system_id, 1)
                await client.wait_heartbeat(10)
                await client.upload(items)
                assert await client.download() == items

