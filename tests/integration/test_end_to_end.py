"""The three processes on real links, end to end."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from figure_content import colour_share, ink_share, read_png
from mcap.reader import make_reader

from gateway.launcher import System, SystemConfig, endpoint
from gateway.planning.missions import auv_mission, usv_mission
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from gateway.recording.replay import run_replay
from links.mavlink_link import MavlinkLink
from links.vehicle_client import VehicleClient, heartbeat_message
from links.zenoh_port import ZenohConfig, ZenohPort
from protocols import payloads
from protocols.mavlink_codec import MavlinkCodec, mavlink
from protocols.telemetry import STATUS_KEY, GatewayStatus

pytestmark = pytest.mark.integration

GCS_SYSTEM, GCS_COMPONENT = 245, 190  # a second client, as a ground station would be


@pytest.mark.asyncio
async def test_gateway_upload_lands_on_both_simulators_and_downloads_back_identical(
        tmp_path: Path, isolated_netns: None) -> None:
    scenario = load_scenario("quick")
    plan = make_plan(scenario)
    config = SystemConfig(tmp_path, scenario, plan, scale=1.0, seed=1, start_vehicles=False,
                          can_channel="239.74.163.12")
    async with System(config) as system:
        observer = ZenohConfig(listen=(endpoint(config.ports.zenoh_observer),),
                               connect=(endpoint(config.ports.zenoh_gateway),))
        async with ZenohPort(observer) as port:
            status = port.subscribe(STATUS_KEY)
            async with asyncio.timeout(60):
                while True:
                    s = payloads.decode((await status.get())[1], GatewayStatus)
                    if s.mission["auv_uploaded"] and s.mission["usv_uploaded"]:
                        break
        for port_no, system_id, expected in ((config.ports.mavlink_auv, 1, auv_mission(plan)),
                                             (config.ports.mavlink_usv, 2, usv_mission(plan))):
            codec = MavlinkCodec(GCS_SYSTEM, GCS_COMPONENT)
            async with MavlinkLink(f"udpout:127.0.0.1:{port_no}", codec) as link:
                client = VehicleClient(link, system_id, 1)
                link.send(heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID))
                await client.wait_heartbeat(10)
                assert await client.download() == expected
        codes = await system.stop()
    assert codes == {"gateway": 0, "sim_vehicle": 0, "sim_usv": 0}


def _demo(out: Path, *extra: str) -> dict[str, Any]:
    result = subprocess.run([sys.executable, "-m", "gateway.cli", "demo", "--out", str(out), "--no-progress",
                             *extra], capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "AUV acoustic transmissions" in result.stdout
    report: dict[str, Any] = json.loads((out / "report.json").read_text())
    check_demo_map(out, beacons=report["beacons_deployed"] > 0)
    check_recording(out)
    return report


def check_recording(out: Path) -> None:
    """The demo's flight recording, read with the mcap package: every channel in its schema, as many
    messages as the gateway counted; and ``auvgw replay`` of it gives the recorded estimates exactly."""
    summary = json.loads((out / "gateway_summary.json").read_text())
    counters, links = summary["counters"], summary["links"]["counters"]
    (path,) = summary["recording"]["files"]
    with open(path, "rb") as f:
        mcap_summary = make_reader(f).get_summary()
    assert mcap_summary is not None and mcap_summary.statistics is not None
    schemas = {c.topic: mcap_summary.schemas[c.schema_id] for c in mcap_summary.channels.values()}
    counts = {c.topic: mcap_summary.statistics.channel_message_counts.get(c.id, 0)
              for c in mcap_summary.channels.values()}
    for topic, name, encoding in (("/nav/fix", "foxglove.LocationFix", "protobuf"),
                                  ("/nav/pose", "foxglove.PoseInFrame", "protobuf"),
                                  ("/log", "foxglove.Log", "protobuf"), ("/plan/map", "foxglove.GeoJSON", "protobuf"),
                                  ("/can/frames", "auvgw.CanFrame", "jsonschema"),
                                  ("/nav/estimate", "auvgw.NavEstimate", "jsonschema"),
                                  ("/gateway/status", "auvgw.GatewayStatus", "jsonschema")):
        assert (schemas[topic].name, schemas[topic].encoding) == (name, encoding), topic
    assert counts["/can/frames"] == counters["can_frames"]
    assert counts["/nav/estimate"] == counts["/nav/fix"] == counts["/nav/pose"] == counters["nav_published"]
    assert counts.get("/usbl/pings", 0) == counters.get("usbl_pings", 0)
    for vehicle in ("auv", "usv"):
        for way in ("rx", "tx"):
            assert counts[f"/mavlink/{vehicle}/{way}"] == links[f"{vehicle}_{way}"], (vehicle, way)
    assert counts["/gateway/status"] >= 1 and counts["/log"] >= 1
    assert counts["/usv/fix"] >= 1  # the boat's position, from its GLOBAL_POSITION_INT, for the map
    replayed = run_replay([Path(path)], out / "replay", [])
    assert replayed["ended"]["complete"] is True
    # every estimate recorded and replayed; a time a late fix made the gateway publish again counts once
    assert replayed["recorded_estimates"] == replayed["replayed_estimates"] == counters["nav_published"]
    assert replayed["compared_estimates"] == replayed["recorded_times"] > 0  # every time reproduced
    assert replayed["max_position_difference_m"] <= 1e-9


# run_report.run_figure's colours
TRUE_TRACK, ESTIMATE, USV_TRACK, TARGET = "#1f77b4", "#d62728", "#2ca02c", "#dde8f0"


def check_demo_map(out: Path, beacons: bool) -> None:
    """map.png as written: the target, the true track and the estimate drawn over it, the USV's
    track exactly when it moved to drop beacons; and the tracks it was drawn from span the target."""
    rgb = read_png(out / "map.png")
    assert 0.1 < ink_share(rgb) < 0.95
    assert colour_share(rgb, TARGET) > 0.05  # the target area fills much of the map
    assert colour_share(rgb, TRUE_TRACK) > 2e-3  # the true track (lanes across the target)
    # the estimate, drawn at alpha 0.8: on white it is a paler red
    r, g, b = (0.8 * c + 0.2 for c in (0xD6 / 255, 0x27 / 255, 0x28 / 255))
    assert colour_share(rgb, ESTIMATE) + colour_share(rgb, (r, g, b)) > 1e-3
    assert (colour_share(rgb, USV_TRACK) > 1e-4) is beacons
    tracks = np.load(out / "tracks.npz")
    truth, estimate = np.asarray(tracks["auv_truth"]), np.asarray(tracks["estimate"])
    assert len(truth) > 100 and len(estimate) > 100
    plan = json.loads((out / "plan.json").read_text())
    target = np.asarray(plan["target"], dtype=float)
    for axis, column in ((0, 1), (1, 2)):  # north, east: the track sweeps the target's extent
        lo, hi = target[:, axis].min(), target[:, axis].max()
        assert np.ptp(truth[:, column]) > 0.8 * (hi - lo)


def test_demo_with_beacons_bounds_the_error_that_dead_reckoning_lets_grow(
        tmp_path: Path, isolated_netns: None) -> None:
    with_beacons = _demo(tmp_path / "beacons")
    without = _demo(tmp_path / "none", "--no-beacons")
    for report in (with_beacons, without):
        assert report["mission_completed"] is True
        assert report["auv_acoustic_transmissions"] == 0
        assert report["can_rejected"] == 0
        assert set(report["exit_codes"].values()) == {0}
    assert with_beacons["coverage_fraction"] >= 0.9
    assert with_beacons["beacons_deployed"] == with_beacons["beacons_planned"] >= 1
    assert with_beacons["fixes_accepted"] >= 20
    assert without["beacons_deployed"] == 0 and without["fixes_accepted"] == 0
    # Same seed, same sensor errors (common random numbers), only the beacons differ. The
    # closed loop (the AUV steers on the estimate) varies a little run to run: the ratios are
    # about 0.32 (RMSE) and 0.36 (maximum), each run within a few tenths of a metre.
    assert with_beacons["rmse_m"] < 0.6 * without["rmse_m"]
    assert with_beacons["max_error_m"] < 0.8 * without["max_error_m"]


def _processes_of(out: Path) -> list[str]:
    """Every process on the machine whose command line names ``out`` (the demo's and its children's)."""
    found = []
    for pid in os.listdir("/proc"):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if str(out) in cmdline and int(pid) != os.getpid():
            found.append(f"{pid} {cmdline[:120]}")
    return found


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_a_demo_stopped_by_a_signal_leaves_no_process_running(tmp_path: Path, isolated_netns: None,
                                                              how: signal.Signals) -> None:
    """SIGTERM stops the demo as Ctrl-C does (its processes stopped, exit 130); even a SIGKILLed demo
    takes its gateway and simulators with it, which would otherwise run on in lockstep for ever."""
    out = tmp_path / "demo"
    demo = subprocess.Popen([sys.executable, "-m", "gateway.cli", "demo", "--out", str(out), "--no-progress",
                             "--no-foxglove"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        log = out / "sim_vehicle.log"
        deadline = time.monotonic() + 120.0
        while not (log.exists() and len(_processes_of(out)) >= 4):  # the demo and its three processes are up
            assert demo.poll() is None and time.monotonic() < deadline, demo.stderr.read() if demo.stderr else ""
            time.sleep(0.2)
        demo.send_signal(how)
        code = demo.wait(timeout=60)
        deadline = time.monotonic() + 30.0
        while (left := _processes_of(out)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not left, left
        assert code == (130 if how == signal.SIGTERM else -signal.SIGKILL)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
        if demo.stderr is not None:
            demo.stderr.close()
