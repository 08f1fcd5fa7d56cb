"""The EvoLogics USBL driver against sim_vehicle's S2C emulator over TCP on 127.0.0.1 (a list as Zenoh)."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from collections.abc import Callable

import pytest

from drivers.usbl_evologics import EvologicsUsblDriver, UsblConfig, UsblCounts
from protocols import evologics_usbl, payloads
from protocols.acoustic import UsblPing, usbl_ping_key
from sim_vehicle.s2c_emulator import S2cEmulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(30)]


class Published:
    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.items.append((key, payload))

    def pings(self) -> list[UsblPing]:
        return [payloads.decode(p, UsblPing) for _, p in self.items]


def ping(k: int) -> UsblPing:
    tx = 1_700_000_000.0 + 10.0 * k
    return UsblPing(k % 3, 43.2 + 1e-4 * k, 5.3, 30.0, tx, tx + 0.3 + 0.01 * k, 0.5 - 0.1 * k, 0.1, 0.9)


async def until(driver: EvologicsUsblDriver, predicate: Callable[[UsblCounts], bool]) -> None:
    async with asyncio.timeout(5.0):
        await driver.wait_until(predicate)


@pytest.mark.asyncio
async def test_receptions_become_pings_and_a_drop_mid_line_loses_only_that_line() -> None:
    out = Published()
    async with S2cEmulator(clock_offset_s=100.0) as emulator:
        config = UsblConfig(host="127.0.0.1", port=emulator.port, vehicle_id="auv7", clock_offset_s=100.0,
                            backoff_initial_s=0.01, backoff_max_s=0.05)
        async with EvologicsUsblDriver(config, out) as driver:
            await emulator.wait_clients(1)
            emulator.send_ping(ping(0))
            emulator.send_raw(b"garbage line\r\nUSBLANGLES,1,2\r\n")
            emulator.send_ping(ping(1))
            await until(driver, lambda c: c.pings >= 2)
            await emulator.drop_clients(partial=b"RECVIM,40,2,1,ack,18")
            await emulator.wait_clients(2)
            emulator.send_ping(ping(2))
            await until(driver, lambda c: c.pings >= 3)
            counts = driver.counts
    assert [k for k, _ in out.items] == [usbl_ping_key("auv7")] * 3
    got = out.pings()
    for k, p in enumerate(got):
        want = ping(k)
        assert p.beacon_id == want.beacon_id and p.tx_time == pytest.approx(want.tx_time, abs=1e-6)
        assert p.rx_time == pytest.approx(want.rx_time, abs=1e-6)  # modem time + its offset
        assert p.azimuth == pytest.approx(want.azimuth, abs=1e-6)
    assert counts.dropped == {"malformed": 1, "wrong_type": 1}
    assert counts.partial_lines == 1 and counts.bytes_lost == len(b"RECVIM,40,2,1,ack,18")
    assert counts.connects == 2


def test_a_bad_flag_exits_2_naming_the_field() -> None:
    done = subprocess.run([sys.executable, "-m", "gateway.cli", "driver", "usbl-evologics", "--port", "70000"],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and "'usbl.port' (--port)" in done.stderr, done.stderr


def test_the_beacon_message_round_trips_through_the_modem_lines() -> None:
    line = evologics_usbl.encode_recvim(5, 1, evologics_usbl.beacon_message(3, 1, 10.0, 1.0, 2.0, 3.0))
    event = evologics_usbl.parse_line(line.rstrip(b"\r\n"))
    assert isinstance(event, evologics_usbl.RecvIm) and event.source == 5
