"""The plan as MAVLink missions, the way ArduSub and ArduPilot Rover fly them.

Item 0 is home (ArduPilot's convention; it is not flown). AUV items are
MAV_CMD_NAV_WAYPOINT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT with altitude
``-depth`` (ArduSub skips nav items with positive altitude or another
frame). USV items are waypoints along its route, with MAV_CMD_DO_GRIPPER
(param1 = beacon slot, param2 = 0 release) right after each drop point.
"""

from __future__ import annotations

import dataclasses

from gateway.planning.plan import Plan
from protocols.mavlink_codec import mavlink
from protocols.mission import MissionItem

AUV_ACCEPTANCE_M = 10.0
USV_ACCEPTANCE_M = 5.0


def _nav(seq: int, lat: float, lon: float, alt: float, acceptance: float, frame: int) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=mavlink.MAV_CMD_NAV_WAYPOINT, current=0,
                       autocontinue=1, param1=0.0, param2=acceptance, param3=0.0, param4=0.0,
                       x=round(lat * 1e7), y=round(lon * 1e7), z=alt)


def _home(lat: float, lon: float) -> MissionItem:
    return dataclasses.replace(_nav(0, lat, lon, 0.0, 0.0, mavlink.MAV_FRAME_GLOBAL), current=1)


def auv_mission(plan: Plan) -> list[MissionItem]:
    start = plan.auv_route[0]
    items = [_home(start.lat, start.lon)]
    for w in plan.auv_route[1:]:
        items.append(_nav(len(items), w.lat, w.lon, -plan.auv_depth_m, AUV_ACCEPTANCE_M,
                          mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
    return items


def usv_mission(plan: Plan) -> list[MissionItem]:
    start = plan.usv_route[0]
    items = [_home(start.lat, start.lon)]
    for w in plan.usv_route[1:]:
        items.append(_nav(len(items), w.lat, w.lon, 0.0, USV_ACCEPTANCE_M,
                          mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
        if w.release_beacon is not None:
            items.append(MissionItem(
                seq=len(items), frame=mavlink.MAV_FRAME_MISSION, command=mavlink.MAV_CMD_DO_GRIPPER,
                current=0, autocontinue=1, param1=float(w.release_beacon), param2=float(mavlink.GRIPPER_ACTION_RELEASE),
                param3=0.0, param4=0.0, x=0, y=0, z=0.0))
    return items
