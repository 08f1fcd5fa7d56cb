"""Zenoh key expressions and payloads of the acoustic links.

The acoustic channel is simulated over Zenoh, but the payloads are what real
hardware reports: a beacon announces its surveyed position and transmit time
(one-way travel time needs synchronised clocks), and the AUV's passive USBL
receiver reports what it heard. The AUV publishes nothing under
``acoustic/**``: it is receive-only, which is what keeps it covert.

Angles in the array frame: the USBL array is mounted with its x axis along
the bow and y to starboard, z down (body frame). ``azimuth`` is the bearing of
the beacon in that frame, clockwise from the bow, in (-pi, pi];
``elevation`` is the angle below the array's horizontal plane (positive when
the beacon is deeper than the array).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from protocols.payloads import require

BEACON_TX_ALL = "acoustic/beacon/*/tx"
ACOUSTIC_ALL = "acoustic/**"


def beacon_tx_key(beacon_id: int) -> str:
    return f"acoustic/beacon/{beacon_id}/tx"


def usbl_ping_key(vehicle_id: str) -> str:
    return f"auv/{vehicle_id}/usbl/ping"


def beacon_deployed_key(vehicle_id: str) -> str:
    return f"usv/{vehicle_id}/beacon/deployed"


BEACON_DEPLOYED_ALL = "usv/*/beacon/deployed"


def _check_position(lat: float, lon: float, depth: float) -> None:
    require(-90.0 <= lat <= 90.0, f"latitude {lat} outside [-90, 90]")
    require(-180.0 <= lon <= 180.0, f"longitude {lon} outside [-180, 180]")
    require(-50.0 <= depth <= 11_000.0, f"depth {depth} m outside [-50, 11000]")


@dataclass(frozen=True, slots=True)
class BeaconTx:
    """One transmission of a deployed beacon."""

    SCHEMA: ClassVar[str] = "auvgw.beacon_tx/1"
    beacon_id: int
    lat: float
    lon: float
    depth: float
    tx_time: float
    seq: int

    def __post_init__(self) -> None:
        _check_position(self.lat, self.lon, self.depth)
        require(self.beacon_id >= 0, f"beacon_id {self.beacon_id} is negative")


@dataclass(frozen=True, slots=True)
class UsblPing:
    """What the passive USBL receiver made of one beacon transmission.

    ``rx_time - tx_time`` is the one-way travel time, hence the slant range.
    The time of validity of the fix is ``rx_time``.
    """

    SCHEMA: ClassVar[str] = "auvgw.usbl_ping/1"
    beacon_id: int
    beacon_lat: float
    beacon_lon: float
    beacon_depth: float
    tx_time: float
    rx_time: float
    azimuth: float
    elevation: float
    quality: float

    def __post_init__(self) -> None:
        _check_position(self.beacon_lat, self.beacon_lon, self.beacon_depth)
        owtt = self.rx_time - self.tx_time
        require(0.0 < owtt < 20.0, f"one-way travel time {owtt:.4f} s outside (0, 20)")
        require(-math.pi <= self.azimuth <= math.pi, f"azimuth {self.azimuth} outside [-pi, pi]")
        half = math.pi / 2
        require(-half <= self.elevation <= half, f"elevation {self.elevation} outside [-pi/2, pi/2]")
        require(0.0 <= self.quality <= 1.0, f"quality {self.quality} outside [0, 1]")


@dataclass(frozen=True, slots=True)
class BeaconDeployed:
    """The USV released a beacon; position is where it settled."""

    SCHEMA: ClassVar[str] = "auvgw.beacon_deployed/1"
    beacon_id: int
    lat: float
    lon: float
    depth: float
    time: float

    def __post_init__(self) -> None:
        _check_position(self.lat, self.lon, self.depth)
