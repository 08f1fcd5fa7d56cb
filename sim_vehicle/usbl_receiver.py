"""The AUV's passive USBL receiver: hears beacons, never transmits.

For each beacon transmission it computes, from truth, whether the AUV is in
range and what a real receiver would report: the one-way travel time and the
direction of arrival in the array frame, with errors drawn from the paper's
eq. 9 (a constant part per beacon and a random part per ping, of equal size
by default). This is the simulator's own implementation of eq. 9; it does not
import the gateway's model, so the estimator cannot agree with it by
construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.acoustic import BeaconTx, UsblPing
from sim_vehicle.batch import usbl_axis_sigma
from sim_vehicle.sensors import NoiseStream


@dataclass(frozen=True)
class UsblConfig:
    d_max_m: float
    sound_speed: float = 1500.0
    rel_sound_speed_error: float = 0.001
    timing_error_s: float = 5e-4
    rel_phase_error: float = 0.01
    random_to_constant: float = 1.0
    angle_floor_rad: float = 0.0017453292519943296  # no axis resolves angles better than 0.1 deg
    latency_s: float = 0.2  # driver latency after reception


class UsblReceiver:
    def __init__(self, config: UsblConfig, seed: int) -> None:
        self.c = config
        # keyed by beacon and by transmission, not by the order of hearing: the same
        # seed gives the same errors whatever the timing of a run
        self._constant = NoiseStream(seed, 100, 3)
        self._random = NoiseStream(seed, 101, 3)
        self.heard = 0
        self.out_of_range = 0
        self.transmissions = 0  # passive: stays zero, reported for the record

    def _sigma(self, slant: float, cosines: np.ndarray) -> np.ndarray:
        c = self.c
        return usbl_axis_sigma(np.asarray(slant), cosines, c.sound_speed, c.rel_sound_speed_error,
                               c.timing_error_s, c.rel_phase_error, c.angle_floor_rad)

    def hear(self, tx: BeaconTx, beacon_ned: tuple[float, float, float],
             auv: tuple[float, float, float, float]) -> UsblPing | None:
        """Ping for ``tx`` heard at the AUV pose ``(x, y, depth, heading)``, or None out of range."""
        bx, by, bz = beacon_ned
        x, y, z, heading = auv
        rel_ned = np.array([bx - x, by - y, bz - z])
        slant = float(np.linalg.norm(rel_ned))
        if slant > self.c.d_max_m or slant < 1e-3:
            self.out_of_range += 1
            return None
        ch, sh = math.cos(heading), math.sin(heading)
        rel_arr = np.array([ch * rel_ned[0] + sh * rel_ned[1], -sh * rel_ned[0] + ch * rel_ned[1], rel_ned[2]])
        sigma = self._sigma(slant, rel_arr / slant)
        const = self._constant.normal(tx.beacon_id)
        err = sigma * (const + self.c.random_to_constant * self._random.normal(tx.beacon_id * 2**20 + tx.seq))
        meas = rel_arr + err
        meas_slant = float(np.linalg.norm(meas))
        self.heard += 1
        return UsblPing(
            beacon_id=tx.beacon_id, beacon_lat=tx.lat, beacon_lon=tx.lon, beacon_depth=tx.depth,
            tx_time=tx.tx_time, rx_time=tx.tx_time + meas_slant / self.c.sound_speed,
            azimuth=math.atan2(meas[1], meas[0]),
            elevation=math.atan2(meas[2], math.hypot(meas[0], meas[1])),
            quality=max(0.0, min(1.0, 1.0 - slant / self.c.d_max_m)),
        )
