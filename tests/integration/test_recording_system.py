"""The real gateway process's flight recording and live view.

The live view is read as Foxglove reads it (a WebSocket client speaking the
Foxglove protocol); the recording of a gateway killed mid-run is replayed
by ``auvgw replay``'s code and must match what the gateway published.
(The demo's recording is checked in test_end_to_end.py; the recorder and the replay alone in
unit/test_recording.py.)
"""

from __future__ import annotations

import asyncio
import json
import math
import struct
from pathlib import Path

import pytest
import websockets
from gateway_harness import Harness, running_gateway

from gateway.recording.replay import recording_files, run_replay
from protocols import can_frames, payloads
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate
from protocols.telemetry import NavEstimate, nav_key

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

SPEED = 2.0


async def drive(h: Harness, t0: float, stop: asyncio.Event) -> None:
    """A straight run north: IMU at 10 Hz, DVL at 5 Hz, depth at 1 Hz, until ``stop``."""
    step = 0
    while not stop.is_set():
        await h.clock.sleep_until(t0 + step * 0.1)
        h.can.send(*can_frames.encode(ImuRate(0.0, 0.0, 0.0, step % 65536)))
        h.can.send(*can_frames.encode(ImuAttitude(0.0, 0.0, 0.0, step % 65536)))
        if step % 2 == 0:
            h.can.send(*can_frames.encode(DvlVelocity(SPEED, 0.0, 0.0, True, True, (step // 2) % 16384)))
        if step % 10 == 0:
            h.can.send(*can_frames.encode(Depth(30.0, (step // 10) % 65536)))
        step += 1


async def test_the_live_view_serves_the_estimate_to_a_foxglove_client(tmp_path: Path, isolated_netns: None) -> None:
    extra = {"live_view": {"enabled": True, "port": 0}}
    async with running_gateway(tmp_path, scale=5.0, gateway_extra=extra) as h:
        url = h.gateway.ready["live_view"]
        assert url.startswith("ws://127.0.0.1:")
        stop = asyncio.Event()
        driver = asyncio.create_task(drive(h, h.clock.now() + 1.0, stop))
        try:
            async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
                channels: dict[str, dict[str, object]] = {}
                async with asyncio.timeout(60):
                    # each advertised as the gateway first writes it: the plan at once, the estimate's with it
                    while not {"/nav/estimate", "/nav/fix", "/plan/map"} <= set(channels):
                        message = await ws.recv()
                        if isinstance(message, str) and json.loads(message)["op"] == "advertise":
                            channels.update({c["topic"]: c for c in json.loads(message)["channels"]})
                    assert channels["/nav/estimate"]["encoding"] == "json"
                    assert channels["/nav/estimate"]["schemaName"] == "auvgw.NavEstimate"
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": 1, "channelId": channels["/nav/estimate"]["id"]},
                        {"id": 2, "channelId": channels["/plan/map"]["id"]}]}))
                    received: dict[int, bytes] = {}
                    while len(received) < 2:
                        if isinstance(message := await ws.recv(), bytes):
                            opcode, subscription, log_time_ns = struct.unpack_from("<BIQ", message)
                            received.setdefault(subscription, message)
                opcode, subscription, log_time_ns = struct.unpack_from("<BIQ", received[1])
                estimate = json.loads(received[1][13:])
        finally:
            stop.set()
            await driver
    assert (opcode, subscription) == (1, 1)  # a message, of our subscription
    assert log_time_ns == round(estimate["time"] * 1e9)
    assert len(estimate["covariance"]) == 9 and estimate["horizontal_sigma_m"] > 0.0
    start = h.plan.auv_route[0]
    # the run goes north from the launch fix: the estimate is there, give or take its sigma
    assert abs(estimate["y"] - start.y) < 5.0 + 3.0 * estimate["horizontal_sigma_m"]
    assert estimate["x"] >= start.x - 5.0
    # the other topics a Foxglove map needs are advertised in Foxglove's own schemas
    assert channels["/nav/fix"]["schemaName"] == "foxglove.LocationFix"
    assert channels["/plan/map"]["schemaName"] == "foxglove.GeoJSON"
    # the plan was written once, at the start, long before this client came: latched, it came again
    assert b"FeatureCollection" in received[2] and b"usv_route" in received[2]


async def test_a_killed_gateway_leaves_a_recording_that_replays_up_to_the_cut(
        tmp_path: Path, isolated_netns: None) -> None:
    async with running_gateway(tmp_path, scale=5.0) as h:
        published: dict[float, tuple[float, float]] = {}
        nav = h.zenoh.subscribe(nav_key(h.config.vehicle_id))
        stop = asyncio.Event()
        driver = asyncio.create_task(drive(h, h.clock.now() + 1.0, stop))
        try:
            async with asyncio.timeout(120):
                while len(published) < 60:
                    _, payload = await nav.get()
                    n = payloads.decode(payload, NavEstimate)
                    published[n.time] = (n.x, n.y)
                stop.set()
                await driver
                last = max(published)
                # the real signal that the recorder flushed: the file holds the last estimate seen
                folder = tmp_path / "recording"
                while True:
                    await asyncio.sleep(0.2)
                    replayed = run_replay(recording_files([folder]), tmp_path / "probe", [])
                    if replayed["ended"]["last_log_time_s"] is not None and \
                            replayed["ended"]["last_log_time_s"] >= last:
                        break
        finally:
            stop.set()
            await driver
            h.gateway.proc.kill()  # SIGKILL: no summary record, no footer, the file just stops
            await h.gateway.proc.wait()
    files = recording_files([tmp_path / "recording"])
    assert len(files) == 1
    report = run_replay(files, tmp_path / "replay", [])
    ended = report["ended"]
    assert ended["complete"] is False and "cut" in ended["reason"]
    assert 0 < ended["at_byte"] <= files[0].stat().st_size
    assert ended["last_log_time_s"] >= last
    # everything published up to the kill was recorded, and replays to the same bits
    assert report["compared_estimates"] >= len(published)
    assert report["max_position_difference_m"] == 0.0
    replay_estimates = (tmp_path / "replay" / "estimates.csv").read_text().splitlines()[1:]
    replayed_at = {float(row.split(",")[0]): row for row in replay_estimates}
    for t, (x, y) in published.items():
        row = replayed_at[t].split(",")
        assert math.hypot(float(row[1]) - x, float(row[2]) - y) == 0.0
