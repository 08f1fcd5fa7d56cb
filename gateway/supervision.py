"""What the gateway knows of its links and of each vehicle's mission, as typed state.

Pure bookkeeping (time is passed in): the service feeds it what it hears and
asks it what changed. Each link (the AUV's and the USV's autopilot by their
heartbeats, CAN and USBL by their traffic) is ``ok``, ``stale`` or ``lost``
with a reason; every change is logged once and counted. Each vehicle's
mission is in one of the states of :class:`MissionState`, with the reason of
a failure; alarms (a mission changed behind the gateway's back, a USV lost
before its drops were done, a spoofed beacon) are kept as a list.

Link timing is wall time: a heartbeat's period does not speed up with a
simulation.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

log = logging.getLogger("gateway")


class LinkHealth(enum.StrEnum):
    OK = "ok"
    STALE = "stale"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class LinkLimits:
    """Silence (wall seconds) after which a link is stale, then lost."""

    stale_s: float
    lost_s: float


@dataclass
class LinkMonitor:
    """One link's health from the last time it was heard."""

    name: str
    limits: LinkLimits
    heard: float | None = None
    health: LinkHealth = LinkHealth.LOST
    reason: str = "never heard"
    changes: int = 0

    def hear(self, now: float) -> LinkHealth | None:
        """The link spoke at ``now``; returns its new health if that changed."""
        self.heard = now
        return self._set(LinkHealth.OK, "heard")

    def poll(self, now: float) -> LinkHealth | None:
        """Re-assess at ``now``; returns the new health if it changed."""
        if self.heard is None:
            return None
        silent = now - self.heard
        if silent >= self.limits.lost_s:
            return self._set(LinkHealth.LOST, f"silent for {silent:.1f} s")
        if silent >= self.limits.stale_s:
            return self._set(LinkHealth.STALE, f"silent for {silent:.1f} s")
        return None

    def _set(self, health: LinkHealth, reason: str) -> LinkHealth | None:
        if health is self.health:
            return None
        before = self.health
        self.health, self.reason = health, reason
        self.changes += 1
        level = logging.INFO if health is LinkHealth.OK else logging.WARNING
        log.log(level, "link %s: %s -> %s (%s)", self.name, before, health, reason)
        return health

    def as_status(self) -> dict[str, str | int]:
        return {"health": str(self.health), "reason": self.reason, "changes": self.changes}


class MissionState(enum.StrEnum):
    WAITING = "waiting"  # for the vehicle's first heartbeat
    UPLOADING = "uploading"
    UPLOADED = "uploaded"  # verified by download, not started
    RUNNING = "running"
    COMPLETE = "complete"
    FAILED = "failed"


@dataclass
class VehicleMission:
    """One vehicle's mission as the gateway drives it."""

    name: str
    items: int  # how many items the planned mission has (home included)
    state: MissionState = MissionState.WAITING
    reason: str = ""
    seq: int = 0  # the item the autopilot is at (MISSION_CURRENT)
    reached: int = 0  # the highest item it reported reached: where a restart resumes
    total: int = 0  # what the autopilot says it holds (MISSION_CURRENT.total, items less home)
    uploads: int = 0
    restarts: int = 0  # re-uploads after the autopilot lost its mission
    started: bool = False  # the gateway has started it at least once

    def set(self, state: MissionState, reason: str = "") -> None:
        if (state, reason) == (self.state, self.reason):
            return
        text = f"{state}: {reason}" if reason else str(state)
        level = logging.ERROR if state is MissionState.FAILED else logging.INFO
        log.log(level, "%s mission %s", self.name.upper(), text)
        self.state, self.reason = state, reason

    @property
    def label(self) -> str:
        """``failed: <reason>`` or the state's name."""
        return f"{self.state}: {self.reason}" if self.state is MissionState.FAILED else str(self.state)

    def as_status(self) -> dict[str, str | int | bool]:
        return {"state": self.label, "seq": self.seq, "reached": self.reached, "total": self.total,
                "items": self.items, "uploads": self.uploads, "restarts": self.restarts, "started": self.started}


@dataclass
class Alarms:
    """Things an operator must hear of, in the order they were raised (repeats counted, not listed)."""

    raised: list[dict[str, str | float]] = field(default_factory=list)
    repeats: dict[str, int] = field(default_factory=dict)
    listeners: list[Callable[[dict[str, str | float]], None]] = field(default_factory=list)  # the flight log

    def raise_(self, kind: str, message: str, at: float) -> None:
        key = f"{kind}: {message}"
        if key in self.repeats:
            self.repeats[key] += 1
            return
        self.repeats[key] = 1
        alarm: dict[str, str | float] = {"kind": kind, "message": message, "time": round(at, 3)}
        self.raised.append(alarm)
        for listener in self.listeners:
            listener(alarm)
        log.error("ALARM %s: %s", kind, message)

    def kinds(self) -> str:
        return ",".join(sorted({str(a["kind"]) for a in self.raised}))
