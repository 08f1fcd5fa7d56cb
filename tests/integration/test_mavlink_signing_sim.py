"""A signed simulator process refuses what is not signed with its key (sim_vehicle, sim_usv).

Each simulator runs as its own process with a ``key_file``, its MAVLink on a
real UDP socket. An unsigned COMMAND_LONG (arm), the same signed with
another key, and a replay of a signed arm it already accepted all leave it
disarmed, as its own heartbeat says, and are counted in its summary by
reason; an intruder is not even answered. Between attacks a correctly
signed request gets its COMMAND_ACK, which orders the check (on loopback the
vehicle handles datagrams in arrival order), and a correctly signed arm is
obeyed: the refusals are the key's doing, not a deaf vehicle.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest

from gateway.launcher import ManagedProcess, spawn
from links.mavlink_link import MavlinkLink
from links.security import new_signing_key, write_secret
from links.vehicle_client import VehicleClient, heartbeat_message
from protocols.mavlink_codec import MavlinkCodec, MavlinkSigning, mavlink, parse_signing_key
from protocols.settings import dumps_toml

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

HEARTBEAT_TIMEOUT_S = 10.0
BASE: dict[str, dict[str, Any]] = {
    "sim_vehicle": {"version": 1, "system_id": 1, "mavlink_url": "udpin:127.0.0.1:0", "origin": [43.2, 5.3],
                    "depth_m": 30.0, "can": {"interface": "virtual", "channel": "signing-test"},
                    "usbl": {"d_max_m": 120.0}},
    "sim_usv": {"version": 1, "system_id": 2, "mavlink_url": "udpin:127.0.0.1:0", "origin": [43.2, 5.3],
                "water_depth_m": 60.0},
}
GCS, INTRUDER, RECORDED = (250, 190), (251, 190), (252, 190)


@asynccontextmanager
async def signed_simulator(name: str, tmp: Path) -> AsyncIterator[tuple[ManagedProcess, int, bytes]]:
    key_file = write_secret(tmp / "vehicle.key", new_signing_key())
    config = tmp / f"{name}.toml"
    config.write_text(dumps_toml({**BASE[name], "key_file": key_file.name}))
    proc = await spawn(name, ["-m", name, "--config", str(config), "--t0", repr(time.time())], tmp)
    try:
        ready = await proc.wait_ready()
        yield proc, int(ready["mavlink_port"]), parse_signing_key(key_file.read_text())
    finally:
        await proc.stop()


def signed_codec(ids: tuple[int, int], key: bytes) -> MavlinkCodec:
    codec = MavlinkCodec(*ids, signing=MavlinkSigning(key))
    codec.set_time(time.time())
    return codec


def arm(system_id: int, value: float = 1.0) -> Any:
    return mavlink.MAVLink_command_long_message(system_id, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, value,
                                                0, 0, 0, 0, 0, 0)


async def armed(client: VehicleClient) -> bool:
    """The vehicle's own word, after everything sent so far was handled (a signed request answered)."""
    await client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    heartbeat = await client.wait_heartbeat(HEARTBEAT_TIMEOUT_S)
    return bool(heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


@pytest.mark.parametrize("name", ["sim_vehicle", "sim_usv"])
async def test_a_signed_simulator_obeys_only_its_key(name: str, tmp_path: Path) -> None:
    async with signed_simulator(name, tmp_path) as (proc, port, key):
        system_id = BASE[name]["system_id"]
        target = ("127.0.0.1", port)
        async with (MavlinkLink(f"udpout:127.0.0.1:{port}", signed_codec(GCS, key)) as gcs,
                    MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkCodec(*INTRUDER)) as intruder):
            client = VehicleClient(gcs, system_id, 1, name)
            waiter = asyncio.ensure_future(client.wait_heartbeat(HEARTBEAT_TIMEOUT_S))
            await asyncio.sleep(0)  # its listener is registered before anything can arrive
            gcs.send(heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID))
            first = await waiter
            assert first.get_signed() and not first.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED

            # 1. unsigned, and signed with another key: refused, and the intruder is not answered
            wrong_key = MavlinkCodec(*INTRUDER, signing=MavlinkSigning(bytes(range(7, 39))))
            intruder_heard = intruder.listen()
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                for _ in range(3):
                    intruder.send(arm(system_id))
                    wrong_key.set_time(time.time())
                    raw.sendto(wrong_key.encode(arm(system_id)), target)
                assert not await armed(client)
                assert intruder_heard.queue.empty()  # nothing, not even a heartbeat

                # 2. the key's own arm is obeyed; a recording of it, replayed after a disarm, is not
                recorded = signed_codec(RECORDED, key).encode(arm(system_id))
                raw.sendto(recorded, target)
                assert await armed(client)
                await client.disarm()
                raw.sendto(recorded, target)
                assert not await armed(client)
    summary = proc.summary
    assert summary is not None
    counts = summary["signing"]
    assert counts["unsigned_rejected"] >= 3 and counts["bad_signature"] == 3 and counts["replayed"] == 1
    assert counts["signed_accepted"] >= 5
