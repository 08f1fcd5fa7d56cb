"""The GPS_INPUT the autopilot gets from the gateway, decoded from the wire (issue 16).

No test read the nav feed before: a flipped yaw or a wrong accuracy reached
the autopilot unseen. Here a real ``Gateway`` (planned quick scenario, parsed
config) publishes filter states into fake ports; each message is encoded and
decoded by pymavlink and checked against the state it came from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from gateway.config import CONFIG_VERSION, parse_config
from gateway.nav.filter import NavState
from gateway.nav.fusion import Fusion
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from gateway.service import Gateway
from links.clock import ClockConfig
from protocols.mavlink_codec import MavlinkCodec, mavlink

DEPTH_M = 42.0


@dataclass
class _Capture:
    """Stands in for the Zenoh port and the AUV's MAVLink link: keeps what is sent."""

    sent: list[Any] = field(default_factory=list)

    def put(self, key: str, payload: bytes) -> None:
        self.sent.append((key, payload))

    def send(self, msg: Any) -> None:
        self.sent.append(msg)


@pytest.fixture(scope="module")
def gateway() -> Gateway:
    scenario = load_scenario("quick")
    plan = make_plan(scenario, seed=0, use_beacons=False)
    config = parse_config({"version": CONFIG_VERSION, "vehicle_id": "auv1", "plan": "plan.json"})
    return Gateway(config, plan, ClockConfig(t0=0.0))


def _published(gw: Gateway, state: NavState) -> Any:
    """The GPS_INPUT ``gw`` sends for ``state``, through the codec and back."""
    link, port = _Capture(), _Capture()
    gw._auv_link, gw._zenoh = link, port  # type: ignore[assignment]
    fusion = Fusion(state.x, state.y, state.theta, gw.nav.params, state.time)
    fusion.depth = DEPTH_M
    gw.nav.fusion = fusion
    gw._publish_nav(state)
    (msg,) = link.sent
    assert len(port.sent) == 1  # and the estimate went to Zenoh
    tx, rx = MavlinkCodec(1, 191), MavlinkCodec(255, 190)
    (decoded,) = rx.decode(tx.encode(msg))
    assert decoded.get_type() == "GPS_INPUT"
    return decoded


def _state(x: float, y: float, theta: float, cov_xy: np.ndarray, t: float = 123.5) -> NavState:
    cov = np.diag([0.0, 0.0, math.radians(2.0) ** 2, 1e-4, 1e-6])
    cov[:2, :2] = cov_xy
    return NavState(t, x, y, theta, 0.0, 0.0, cov)


@pytest.mark.parametrize(("theta", "yaw_cdeg"), [
    (0.0, 36000),  # north is 36000: 0 means "no yaw" to ArduPilot
    (math.pi / 2, 9000),  # east
    (-math.pi / 2, 27000),  # west
    (math.radians(30.0), 3000),
    (math.radians(-30.0), 33000),
    (math.pi, 18000)])
def test_gps_input_yaw_is_the_heading_clockwise_from_north(gateway: Gateway, theta: float, yaw_cdeg: int) -> None:
    msg = _published(gateway, _state(100.0, -50.0, theta, np.eye(2)))
    assert msg.yaw == yaw_cdeg


def test_a_vehicle_running_east_reports_yaw_east_and_its_position(gateway: Gateway) -> None:
    """Two states one step apart along +y (east in the local frame): the feed's positions move
    east and its yaw says east, the direction the positions moved."""
    a = _published(gateway, _state(200.0, 300.0, math.pi / 2, np.eye(2), t=10.0))
    b = _published(gateway, _state(200.0, 310.0, math.pi / 2, np.eye(2), t=11.0))
    frame = gateway.frame
    pa = frame.to_local(a.lat / 1e7, a.lon / 1e7)
    pb = frame.to_local(b.lat / 1e7, b.lon / 1e7)
    assert pa == pytest.approx((200.0, 300.0), abs=0.02)  # 1e-7 deg is 1.1 cm
    assert pb == pytest.approx((200.0, 310.0), abs=0.02)
    moved = math.degrees(math.atan2(pb[1] - pa[1], pb[0] - pa[0])) % 360.0
    assert b.yaw / 100.0 == pytest.approx(moved, abs=0.5)
    assert (a.time_usec, b.time_usec) == (10_000_000, 11_000_000)
    assert a.alt == pytest.approx(-DEPTH_M)
    assert a.fix_type == 3


def test_gps_input_accuracy_is_the_largest_position_sigma(gateway: Gateway) -> None:
    # sigma 3 m north, 12 m east, correlated: the largest eigenvalue's root, not either axis
    cov = np.array([[9.0, 6.0], [6.0, 144.0]])
    msg = _published(gateway, _state(0.0, 0.0, 0.3, cov))
    assert msg.horiz_accuracy == pytest.approx(math.sqrt(np.linalg.eigvalsh(cov)[-1]), rel=1e-6)
    assert msg.horiz_accuracy > 12.0
    ignored = msg.ignore_flags
    assert not ignored & mavlink.GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY  # the autopilot uses it
    assert ignored & mavlink.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ  # no velocity is claimed
