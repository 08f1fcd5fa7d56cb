"""The gateway's input path without its I/O: sensor inputs -> checked, timed, trusted, fused.

A CAN frame is decoded, given its time of validity from its own sample
counter (``gateway.nav.sensor_time``), checked against what the vehicle can
physically do (``gateway.nav.plausibility``) and fused; a USBL ping is fused
only from a beacon the plan placed and the USV reported deployed, at the
deployed position. The gateway feeds this from its links; ``auvgw replay``
feeds it from a flight recording. Both run this one piece of code, in the
order the inputs came, so a replay of an unchanged configuration reproduces
the recorded estimates exactly.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from gateway.config import NavigationSettings
from gateway.nav.filter import FilterParams, NavState
from gateway.nav.fusion import Beacon, Fusion
from gateway.nav.plausibility import Plausibility, PlausibilityLimits
from gateway.nav.sensor_time import Rejected, SensorTimeline, TimelineConfig
from gateway.planning.plan import Plan
from protocols import can_frames, payloads
from protocols.acoustic import BeaconDeployed, UsblPing
from protocols.geodesy import LocalFrame

log = logging.getLogger("gateway")

Reject = Callable[[str, object], None]  # (counter, reason): counted and logged by the caller
Alarm = Callable[[str, str], None]  # (kind, message)


@dataclass(frozen=True)
class RawFrame:
    """A CAN frame as the bus gave it: what the recorder keeps and the replay feeds back."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False


@dataclass(frozen=True)
class FrameOutcome:
    """What became of one CAN frame."""

    outcome: str  # "accepted" (to be fused in time order), or the counter it was rejected under
    states: list[NavState]  # the filter steps the frames it released closed
    name: str = ""  # the frame's DBC name, once decoded
    frame: can_frames.SensorFrame | None = None
    time: float | None = None  # its time of validity, once timed


