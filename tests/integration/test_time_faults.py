"""The demo with its processes starved or stopped: lockstep holds the figures, free-running recovers.

* Lockstep, the gateway stopped (SIGSTOP) for a moment again and again: the
  others wait for it, so the run ends as an undisturbed one does.
* Free-running at x40, the CAN sender (sim_vehicle) stopped for 60 s of
  mission time, once mid-lane and once in a turn: the gateway says it is
  degraded within 2 s of wall time, the backlog that arrives on resumption is
  fused at its own sensor times (no gyro rate held over the gap), the heading
  is back within 5 deg of the truth within 120 s of mission time, and the
  mission completes.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gateway.demo import DemoOptions, Observation, run_demo
from gateway.launcher import System

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

LOCKSTEP_MAX_ERROR_M = 50.0
GAP_S = 60.0  # mission seconds the CAN sender is stopped for
SCALE = 40.0


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.asarray((a + np.pi) % (2 * np.pi) - np.pi)


def _pid(system: System, name: str) -> int:
    return system.processes[name].proc.pid


async def _wait_mission_time(obs: Observation, t: float) -> None:
    while not obs.auv_truth or obs.auv_truth[-1][0] < t:
        await asyncio.sleep(0.02)


async def test_lockstep_waits_for_a_starved_gateway(tmp_path: Path, isolated_netns: None) -> None:
    stops = 0

    async def starve(system: System, obs: Observation) -> None:
        nonlocal stops
        pid = _pid(system, "gateway")
        await _wait_mission_time(obs, 400.0)
        while True:
            os.kill(pid, signal.SIGSTOP)
            try:
                await asyncio.sleep(0.4)
            finally:
                os.kill(pid, signal.SIGCONT)
            stops += 1
            await asyncio.sleep(1.5)

    report = await run_demo(DemoOptions(out=tmp_path, progress=False), inject=starve)
    assert stops >= 5
    assert report["lockstep"] is True
    assert report["mission_completed"] is True
    assert report["max_error_m"] < LOCKSTEP_MAX_ERROR_M
    assert report["late_frames"] == 0
    assert report["can_lost"] == 0
    assert report["honest_fraction"] >= 0.99


def _turning(obs: Observation, now: float, window: float = 6.0, at_least_deg: float = 15.0) -> bool:
    recent = [(t, th) for t, _, th in obs.auv_bias if t >= now - window]
    if len(recent) < 2:
        return False
    turned = abs(math.remainder(recent[-1][1] - recent[0][1], 2 * math.pi))
    return math.degrees(turned) >= at_least_deg


def _steady(obs: Observation, now: float, window: float = 60.0) -> bool:
    recent = [th for t, _, th in obs.auv_bias if t >= now - window]
    return len(recent) > 10 and max(abs(math.remainder(th - recent[0], 2 * math.pi)) for th in recent) < 0.05


@pytest.mark.parametrize("where", ["mid_lane", "turn"])
async def test_a_stopped_can_sender_degrades_then_recovers(where: str, tmp_path: Path,
                                                           isolated_netns: None) -> None:
    gap: dict[str, Any] = {}

    async def stop_the_sender(system: System, obs: Observation) -> None:
        pid = _pid(system, "sim_vehicle")
        while True:
            await asyncio.sleep(0.02)
            if not obs.auv_truth:
                continue
            now = obs.auv_truth[-1][0]
            if now > 900.0 and (_turning(obs, now) if where == "turn" else _steady(obs, now)):
                break
        gap["start"] = now
        os.kill(pid, signal.SIGSTOP)
        stopped = time.monotonic()
        try:
            while time.monotonic() - stopped < GAP_S / SCALE:
                status = obs.status
                if "degraded_after_s" not in gap and status is not None and status.counters.get("health") == "degraded":
                    gap["degraded_after_s"] = time.monotonic() - stopped
                await asyncio.sleep(0.02)
        finally:
            os.kill(pid, signal.SIGCONT)
        gap["end"] = gap["start"] + GAP_S

    opts = DemoOptions(out=tmp_path, progress=False, lockstep=False, scale=SCALE)
    report = await run_demo(opts, inject=stop_the_sender)
    assert "end" in gap, "the fault was never injected"
    assert gap.get("degraded_after_s", math.inf) <= 2.0
    assert report["mission_completed"] is True
    tracks = np.load(tmp_path / "tracks.npz")
    truth = tracks["truth_heading"]  # time, compass bias, heading
    est = tracks["estimate_heading"]
    later = (est[:, 0] >= gap["end"] + 120.0) & (est[:, 0] <= gap["end"] + 400.0)
    assert later.sum() > 100
    true_heading = np.unwrap(truth[:, 2])
    error = _wrap(est[later, 2] - np.interp(est[later, 0], truth[:, 0], true_heading))
    assert np.degrees(np.max(np.abs(error))) < 5.0
    # free-running on a loaded machine is allowed to be worse than lockstep, not to diverge
    assert report["max_error_m"] < 100.0
