"""The offline planner: scenario in, plan out."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from gateway.nav.prediction import sample_path
from gateway.planning.beacons import place_calibration_points
from gateway.planning.lanes import plan_lanes
from gateway.planning.plan import Plan, PlannedBeacon, UsvWaypoint, Waypoint
from gateway.planning.scenario import Scenario
from gateway.planning.transit import shortest_path
from gateway.planning.usv_route import plan_usv_route

# Decimation of the stored predicted-error curve (the plan stays small).
PREDICTION_STORE_EVERY_S = 10.0


def make_plan(scenario: Scenario, seed: int = 0, d_max: float | None = None,
              use_beacons: bool = True) -> Plan:
    d_max = scenario.d_max_m if d_max is None else d_max
    frame = scenario.frame
    params = scenario.filter_params()
    direction, lanes = plan_lanes(scenario.target, scenario.obstacles, scenario.lane_spacing_m,
                                  scenario.obstacle_margin_m)
    if not lanes:
        raise ValueError(f"scenario {scenario.name}: the target area leaves no room for a lane")

    route: list[tuple[float, float, str]] = []
    for p in shortest_path(scenario.start, lanes[0].start, scenario.obstacles, scenario.obstacle_margin_m)[:-1]:
        route.append((p[0], p[1], "transit"))
    for i, lane in enumerate(lanes):
        if i > 0:  # join lanes without crossing obstacles
            link = shortest_path(lanes[i - 1].end, lane.start, scenario.obstacles, scenario.obstacle_margin_m)
            route.extend((p[0], p[1], "transit") for p in link[1:-1])
        route.append((lane.start[0], lane.start[1], "lane_start"))
        route.append((lane.end[0], lane.end[1], "lane_end"))
    for p in shortest_path(lanes[-1].end, scenario.end, scenario.obstacles, scenario.obstacle_margin_m)[1:]:
        route.append((p[0], p[1], "transit"))

    points = np.array([(x, y) for x, y, _ in route])
    path = sample_path(points, scenario.auv_speed_mps, scenario.filter_step_s)
    dz = scenario.beacon_depth_m - scenario.auv_depth_m
    walk = place_calibration_points(path, params, scenario.initial_covariance(), d_max, scenario.eta, dz)
    calib = walk.points if use_beacons else ()

    drops = [(c.x, c.y) for c in calib]
    # deadline in the AUV's clock; the USV's is shifted by the start delay found below
    auv_deadlines = [c.time_s - scenario.deadline_margin_s for c in calib]
    usv = plan_usv_route(scenario.usv_start, drops, auv_deadlines, scenario.obstacles,
                         scenario.obstacle_margin_m, scenario.usv_speed_mps)
    delay = max([0.0] + [usv.arrival_s[k] - auv_deadlines[k] for k in range(len(calib))])
    delay = math.ceil(delay)

    beacons = []
    for k, c in enumerate(calib):
        lat, lon = frame.to_geo(c.x, c.y)
        beacons.append(PlannedBeacon(
            beacon_id=k + 1, x=c.x, y=c.y, lat=lat, lon=lon, depth=scenario.beacon_depth_m,
            planned_time_s=c.time_s, deadline_s=auv_deadlines[k] + delay, usv_arrival_s=usv.arrival_s[k]))
    release_at = {idx: k + 1 for k, idx in enumerate(usv.drop_after)}
    usv_wps = tuple(UsvWaypoint(x, y, *frame.to_geo(x, y), release_at.get(i))
                    for i, (x, y) in enumerate(usv.points))

    keep = max(round(PREDICTION_STORE_EVERY_S / scenario.filter_step_s), 1)
    radius = walk.radius if use_beacons else walk.radius_no_fix
    return Plan(
        scenario=scenario.name, origin=(frame.lat0, frame.lon0), seed=seed, d_max_m=d_max,
        eta=scenario.eta, auv_speed_mps=scenario.auv_speed_mps, auv_depth_m=scenario.auv_depth_m,
        auv_start_heading_deg=scenario.start_heading_deg, usv_speed_mps=scenario.usv_speed_mps,
        auv_start_delay_s=float(delay), sweep_direction_deg=math.degrees(direction),
        lane_spacing_m=scenario.lane_spacing_m, swath_each_side_m=scenario.swath_each_side_m,
        target=tuple((float(x), float(y)) for x, y in scenario.target.exterior.coords[:-1]),
        obstacles=tuple(tuple((float(x), float(y)) for x, y in o.exterior.coords[:-1])
                        for o in scenario.obstacles),
        auv_route=tuple(Waypoint(x, y, *frame.to_geo(x, y), kind) for x, y, kind in route),
        beacons=tuple(beacons), usv_route=usv_wps,
        predicted_time_s=tuple(float(t) for t in path.time[::keep]),
        predicted_radius_m=tuple(float(r) for r in radius[::keep]),
        predicted_radius_no_fix_m=tuple(float(r) for r in walk.radius_no_fix[::keep]),
        filter_params=asdict(params),
        initial_position_sigma_m=scenario.initial_position_sigma_m,
        initial_heading_sigma_deg=scenario.initial_heading_sigma_deg,
    )