class Navigation:
    def __init__(self, plan: Plan, settings: NavigationSettings, reject: Reject, alarm: Alarm,
                 counters: Counter[str], params: FilterParams | None = None) -> None:
        self.plan = plan
        self.settings = settings
        self.reject = reject
        self.alarm = alarm
        self.counters = counters
        self.params = params if params is not None else FilterParams.from_dict(plan.filter_params)
        self.frame = LocalFrame(*plan.origin)
        st = settings.sensor_time
        self.timelines = {
            fid: SensorTimeline(TimelineConfig(
                rate_hz=st.rate_hz[name], modulus=can_frames.SAMPLE_COUNT_MODULUS[fid], sync=st.sync,
                latency_s=settings.sensor_latency_s.get(name, 0.0), max_delay_s=st.max_delay_s,
                max_skew_s=st.max_skew_s))
            for fid, name in can_frames.FRAME_NAMES.items()}
        v = settings.vehicle
        self.plausibility = Plausibility(PlausibilityLimits.for_vehicle(
            v.cruise_speed_mps, math.radians(v.max_turn_rate_dps), v.water_depth_m))
        self.fusion: Fusion | None = None
        # frames timed and checked, waiting for sensor time to pass them by reorder_s: (t, seq, frame)
        self._pending: list[tuple[float, int, can_frames.SensorFrame]] = []
        self._seq = 0
        self.heard_until = -math.inf  # the latest time of validity of a timed frame: done up to here
        self.planned_beacons = {b.beacon_id for b in plan.beacons}
        self.deployed: dict[int, Beacon] = {}

    # -- CAN --------------------------------------------------------------------------
    def on_can(self, raw: RawFrame, arrival: float) -> FrameOutcome:
        """One frame off the bus, ``arrival`` its mission time of arrival."""
        if raw.is_error_frame or raw.is_remote_frame or raw.is_extended_id:
            return self._rejected("can_rejected", f"not a sensor frame: id 0x{raw.arbitration_id:x} "
                                  f"error={raw.is_error_frame} remote={raw.is_remote_frame} "
                                  f"extended={raw.is_extended_id}")
        try:
            frame = can_frames.decode(raw.arbitration_id, raw.data)
        except can_frames.FrameDecodeError as exc:
            return self._rejected("can_rejected", exc)
        name = can_frames.FRAME_NAMES[raw.arbitration_id]
        timed = self.timelines[raw.arbitration_id].observe(frame.sample_count, arrival)
        if isinstance(timed, Rejected):
            return self._rejected("can_untimed", f"{name}: {timed.reason}", name, frame)
        self.counters["can_lost"] += timed.lost
        t = timed.time
        self.heard_until = max(self.heard_until, t)
        reason = self.plausibility.check(frame, t)
        if reason is not None:
            return self._rejected("can_implausible", f"{name}: {reason}", name, frame, t)
        heapq.heappush(self._pending, (t, self._seq, frame))
        self._seq += 1
        return FrameOutcome("accepted", self._release(), name, frame, t)

    def _release(self) -> list[NavState]:
        """Fuse, oldest first, every pending frame sensor time has passed by ``reorder_s``."""
        states: list[NavState] = []
        horizon = self.heard_until - self.settings.sensor_time.reorder_s
        while self._pending and self._pending[0][0] <= horizon:
            t, _, frame = heapq.heappop(self._pending)
            if self.fusion is None:
                self.fusion = self._start_fusion(t)
            states += self.fusion.on_frame(frame, t)  # counts a frame its step has passed as late
        return states

    def _rejected(self, kind: str, reason: object, name: str = "", frame: can_frames.SensorFrame | None = None,
                  t: float | None = None) -> FrameOutcome:
        self.reject(kind, reason)
        return FrameOutcome(kind, [], name, frame, t)

    def _start_fusion(self, t: float) -> Fusion:
        start = self.plan.auv_route[0]
        log.info("fusion starts at t=%.2f from the launch fix (%.1f, %.1f)", t, start.x, start.y)
        return Fusion(start.x, start.y, math.radians(self.plan.auv_start_heading_deg), self.params, t,
                      sigma_xy0=self.plan.initial_position_sigma_m,
                      sigma_theta0=math.radians(self.plan.initial_heading_sigma_deg))

    # -- acoustics --------------------------------------------------------------------
    def on_usbl(self, payload: bytes) -> tuple[str, list[NavState]]:
        """One ``auvgw.usbl_ping/1`` payload: its outcome ("fused" or a counter) and the new estimates."""
        try:
            ping = payloads.decode(payload, UsblPing)
        except payloads.PayloadError as exc:
            self.reject("usbl_rejected", exc)
            return "usbl_rejected", []
        beacon, why = self._trusted_beacon(ping)
        if beacon is None:
            return why, []
        if self.fusion is None:
            self.counters["usbl_before_fusion"] += 1
            return "usbl_before_fusion", []
        return "fused", self.fusion.on_usbl(ping, beacon)

    def _trusted_beacon(self, ping: UsblPing) -> tuple[Beacon | None, str]:
        """The beacon a ping claims, as the USV deployed it, or the counter it was rejected under.

        A ping's own position is never used: anyone who can publish could walk the estimate
        with it. Only a beacon the plan placed and the USV reported deployed is fused, from
        the deployment report; a ping that claims another position for it is a spoof.
        """
        known = self.deployed.get(ping.beacon_id)
        if known is None:
            why = "not deployed (yet)" if ping.beacon_id in self.planned_beacons else "not in the plan"
            self.reject("usbl_untrusted", f"ping from beacon {ping.beacon_id}: {why}")
            return None, "usbl_untrusted"
        x, y = self.frame.to_local(ping.beacon_lat, ping.beacon_lon)
        offset = math.hypot(x - known.x, y - known.y, ping.beacon_depth - known.depth)
        if offset > self.settings.beacon_tolerance_m:
            self.reject("usbl_spoofed", f"ping from beacon {ping.beacon_id} claims a position {offset:.0f} m "
                        "from where it was deployed")
            self.alarm("beacon_spoof", f"pings claim beacon {ping.beacon_id} is elsewhere than deployed")
            return None, "usbl_spoofed"
        return known, "fused"

    def on_deployed(self, payload: bytes) -> str:
        """One ``auvgw.beacon_deployed/1`` payload from the USV: "accepted" or the counter."""
        try:
            d = payloads.decode(payload, BeaconDeployed)
        except payloads.PayloadError as exc:
            self.reject("deployment_rejected", exc)
            return "deployment_rejected"
        if d.beacon_id not in self.planned_beacons:
            self.reject("deployment_rejected", f"beacon {d.beacon_id} is not in the plan")
            return "deployment_rejected"
        x, y = self.frame.to_local(d.lat, d.lon)
        if d.beacon_id not in self.deployed:
            log.info("beacon %d deployed at (%.1f, %.1f)", d.beacon_id, x, y)
        self.deployed[d.beacon_id] = Beacon(d.beacon_id, x, y, d.depth)
        return "accepted"
