"""The AUV's sensors with the error terms real ones have.

Gyro: angle random walk and a constant bias. Compass: white noise and a
slowly varying (first-order Gauss-Markov) bias. DVL: white noise, a scale
factor, and bottom-lock dropouts during which it reports no usable velocity.
Depth: white noise. Each draws from the simulator's own generator.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate


@dataclass(frozen=True)
class SensorConfig:
    dvl_sigma_mps: float
    dvl_scale_factor_sigma: float
    dvl_rate_hz: float
    dvl_dropout_per_hour: float
    gyro_arw_deg_rt_s: float
    gyro_bias_deg_s: float
    imu_rate_hz: float
    compass_sigma_deg: float
    compass_bias_sigma_deg: float
    compass_bias_tau_s: float
    depth_sigma_m: float
    dvl_dropout_s: float = 60.0


def wrap(a: float) -> float:
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


class BiasPath:
    """A first-order Gauss-Markov process sampled on a fixed 1 s grid of mission time.

    A function of time, not of how often it is read, so two runs with the same
    seed see the same bias whatever their timing.
    """

    def __init__(self, sigma: float, tau: float, rng: np.random.Generator) -> None:
        self.sigma, self.phi, self.rng = sigma, math.exp(-1.0 / tau), rng
        self.values = [sigma * rng.standard_normal()]

    def __call__(self, t: float) -> float:
        k = max(int(t), 0)
        while len(self.values) <= k + 1:
            drive = self.sigma * math.sqrt(1.0 - self.phi**2) * self.rng.standard_normal()
            self.values.append(self.phi * self.values[-1] + drive)
        frac = max(t, 0.0) - k
        return (1.0 - frac) * self.values[k] + frac * self.values[k + 1]


class Sensors:
    def __init__(self, config: SensorConfig, seed: int) -> None:
        self.c = config
        constants, bias, dropouts, self.rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))
        self.gyro_bias = math.radians(config.gyro_bias_deg_s) * constants.standard_normal()
        self.dvl_scale = 1.0 + config.dvl_scale_factor_sigma * constants.standard_normal()
        self.compass_bias_path = BiasPath(math.radians(config.compass_bias_sigma_deg),
                                          config.compass_bias_tau_s, bias)
        self.compass_bias = self.compass_bias_path(0.0)
        # bottom-lock dropouts: a Poisson process on mission time, drawn up front
        self._dropouts: list[float] = []
        if config.dvl_dropout_per_hour > 0.0:
            t = 0.0
            while t < 7 * 24 * 3600.0:
                t += dropouts.exponential(3600.0 / config.dvl_dropout_per_hour)
                self._dropouts.append(t)
        self._seq = {"rate": 0, "att": 0, "dvl": 0, "depth": 0}

    def bottom_lock_lost(self, t: float) -> bool:
        i = bisect.bisect_right(self._dropouts, t)
        return i > 0 and t < self._dropouts[i - 1] + self.c.dvl_dropout_s

    def _next(self, key: str) -> int:
        seq = self._seq[key]
        self._seq[key] = (seq + 1) % 256
        return seq

    def imu_rate(self, yaw_rate: float) -> ImuRate:
        dt = 1.0 / self.c.imu_rate_hz
        noise = math.radians(self.c.gyro_arw_deg_rt_s) / math.sqrt(dt) * self.rng.standard_normal()
        return ImuRate(yaw_rate + self.gyro_bias + noise, 0.0, 0.0, self._next("rate"))

    def compass(self, t: float, heading: float) -> ImuAttitude:
        self.compass_bias = self.compass_bias_path(t)
        noise = math.radians(self.c.compass_sigma_deg) * self.rng.standard_normal()
        roll = pitch = math.radians(0.1) * self.rng.standard_normal()
        return ImuAttitude(wrap(heading + self.compass_bias + noise), roll, pitch, self._next("att"))

    def dvl(self, t: float, forward_speed: float) -> DvlVelocity:
        seq = self._next("dvl")
        if self.bottom_lock_lost(t):
            return DvlVelocity(0.0, 0.0, 0.0, False, False, 0.315, seq)
        n = self.c.dvl_sigma_mps * self.rng.standard_normal(3)
        vx = self.dvl_scale * forward_speed + n[0]
        return DvlVelocity(vx, float(n[1]), float(n[2]), True, True,
                           min(self.c.dvl_sigma_mps, 0.315), seq)

    def depth(self, depth: float) -> Depth:
        return Depth(depth + self.c.depth_sigma_m * self.rng.standard_normal(), self._next("depth"))
