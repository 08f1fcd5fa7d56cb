"""The A50 driver against sim_vehicle's A50 emulator over real TCP sockets on 127.0.0.1.

The driver's frames go to a list (its CAN sink); no multicast, so no namespace needed.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.dvl_a50 import A50Config, A50Driver
from protocols import dvl_a50
from protocols.can_frames import DVL_STATUS_ID, DVL_VELOCITY_ID, DvlStatus, DvlVelocity, decode
from sim_vehicle.a50_emulator import A50Emulator

pytestmark = [pytest.mark.integration, pytest.mark.timeout(30)]
async_test = pytest.mark.asyncio

T0_US = 1_700_000_000_000_000
WAIT_S = 5.0


class Sink:
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def send(self, arbitration_id: int, data: bytes) -> None:
        self.frames.append((arbitration_id, data))

    def velocities(self) -> list[DvlVelocity]:
        out = [decode(i, d) for i, d in self.frames if i == DVL_VELOCITY_ID]
        return [v for v in out if isinstance(v, DvlVelocity)]


def report(k: int, valid: bool = True) -> dvl_a50.VelocityReport:
    cov = ((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-4))
    tov = T0_US + k * 200_000
    return dvl_a50.VelocityReport(0.8 if valid else 0.0, 0.01, 0.0, 0.01, cov, 20.0, valid, 0, tov, tov + 30_000)


def config(port: int) -> A50Config:
    return A50Config(host="127.0.0.1", port=port, period_s=0.2, epoch_unix_s=T0_US / 1e6,
                     backoff_initial_s=0.01, backoff_max_s=0.05, jump_tolerance_s=3600.0)


async def until(driver: A50Driver, predicate: object) -> None:
    assert callable(predicate)
    async with asyncio.timeout(WAIT_S):
        await driver.wait_until(predicate)


@async_test
async def test_reports_become_frames_and_get_config_is_answered() -> None:
    sink = Sink()
    async with A50Emulator() as emulator, A50Driver(config(emulator.port), sink) as driver:
        await until(driver, lambda c: c.responses >= 1)  # get_config answered: the link is up both ways
        assert driver.dvl_config["speed_of_sound"] == 1475
        for k in range(5):
            emulator.send_report(report(k))
        emulator.send_ping(DvlVelocity(0.5, 0.0, 0.0, True, True, 0), DvlStatus(0.02, None, 0), T0_US + 5 * 200_000)
        await until(driver, lambda c: c.pings >= 6)
    velocities = sink.velocities()
    assert [v.sample_count for v in velocities] == [0, 1, 2, 3, 4, 5]
    assert all(v.usable for v in velocities) and velocities[0].vx == pytest.approx(0.8)
    statuses = [decode(i, d) for i, d in sink.frames if i == DVL_STATUS_ID]
    assert [s.sample_count for s in statuses] == [0, 1, 2, 3, 4, 5]
    assert isinstance(statuses[5], DvlStatus) and statuses[5].altitude is None
    assert [i for i, _ in sink.frames[:2]] == [DVL_VELOCITY_ID, DVL_STATUS_ID]  # status after its velocity


@async_test
async def test_garbage_truncated_invalid_and_a_clock_jump_are_counted_and_never_fused() -> None:
    sink = Sink()
    cfg = config(0)
    async with A50Emulator() as emulator:
        cfg = A50Config(**{**vars(cfg), "port": emulator.port, "jump_tolerance_s": 2.0})
        async with A50Driver(cfg, sink) as driver:
            await until(driver, lambda c: c.responses >= 1)
            emulator.send_report(report(0))
            emulator.send_raw(b"this is not json\n")
            emulator.send_raw(dvl_a50.encode_velocity(report(1))[:40] + b"\n")  # truncated line
            emulator.send_raw(b"{\"type\": \"pressure\", \"value\": 1}\n")
            emulator.send_report(report(2, valid=False))
            emulator.send_report(dvl_a50.VelocityReport(**{**_fields(report(3)),
                                                           "time_of_validity_us": T0_US + 3_600_000_000}))
            emulator.send_report(report(4))  # back on the old clock: a jump again
            emulator.send_report(report(5))
            await until(driver, lambda c: c.lines >= 8)
            counts = driver.counts
    assert counts.dropped == {"malformed": 2, "wrong_type": 1, "clock_jump": 2}
    assert counts.invalid == 1 and counts.pings == 3
    velocities = sink.velocities()
    assert [v.sample_count for v in velocities] == [0, 2, 5]
    invalid = velocities[1]
    assert not invalid.usable and not invalid.bottom_lock  # a missing measurement, not zero velocity
    assert [v.usable for v in velocities] == [True, False, True]


def _fields(r: dvl_a50.VelocityReport) -> dict[str, object]:
    return {name: getattr(r, name) for name in r.__slots__}  # type: ignore[attr-defined]


@async_test
async def test_reconnect_after_the_link_drops_mid_line_loses_only_the_line_in_flight() -> None:
    sink = Sink()
    async with A50Emulator() as emulator, A50Driver(config(emulator.port), sink) as driver:
        await until(driver, lambda c: c.responses >= 1)
        for k in range(3):
            emulator.send_report(report(k))
        await until(driver, lambda c: c.pings >= 3)
        in_flight = dvl_a50.encode_velocity(report(3))
        await emulator.drop_clients(partial=in_flight[: len(in_flight) // 2])
        await until(driver, lambda c: c.connects >= 2 and c.responses >= 2)
        for k in range(4, 7):
            emulator.send_report(report(k))
        await until(driver, lambda c: c.pings >= 6)
        counts = driver.counts
    assert counts.disconnects >= 1 and counts.partial_lines == 1
    assert counts.bytes_lost == len(in_flight) // 2
    assert counts.dropped == {}  # the half line is lost in flight, not parsed as garbage
    assert [v.sample_count for v in sink.velocities()] == [0, 1, 2, 4, 5, 6]


@async_test
async def test_the_driver_backs_off_while_nothing_listens() -> None:
    async with A50Emulator() as emulator:
        port = emulator.port
    # the port is free now: nothing accepts
    sink = Sink()
    cfg = A50Config(host="127.0.0.1", port=port, backoff_initial_s=0.01, backoff_max_s=0.04)
    async with A50Driver(cfg, sink) as driver:
        await until(driver, lambda c: c.connect_failures >= 4)
    assert driver.counts.connects == 0 and sink.frames == []


@pytest.mark.parametrize("flags, field", [
    (["--port", "0"], "'dvl.port' (--port)"),
    (["--port", "many"], "--port"),
    (["--period-ms", "0"], "'dvl.period_s' (--period-ms)"),
])
def test_bad_flags_exit_2_naming_the_field(flags: list[str], field: str) -> None:
    done = subprocess.run([sys.executable, "-m", "gateway.cli", "driver", "dvl-a50", *flags],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2, done.stderr
    assert field in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_a_bad_config_file_names_the_field(tmp_path: Path) -> None:
    path = tmp_path / "a50.toml"
    path.write_text("version = 1\n[dvl]\nhost = \"127.0.0.1\"\nperiod = 0.2\n")
    done = subprocess.run([sys.executable, "-m", "gateway.cli", "driver", "dvl-a50", "--config", str(path)],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and "dvl.period" in done.stderr, done.stderr
