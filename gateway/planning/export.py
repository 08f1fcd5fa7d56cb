"""The plan in the formats other tools read.

* QGroundControl ``.plan`` JSON (version 1, mission version 2) for the AUV and
  the USV: home as ``plannedHomePosition``, every other mission item as a
  ``SimpleItem`` with the item's own frame and command.
* ``QGC WPL 110`` text, the waypoint format of QGroundControl and MAVProxy:
  one item a line, item 0 home, the exact items the gateway uploads (so a WPL
  file uploads and downloads back identical).
* GeoJSON (WGS84, ``[lon, lat]``) of the target, obstacles, lanes, transits,
  beacons and the USV route, for GIS tools.
* A PNG map of the whole plan with the predicted error along the path.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from gateway.planning.missions import auv_mission, usv_mission
from gateway.planning.plan import Plan
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import mavlink
from protocols.mission import MissionItem

WPL_HEADER = "QGC WPL 110"
FIRMWARE_ARDUPILOT = 3


class ExportError(ValueError):
    pass


def qgc_plan(items: list[MissionItem], vehicle_type: int, cruise_speed: float) -> dict[str, Any]:
    """A QGroundControl plan document; ``items[0]`` is home."""
    home, rest = items[0], items[1:]
    return {
        "fileType": "Plan",
        "groundStation": "auvgw",
        "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE_ARDUPILOT,
            "vehicleType": vehicle_type,
            "cruiseSpeed": cruise_speed,
            "hoverSpeed": 0,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [home.x / 1e7, home.y / 1e7, home.z],
            "items": [{
                "type": "SimpleItem", "doJumpId": k + 1, "autoContinue": bool(item.autocontinue),
                "command": item.command, "frame": item.frame,
                "params": [item.param1, item.param2, item.param3, item.param4,
                           item.x / 1e7, item.y / 1e7, item.z],
            } for k, item in enumerate(rest)],
        },
    }


def wpl(items: list[MissionItem]) -> str:
    lines = [WPL_HEADER]
    for item in items:
        fields = [item.seq, item.current, item.frame, item.command, item.param1, item.param2, item.param3,
                  item.param4, f"{item.x / 1e7:.7f}", f"{item.y / 1e7:.7f}", item.z, item.autocontinue]
        lines.append("\t".join(str(f) for f in fields))
    return "\n".join(lines) + "\n"


def read_wpl(text: str, source: str = "waypoints") -> list[MissionItem]:
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines or lines[0].strip() != WPL_HEADER:
        raise ExportError(f"{source}: first line must be {WPL_HEADER!r}")
    items = []
    for n, line in enumerate(lines[1:], start=2):
        f = line.split("\t") if "\t" in line else line.split()
        if len(f) != 12:
            raise ExportError(f"{source} line {n}: expected 12 fields, got {len(f)}")
        try:
            items.append(MissionItem(
                seq=int(f[0]), current=int(f[1]), frame=int(f[2]), command=int(f[3]),
                param1=float(f[4]), param2=float(f[5]), param3=float(f[6]), param4=float(f[7]),
                x=round(float(f[8]) * 1e7), y=round(float(f[9]) * 1e7), z=float(f[10]),
                autocontinue=int(f[11])))
        except ValueError as exc:
            raise ExportError(f"{source} line {n}: {exc}") from None
    if [i.seq for i in items] != list(range(len(items))):
        raise ExportError(f"{source}: items must be numbered 0, 1, 2, ... in order")
    return items


def geojson(plan: Plan) -> dict[str, Any]:
    frame = LocalFrame(*plan.origin)

    def ll(points: Any) -> list[list[float]]:
        return [[lon, lat] for lat, lon in (frame.to_geo(x, y) for x, y in points)]

    def ring(points: Any) -> list[list[float]]:
        coords = ll(points)
        return coords + coords[:1]

    features: list[dict[str, Any]] = [
        {"type": "Feature", "properties": {"kind": "target"},
         "geometry": {"type": "Polygon", "coordinates": [ring(plan.target)]}}]
    features += [{"type": "Feature", "properties": {"kind": "obstacle", "index": i},
                  "geometry": {"type": "Polygon", "coordinates": [ring(o)]}} for i, o in enumerate(plan.obstacles)]
    lane = 0
    for kind, run in plan.route_runs():
        props: dict[str, Any] = {"kind": kind}
        if kind == "lane":
            lane += 1
            props["lane"] = lane
        features.append({"type": "Feature", "properties": props, "geometry": {
            "type": "LineString", "coordinates": [[w.lon, w.lat] for w in run]}})
    features += [{"type": "Feature", "properties": {
        "kind": "beacon", "beacon_id": b.beacon_id, "depth_m": b.depth, "planned_time_s": b.planned_time_s,
        "deadline_s": b.deadline_s, "usv_arrival_s": b.usv_arrival_s, "range_m": plan.d_max_m},
        "geometry": {"type": "Point", "coordinates": [b.lon, b.lat]}} for b in plan.beacons]
    features.append({"type": "Feature", "properties": {"kind": "usv_route"}, "geometry": {
        "type": "LineString", "coordinates": [[w.lon, w.lat] for w in plan.usv_route]}})
    return {"type": "FeatureCollection", "features": features}


def draw_plan_map(ax: Any, plan: Plan, routes: bool = True) -> None:
    """The plan on a map (east right, north up): area, obstacles, routes, beacons and their range."""
    from matplotlib.patches import Circle

    tx, ty = zip(*plan.target, strict=True)
    ax.fill([*ty, ty[0]], [*tx, tx[0]], color="#dde8f0", label="target area")
    for obstacle in plan.obstacles:
        ox, oy = zip(*obstacle, strict=True)
        ax.fill([*oy, oy[0]], [*ox, ox[0]], color="#888888")
    if routes:
        ax.plot([w.y for w in plan.auv_route], [w.x for w in plan.auv_route], color="#1f77b4", lw=1,
                label="AUV route")
        ax.plot([w.y for w in plan.usv_route], [w.x for w in plan.usv_route], color="#2ca02c", lw=1, ls="--",
                label="USV route")
    for i, b in enumerate(plan.beacons):
        ax.plot(b.y, b.x, "k^", ms=7, label="beacon" if i == 0 else None)
        ax.add_patch(Circle((b.y, b.x), plan.d_max_m, fill=False, ls=":"))
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def plot_plan(plan: Plan, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, err) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.2, 1]})
    draw_plan_map(ax, plan)
    ax.set_title(f"{plan.scenario}: {plan.path_length_m / 1000:.1f} km, {len(plan.beacons)} beacons, "
                 f"d_max {plan.d_max_m:.0f} m")
    ax.legend(fontsize=8, loc="best")
    t = [v / 60 for v in plan.predicted_time_s]
    err.plot(t, plan.predicted_radius_no_fix_m, color="#d62728", label="without beacons")
    err.plot(t, plan.predicted_radius_m, color="#1f77b4", label="with the planned beacons")
    err.axhline(plan.calibration_threshold_m, color="k", ls=":", label=f"V_max = {plan.calibration_threshold_m:.0f} m")
    for b in plan.beacons:
        err.axvline(b.planned_time_s / 60, color="#999999", lw=0.6)
    err.set_xlabel("AUV mission time (min)")
    err.set_ylabel("predicted 95 % error radius (m)")
    err.set_title("predicted navigation error along the path")
    err.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_plan_outputs(plan: Plan, out: Path) -> dict[str, Path]:
    """Everything ``auvgw plan`` writes into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    auv, usv = auv_mission(plan), usv_mission(plan)
    paths = {name: out / name for name in ("plan.json", "auv.plan", "usv.plan", "auv.waypoints",
                                            "usv.waypoints", "plan.geojson", "plan.png")}
    plan.write(paths["plan.json"])
    paths["auv.plan"].write_text(json.dumps(qgc_plan(auv, mavlink.MAV_TYPE_SUBMARINE, plan.auv_speed_mps), indent=1))
    paths["usv.plan"].write_text(json.dumps(qgc_plan(usv, mavlink.MAV_TYPE_SURFACE_BOAT, plan.usv_speed_mps),
                                            indent=1))
    paths["auv.waypoints"].write_text(wpl(auv))
    paths["usv.waypoints"].write_text(wpl(usv))
    paths["plan.geojson"].write_text(json.dumps(geojson(plan)))
    plot_plan(plan, paths["plan.png"])
    return paths
