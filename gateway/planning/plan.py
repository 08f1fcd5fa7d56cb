"""The plan: everything the gateway and the exports need, as one JSON document.

``plan.json`` is the contract between the offline planner and the online
gateway: the AUV route (lanes and transits, local metres and WGS84), the
obstacles, the beacons with their planned time and deadline, the USV route
with its drop points, the predicted error along the path and the timing
(how long the USV leads the AUV).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gateway.nav.filter import FilterParams
from protocols.settings import SettingsError

PLAN_SCHEMA = "auvgw.plan/1"

Point2 = tuple[float, float]


class PlanError(SettingsError):
    pass


SWEEP_FROM = ("lane_start", "lane")
SWEEP_TO = ("lane", "lane_end")


def is_swept(from_kind: str, to_kind: str) -> bool:
    """Whether the sonar sweeps the leg between waypoints of these kinds: from a lane's
    start (or a point inside it) to a point inside it (or its end). The one rule."""
    return from_kind in SWEEP_FROM and to_kind in SWEEP_TO


@dataclass(frozen=True)
class Waypoint:
    x: float
    y: float
    lat: float
    lon: float
    kind: str  # "transit" | "lane_start" | "lane" | "lane_end": the sonar sweeps from a start to its end


@dataclass(frozen=True)
class PlannedBeacon:
    beacon_id: int  # also the USV's release slot
    x: float
    y: float
    lat: float
    lon: float
    depth: float
    planned_time_s: float  # AUV expected at the calibration point, s from the AUV's start
    deadline_s: float  # latest drop, s from the USV's start
    usv_arrival_s: float  # planned drop, s from the USV's start


@dataclass(frozen=True)
class UsvWaypoint:
    x: float
    y: float
    lat: float
    lon: float
    release_beacon: int | None  # release this beacon on arrival


@dataclass(frozen=True)
class Plan:
    scenario: str
    origin: tuple[float, float]
    seed: int
    d_max_m: float
    eta: float
    auv_speed_mps: float
    auv_depth_m: float
    auv_start_heading_deg: float
    usv_speed_mps: float
    auv_start_delay_s: float  # AUV starts this long after the USV
    sweep_direction_deg: float
    lane_spacing_m: float
    swath_each_side_m: float
    target: tuple[Point2, ...]
    obstacles: tuple[tuple[Point2, ...], ...]
    auv_route: tuple[Waypoint, ...]
    beacons: tuple[PlannedBeacon, ...]
    usv_route: tuple[UsvWaypoint, ...]
    predicted_time_s: tuple[float, ...]
    predicted_radius_m: tuple[float, ...]
    predicted_radius_no_fix_m: tuple[float, ...]
    filter_params: dict[str, Any] = field(default_factory=dict)
    initial_position_sigma_m: float = 2.0
    initial_heading_sigma_deg: float = 10.0
    # share of the AUV's lanes an observer of the beacons and the USV reconstructs
    # (gateway.planning.concealment), and the same for the naive plan
    concealment_score: float = 0.0
    naive_concealment_score: float = 0.0
    concealment_by_reconstruction: dict[str, float] = field(default_factory=dict)
    # the scenario's sensor grades (planning.scenario.SensorGrades), for simulations of the plan
    sensor_grades: dict[str, float] = field(default_factory=dict)
    # the predicted error at which the plan calibrates: eta * d_max, or less when the coverage asks
    calibration_threshold_m: float = 0.0

    @property
    def path_length_m(self) -> float:
        pts = [(w.x, w.y) for w in self.auv_route]
        return float(sum(math.dist(a, b) for a, b in itertools.pairwise(pts)))

    def route_runs(self) -> list[tuple[str, list[Waypoint]]]:
        """The AUV route as alternating runs: ``("lane", ...)`` swept from a
        ``lane_start`` to its ``lane_end``, ``("transit", ...)`` between them."""
        runs: list[tuple[str, list[Waypoint]]] = []
        for a, b in itertools.pairwise(self.auv_route):
            kind = "lane" if is_swept(a.kind, b.kind) else "transit"
            if runs and runs[-1][0] == kind:
                runs[-1][1].append(b)
            else:
                runs.append((kind, [a, b]))
        return runs

    def swept_legs(self) -> list[tuple[Waypoint, Waypoint]]:
        """The legs of the AUV route with the sonar sweeping (lanes and contour passes)."""
        return [(a, b) for a, b in itertools.pairwise(self.auv_route) if is_swept(a.kind, b.kind)]

    @property
    def duration_s(self) -> float:
        return self.auv_start_delay_s + self.path_length_m / self.auv_speed_mps

    def to_json(self) -> str:
        return json.dumps({"schema": PLAN_SCHEMA, **asdict(self)}, indent=1)

    def write(self, path: Path) -> None:
        path.write_text(self.to_json())

    @classmethod
    def read(cls, path: Path) -> Plan:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise PlanError(f"cannot read plan {path}: {exc}") from None
        if not isinstance(data, dict) or data.pop("schema", None) != PLAN_SCHEMA:
            raise PlanError(f"{path}: not a {PLAN_SCHEMA} document")
        if not isinstance(data.get("filter_params"), dict):
            raise PlanError(f"{path}: field 'filter_params' is missing or not an object")
        FilterParams.from_dict(data["filter_params"], str(path), "filter_params", PlanError)
        try:
            return cls(
                **{k: v for k, v in data.items() if k not in {
                    "target", "obstacles", "auv_route", "beacons", "usv_route", "origin",
                    "predicted_time_s", "predicted_radius_m", "predicted_radius_no_fix_m"}},
                origin=tuple(data["origin"]),
                target=tuple(tuple(p) for p in data["target"]),
                obstacles=tuple(tuple(tuple(p) for p in o) for o in data["obstacles"]),
                auv_route=tuple(Waypoint(**w) for w in data["auv_route"]),
                beacons=tuple(PlannedBeacon(**b) for b in data["beacons"]),
                usv_route=tuple(UsvWaypoint(**w) for w in data["usv_route"]),
                predicted_time_s=tuple(data["predicted_time_s"]),
                predicted_radius_m=tuple(data["predicted_radius_m"]),
                predicted_radius_no_fix_m=tuple(data["predicted_radius_no_fix_m"]),
            )
        except (KeyError, TypeError) as exc:
            raise PlanError(f"{path}: malformed plan ({exc})") from None
