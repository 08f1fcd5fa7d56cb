"""Zenoh key expressions and payloads of the gateway's outputs and of simulator truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from protocols.payloads import require

STATUS_KEY = "gateway/status"


def nav_key(vehicle_id: str) -> str:
    return f"gateway/{vehicle_id}/nav"


def truth_key(vehicle_id: str) -> str:
    """Simulator truth, for evaluation only: the gateway never subscribes to it."""
    return f"sim/truth/{vehicle_id}"


@dataclass(frozen=True, slots=True)
class NavEstimate:
    """The gateway's fused estimate. ``covariance`` is row-major 3x3 over (x, y, theta)."""

    SCHEMA: ClassVar[str] = "auvgw.nav/1"
    time: float
    x: float
    y: float
    theta: float
    covariance: tuple[float, ...]
    lat: float
    lon: float
    depth: float
    compass_bias: float  # estimated compass bias (rad)
    health: str

    def __post_init__(self) -> None:
        require(len(self.covariance) == 9, f"covariance has {len(self.covariance)} values, not 9")
        require(-math.pi <= self.theta <= math.pi, f"theta {self.theta} outside [-pi, pi]")


@dataclass(frozen=True, slots=True)
class GatewayStatus:
    SCHEMA: ClassVar[str] = "auvgw.status/1"
    time: float
    counters: dict[str, int | float | str | bool] = field(default_factory=dict)
    links: dict[str, int | float | str | bool] = field(default_factory=dict)
    mission: dict[str, int | float | str | bool] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Truth:
    """True pose of a simulated vehicle in the local NED frame."""

    SCHEMA: ClassVar[str] = "auvgw.truth/1"
    time: float
    x: float
    y: float
    depth: float
    theta: float
    speed: float
    compass_bias: float  # the simulated compass's bias at that time (rad)


def lockstep_key(name: str) -> str:
    """A lockstep participant's progress (simulation only: ``links.clock.LockstepClock``)."""
    return f"sim/lockstep/{name}"


LOCKSTEP_ALL = "sim/lockstep/*"


@dataclass(frozen=True, slots=True)
class LockstepProgress:
    """How far (mission time) a lockstep participant has done its work."""

    SCHEMA: ClassVar[str] = "auvgw.lockstep/1"
    progress: float
