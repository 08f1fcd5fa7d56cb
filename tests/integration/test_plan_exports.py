"""The planner's exports read by tools nobody here wrote, and flown by the simulators."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from figure_content import colour_share, data_lines, ink_share, read_png, saved_figures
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


def check_plan_figure(plan: Any, fig: Any, png: Path) -> None:
    """plan.png: the map (routes, a marker and a range circle per beacon) and the predicted
    error along the path, with and without the beacons, read from the Figure and the PNG."""
    map_ax, err_ax = fig.axes
    auv, usv = data_lines(map_ax)
    assert np.column_stack([auv.get_ydata(), auv.get_xdata()]).tolist() == [[w.x, w.y] for w in plan.auv_route]
    assert len(usv.get_xdata()) == len(plan.usv_route)
    markers = [line for line in map_ax.get_lines() if line.get_marker() == "^"]
    assert sorted((float(m.get_ydata()[0]), float(m.get_xdata()[0])) for m in markers) == sorted(
        (b.x, b.y) for b in plan.beacons)
    assert [type(p).__name__ for p in map_ax.patches].count("Circle") == len(plan.beacons)
    without, with_beacons = data_lines(err_ax)
    np.testing.assert_allclose(without.get_ydata(), plan.predicted_radius_no_fix_m)
    np.testing.assert_allclose(with_beacons.get_ydata(), plan.predicted_radius_m)
    assert max(plan.predicted_radius_m) < max(plan.predicted_radius_no_fix_m)  # the beacons help
    rules = [line for line in err_ax.get_lines() if line not in (without, with_beacons)]
    assert len(rules) == 1 + len(plan.beacons)  # V_max and a line at each planned fix
    ymin, ymax = err_ax.get_ylim()
    assert ymin <= min(plan.predicted_radius_m)
    assert ymax >= max(plan.predicted_radius_no_fix_m)
    rgb = read_png(png)
    assert 0.05 < ink_share(rgb) < 0.9  # 0.16 quick, 0.10 paper
    left, right = rgb[:, : rgb.shape[1] // 2], rgb[:, rgb.shape[1] // 2 :]
    assert colour_share(left, "#dde8f0") > 0.02  # the target area on the map (0.22 quick, 0.05 paper)
    assert colour_share(right, "#d62728") > 1e-3 and colour_share(right, "#1f77b4") > 1e-3  # both curves


@pytest.mark.asyncio
@pytest.mark.parametrize(("name", "d_max"), SCENARIOS)
async def test_qgc_plans_load_in_mavsdk_as_the_missions_we_upload(tmp_path: Path, name: str,
                                                                  d_max: float | None) -> None:
    plan = make_plan(load_scenario(name), d_max=d_max)
    assert plan.beacons
    with saved_figures() as figures:
        paths = write_plan_outputs(plan, tmp_path)
    check_plan_figure(plan, figures["plan.png"], paths["plan.png"])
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

