"""``auvgw demo``: plan the quick scenario, run the three processes on real links, report.

The launcher also observes the run as a Zenoh peer (truth, the gateway's
estimate and status, every acoustic transmission) to score it afterwards:
coverage from the true track, error of the estimate against truth, and the
AUV's acoustic transmissions (any ``acoustic/**`` publication that is not
from a deployed beacon).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import Polygon
from tqdm import tqdm

from gateway.evaluation.run_report import Track, coverage_fraction, plot_run, plural, position_errors
from gateway.launcher import System, SystemConfig
from gateway.planning.export import geojson
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from gateway.recording.flight_log import BEACONS_MAP, PLAN_MAP, TRUTH_FIX, FlightLog, beacons_geojson
from gateway.recording.live_view import LiveView, open_live_view
from links.relay import serve_unix_to_tcp
from links.zenoh_port import ZenohPort
from protocols import payloads
from protocols.acoustic import ACOUSTIC_ALL, BEACON_DEPLOYED_ALL, BeaconDeployed
from protocols.geodesy import LocalFrame
from protocols.telemetry import STATUS_KEY, GatewayStatus, NavEstimate, Truth, nav_key, truth_key

log = logging.getLogger(__name__)


START_AT_S = 240.0  # mission seconds: after every process is up (about 3 s of wall time at x40)
LOCKSTEP_SLOWEST_SCALE = 8.0  # the slowest pace the wall-clock timeout allows a lockstep run


@dataclass(frozen=True)
class DemoOptions:
    out: Path = Path("demo_out")
    scenario: str = "quick"
    scale: float = 40.0
    seed: int = 3
    beacons: bool = True
    d_max: float | None = None
    wall_timeout_s: float | None = None  # default: 1.5 x the planned mission at scale, plus a minute
    progress: bool = True
    # lockstep: mission time waits for the slowest process (the figures do not depend on the
    # machine's load); free-running (--realtime): the wall clock at `scale`, as in the field
    lockstep: bool = True
    # MAVLink signing and Zenoh TLS, users and access control, keys made fresh into out/secrets
    secure: bool = True
    devices: str = "simulated"  # or "real-protocols": the DVL as an A50 on TCP, bridged by its real driver
    foxglove: int | None = None  # serve the live view (estimate, truth, beacons, route) on this port; 0: any
    # the socket file the host's side relays the live view through (auvgw demo outside its namespace)
    live_view_socket: Path | None = None


@dataclass
class Observation:
    """What the observer heard during the run."""

    auv_truth: list[tuple[float, float, float]] = field(default_factory=list)
    usv_truth: list[tuple[float, float, float]] = field(default_factory=list)
    auv_bias: list[tuple[float, float, float]] = field(default_factory=list)
    estimate_bias: list[tuple[float, float, float]] = field(default_factory=list)
    estimate: list[tuple[float, float, float]] = field(default_factory=list)
    # per estimate (in the order of `estimate`): time, reported horizontal sigma (m), degraded
    confidence: list[tuple[float, float, bool]] = field(default_factory=list)
    deployed: dict[int, BeaconDeployed] = field(default_factory=dict)
    acoustic_keys: dict[str, int] = field(default_factory=dict)
    status: GatewayStatus | None = None
    degraded_steps: int = 0


Heard = Callable[[str, Any], None]  # (subscription name, decoded payload): the live view's feed


async def observe(port: ZenohPort, obs: Observation, vehicle_id: str, usv_id: str, heard: Heard | None = None) -> None:
    subs = {
        "auv": port.subscribe(truth_key(vehicle_id)),
        "usv": port.subscribe(truth_key(usv_id)),
        "nav": port.subscribe(nav_key(vehicle_id)),
        "status": port.subscribe(STATUS_KEY),
        "acoustic": port.subscribe(ACOUSTIC_ALL, maxsize=16384),
        "deployed": port.subscribe(BEACON_DEPLOYED_ALL),
    }

    async def pump(name: str) -> None:
        sub = subs[name]
        async for key, payload in sub:
            message: Any = None
            if name in ("auv", "usv"):
                message = t = payloads.decode(payload, Truth)
                if name == "auv":
                    obs.auv_truth.append((t.time, t.x, t.y))
                    obs.auv_bias.append((t.time, t.compass_bias, t.theta))
                else:
                    obs.usv_truth.append((t.time, t.x, t.y))
            elif name == "nav":
                message = n = payloads.decode(payload, NavEstimate)
                obs.estimate.append((n.time, n.x, n.y))
                obs.confidence.append((n.time, horizontal_sigma(n.covariance), n.health != "ok"))
                obs.estimate_bias.append((n.time, n.compass_bias, n.theta))
                obs.degraded_steps += n.health != "ok"
            elif name == "status":
                message = obs.status = payloads.decode(payload, GatewayStatus)
            elif name == "deployed":
                message = d = payloads.decode(payload, BeaconDeployed)
                obs.deployed[d.beacon_id] = d
            else:
                obs.acoustic_keys[key] = obs.acoustic_keys.get(key, 0) + 1
            if heard is not None and message is not None:
                heard(name, message)

    async with asyncio.TaskGroup() as tg:
        for name in subs:
            tg.create_task(pump(name), name=f"observe-{name}")


class DemoView:
    """The live view of the demo: what its observer hears, plus truth, the plan and the beacons on the map."""

    def __init__(self, plan: Plan, view: LiveView) -> None:
        self.frame = LocalFrame(*plan.origin)
        self.flight = FlightLog([view])
        self.deployed: dict[int, BeaconDeployed] = {}
        self.range_m = plan.d_max_m
        self.flight.geojson(PLAN_MAP, geojson(plan), 0.0)

    def __call__(self, name: str, message: Any) -> None:
        if isinstance(message, Truth):
            lat, lon = self.frame.to_geo(message.x, message.y)
            self.flight.vehicle_fix(TRUTH_FIX[name], message.time, lat, lon, message.depth)
        elif isinstance(message, NavEstimate):
            self.flight.estimate(message)
        elif isinstance(message, GatewayStatus):
            self.flight.status(message)
        elif isinstance(message, BeaconDeployed):
            self.deployed[message.beacon_id] = message
            beacons = [(d.beacon_id, d.lat, d.lon, d.depth) for d in self.deployed.values()]
            self.flight.geojson(BEACONS_MAP, beacons_geojson(beacons, self.range_m), message.time)


def horizontal_sigma(covariance: tuple[float, ...]) -> float:
    """Square root of the largest eigenvalue of the (x, y) block of a row-major 3x3 covariance."""
    return float(math.sqrt(max(np.linalg.eigvalsh(np.array(covariance).reshape(3, 3)[:2, :2])[-1], 0.0)))


def honest_fraction(estimates: list[tuple[float, float, float]], confidence: list[tuple[float, float, bool]],
                    truth: Track, since: float) -> float:
    """Share of the estimates from mission time ``since`` whose true error is within 3 reported
    sigma, or that said they were degraded. Scored from the AUV's start: before it, the vehicle
    waits at its launch point and every estimate repeats the one draw of its launch fix."""
    if not estimates or len(truth) < 2:
        return math.nan
    t, x, y = np.array(estimates).T
    sigma = np.array([c[1] for c in confidence])
    degraded = np.array([c[2] for c in confidence], dtype=bool)
    inside = (t >= max(truth.t[0], since)) & (t <= truth.t[-1])
    error = np.hypot(x - np.interp(t, truth.t, truth.x), y - np.interp(t, truth.t, truth.y))
    honest = (error <= 3.0 * sigma) | degraded
    return float(np.mean(honest[inside])) if inside.any() else math.nan


def auv_transmissions(obs: Observation, auv_summary: dict[str, Any]) -> int:
    """Acoustic publications not from a deployed beacon, plus what the AUV itself counted."""
    beacon_keys = {f"acoustic/beacon/{b}/tx" for b in obs.deployed}
    foreign = sum(n for key, n in obs.acoustic_keys.items() if key not in beacon_keys)
    return foreign + int(auv_summary.get("acoustic_transmissions", 0))


Injector = Callable[[System, Observation], Coroutine[Any, Any, None]]


async def run_demo(opts: DemoOptions, inject: Injector | None = None) -> dict[str, Any]:
    """Plan, run and score the demo; ``inject`` (fault-injection tests) runs beside the mission."""
    wall_start = time.monotonic()
    scenario = load_scenario(opts.scenario)
    plan = make_plan(scenario, seed=opts.seed, d_max=opts.d_max, use_beacons=opts.beacons)
    opts.out.mkdir(parents=True, exist_ok=True)
    # Start at a fixed mission time, so that every run with this seed meets the same sensor
    # errors at the same point of its mission (runs with and without beacons compare).
    config = SystemConfig(opts.out, scenario, plan, opts.scale, opts.seed, start_at_s=START_AT_S,
                          lockstep=opts.lockstep, secure=opts.secure, devices=opts.devices)
    obs = Observation()
    mission_end = START_AT_S + plan.duration_s
    print(f"plan: {len(plan.auv_route)} AUV waypoints, {plan.path_length_m / 1000:.1f} km, "
          f"{len(plan.beacons)} beacons, about {mission_end / 60:.0f} min of mission time "
          f"({mission_end / opts.scale:.0f} s at x{opts.scale:g})", flush=True)
    completed = False
    observer_cfg = config.observer_zenoh()
    async with contextlib.AsyncExitStack() as stack:
        system = await stack.enter_async_context(System(config))
        port = await stack.enter_async_context(ZenohPort(observer_cfg))
        view = None
        if opts.foxglove is not None:
            live = open_live_view(stack, "127.0.0.1", opts.foxglove, "auvgw demo")
            if live is not None:
                if opts.live_view_socket is not None:  # the host's side printed its own address
                    await stack.enter_async_context(serve_unix_to_tcp(opts.live_view_socket, live.host, live.port))
                else:
                    print(f"live view: {live.url} (Foxglove: Open connection, Foxglove WebSocket)", flush=True)
                view = DemoView(plan, live)
        watcher = asyncio.create_task(observe(port, obs, config.vehicle_id, config.usv_id, view), name="observer")
        injector = None if inject is None else asyncio.create_task(inject(system, obs), name="injector")
        bar = tqdm(total=round(mission_end), unit="s", desc="mission time", disable=not opts.progress,
                   dynamic_ncols=True, mininterval=1.0 if sys.stderr.isatty() else 10.0)
        try:
            # lockstep runs as fast as the slowest process can: allow it to be several times slower
            pace = LOCKSTEP_SLOWEST_SCALE if opts.lockstep else opts.scale
            timeout = opts.wall_timeout_s or 1.5 * mission_end / pace + 60.0
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                await asyncio.sleep(0.25)
                status = obs.status
                if status is None:
                    continue
                bar.update(max(min(round(status.time), bar.total) - bar.n, 0))
                bar.set_postfix(waypoint=f"{status.mission.get('auv_seq', 0)}/{len(plan.auv_route) - 1}",
                                beacons=len(obs.deployed), fixes=status.counters.get("fixes_accepted", 0),
                                refresh=False)
                if status.mission.get("auv_complete"):
                    completed = True
                    break
                if any(p.proc.returncode is not None for p in system.processes.values()):
                    log.error("a process exited early: %s",
                              {n: p.proc.returncode for n, p in system.processes.items()})
                    break
        finally:
            bar.close()
            if injector is not None:
                injector.cancel()
                await asyncio.gather(injector, return_exceptions=True)
            codes = await system.stop()
            watcher.cancel()
            await asyncio.gather(watcher, return_exceptions=True)
        gateway_summary = system.summary("gateway")
        auv_summary = system.summary("sim_vehicle")
        usv_summary = system.summary("sim_usv")

    truth = Track.from_samples(obs.auv_truth)
    estimate = Track.from_samples(obs.estimate)
    errors = position_errors(estimate, truth)
    counters = gateway_summary.get("counters", {})
    lags = {name: summary.get("clock", {}) for name, summary in
            (("gateway", gateway_summary), ("sim_vehicle", auv_summary), ("sim_usv", usv_summary))}
    target = Polygon(plan.target)
    report: dict[str, Any] = {
        "scenario": plan.scenario,
        "out": str(opts.out),
        "beacons_planned": len(plan.beacons),
        "mission_completed": completed,
        "coverage_fraction": coverage_fraction(truth, target, plan.swath_each_side_m),
        "rmse_m": float(np.sqrt(np.mean(errors**2))) if len(errors) else math.nan,
        "max_error_m": float(np.max(errors)) if len(errors) else math.nan,
        "final_error_m": float(errors[-1]) if len(errors) else math.nan,
        "fixes_accepted": int(counters.get("fixes_accepted", 0)),
        "fixes_rejected": int(counters.get("fixes_rejected", 0)),
        "beacons_deployed": len(obs.deployed),
        "auv_acoustic_transmissions": auv_transmissions(obs, auv_summary),
        "wall_time_s": time.monotonic() - wall_start,
        "time_scale": opts.scale,
        "mission_time_s": float(truth.t[-1] - truth.t[0]) if len(truth) else 0.0,
        "can_frames": int(counters.get("can_frames", 0)),
        "can_rejected": int(counters.get("can_rejected", 0)),
        "can_lost": int(counters.get("can_lost", 0)),
        # where lost frames would have gone: the kernel's socket buffer, the loop's queue, the sender
        "can_socket_drops": gateway_summary.get("links", {}).get("counters", {}).get("can_socket_drops"),
        "can_queue_overflow": gateway_summary.get("links", {}).get("counters", {}).get("can_queue_overflow"),
        "can_send_errors": auv_summary.get("can_send_errors"),
        "usbl_pings": int(counters.get("usbl_pings", 0)),
        "usbl_rejected": int(counters.get("usbl_rejected", 0)),
        "usbl_untrusted": int(counters.get("usbl_untrusted", 0)),
        "usbl_spoofed": int(counters.get("usbl_spoofed", 0)),
        "compass_rejected": int(counters.get("compass_rejected", 0)),
        "heading_resets": int(counters.get("heading_resets", 0)),
        "position_resets": int(counters.get("position_resets", 0)),
        "can_implausible": int(counters.get("can_implausible", 0)),
        "late_frames": int(counters.get("late_frames", 0)),
        "lockstep": opts.lockstep,
        "signing": config.signing,
        "max_lag_s": max((float(v.get("max_lag_s", 0.0)) for v in lags.values()), default=0.0),
        "clock": lags,
        "links": {name: link for name, link in gateway_summary.get("links", {}).items() if name != "counters"},
        "alarms": gateway_summary.get("alarms", []),
        "missions": gateway_summary.get("mission", {}),
        "honest_fraction": honest_fraction(obs.estimate, obs.confidence, truth,
                                           since=START_AT_S + plan.auv_start_delay_s),
        "degraded_estimates": obs.degraded_steps,
        "mission_upload_failures": int(counters.get("mission_upload_failures", 0)),
        "auv_items_reached": int(counters.get("auv_items_reached", 0)),
        "exit_codes": codes,
        "devices": opts.devices,
        "drivers": {name: system.summary(name.replace("-", "_")) for name in system.drivers},
        "recording": gateway_summary.get("recording"),
        "simulator": {"auv": auv_summary, "usv": usv_summary},
    }
    (opts.out / "report.json").write_text(json.dumps(report, indent=1))
    np.savez_compressed(opts.out / "tracks.npz", auv_truth=np.array(obs.auv_truth),
                        estimate=np.array(obs.estimate), usv_truth=np.array(obs.usv_truth),
                        estimate_confidence=np.array(obs.confidence, dtype=float),
                        truth_heading=np.array(obs.auv_bias), estimate_heading=np.array(obs.estimate_bias))
    beacons = [(d.lat, d.lon) for d in obs.deployed.values()]
    frame = LocalFrame(*plan.origin)
    beacon_xy = [frame.to_local(lat, lon) for lat, lon in beacons]
    plot_run(opts.out / "map.png", plan, truth, estimate, Track.from_samples(obs.usv_truth), beacon_xy,
             f"{plan.scenario}: coverage {report['coverage_fraction']:.1%}, "
             f"max error {report['max_error_m']:.1f} m, {plural(len(beacons), 'beacon')}")
    return report


SUMMARY_ROWS: list[tuple[str, str | tuple[str, ...], str]] = [
    ("mission completed", "mission_completed", "{}"),
    ("area covered at least once", "coverage_fraction", "{:.1%}"),
    ("position error RMSE", "rmse_m", "{:.2f} m"),
    ("position error max", "max_error_m", "{:.2f} m"),
    ("USBL fixes accepted / rejected", ("fixes_accepted", "fixes_rejected"), "{} / {}"),
    ("beacons deployed", "beacons_deployed", "{}"),
    ("AUV acoustic transmissions", "auv_acoustic_transmissions", "{}"),
    ("CAN frames (rejected, lost)", ("can_frames", "can_rejected", "can_lost"), "{} ({}, {})"),
    ("wall time", "wall_time_s", "{:.1f} s"),
]


def format_summary(report: dict[str, Any]) -> str:
    lines = []
    for label, key, fmt in SUMMARY_ROWS:
        values = [report[k] for k in key] if isinstance(key, tuple) else [report[key]]
        lines.append(f"  {label:<32} {fmt.format(*values)}")
    return "\n".join(lines)
