"""The AUV's sensors with the error terms real ones have.

Gyro: angle random walk and a constant bias. Compass: white noise and a
slowly varying (first-order Gauss-Markov) bias. DVL: white noise, a scale
factor, and bottom-lock dropouts during which it reports no usable velocity.
Depth: white noise. Each draws from the simulator's own generator.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from protocols.can_frames import (
    DEPTH_ID,
    DVL_VELOCITY_ID,
    IMU_ATTITUDE_ID,
    IMU_RATE_ID,
    SAMPLE_COUNT_MODULUS,
    Depth,
    DvlStatus,
    DvlVelocity,
    ImuAttitude,
    ImuRate,
)
from protocols.sensor_grades import SensorGrades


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


class NoiseStream:
    """Standard normal draws as a function of a sample index, not of call order.

    Two runs with the same seed see the same noise at the same mission time
    whatever their timing, so runs with and without beacons share their
    sensor errors (common random numbers).
    """

    CHUNK = 4096

    def __init__(self, seed: int, stream: int, width: int = 1) -> None:
        self.seed, self.stream, self.width = seed, stream, width
        self._chunks: dict[int, np.ndarray] = {}

    def normal(self, k: int) -> np.ndarray:
        chunk, offset = divmod(k, self.CHUNK)
        block = self._chunks.get(chunk)
        if block is None:
            if len(self._chunks) > 8:  # mission time only moves forward: keep a few chunks
                self._chunks.pop(min(self._chunks))
            key = np.random.SeedSequence([self.seed, self.stream, chunk + 2**31])
            block = self._chunks[chunk] = np.random.default_rng(key).standard_normal((self.CHUNK, self.width))
        return np.asarray(block[offset])


DEPTH_RATE_HZ = 1.0


class Sensors:
    def __init__(self, config: SensorGrades, seed: int) -> None:
        self.c = config
        constants, bias, dropouts = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
        self._gyro_noise = NoiseStream(seed, 1)
        self._compass_noise = NoiseStream(seed, 2, 2)
        self._dvl_noise = NoiseStream(seed, 3, 3)
        self._depth_noise = NoiseStream(seed, 4)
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

    def bottom_lock_lost(self, t: float) -> bool:
        i = bisect.bisect_right(self._dropouts, t)
        return i > 0 and t < self._dropouts[i - 1] + self.c.dvl_dropout_s

    @staticmethod
    def _index(t: float, rate: float) -> int:
        """The sample number at mission time ``t``: the sensors count samples from the mission
        epoch (a sensor disciplined to the mission clock), which is also their time of validity."""
        return round(t * rate)

    @staticmethod
    def _count(frame_id: int, k: int) -> int:
        return k % SAMPLE_COUNT_MODULUS[frame_id]

    def imu_rate(self, t: float, yaw_rate: float) -> ImuRate:
        rate = self.c.imu_rate_hz
        k = self._index(t, rate)
        noise = math.radians(self.c.gyro_arw_deg_rt_s) * math.sqrt(rate) * float(self._gyro_noise.normal(k)[0])
        return ImuRate(yaw_rate + self.gyro_bias + noise, 0.0, 0.0, self._count(IMU_RATE_ID, k))

    def compass(self, t: float, heading: float) -> ImuAttitude:
        self.compass_bias = self.compass_bias_path(t)
        k = self._index(t, self.c.imu_rate_hz)
        n = self._compass_noise.normal(k)
        noise = math.radians(self.c.compass_sigma_deg) * float(n[0])
        roll = pitch = math.radians(0.1) * float(n[1])
        return ImuAttitude(wrap(heading + self.compass_bias + noise), roll, pitch, self._count(IMU_ATTITUDE_ID, k))

    def dvl(self, t: float, forward_speed: float) -> tuple[DvlVelocity, DvlStatus]:
        """The ping at ``t``: its velocity frame and its quality report."""
        k = self._index(t, self.c.dvl_rate_hz)
        count = self._count(DVL_VELOCITY_ID, k)
        status = DvlStatus(self.c.dvl_sigma_mps, None, count)
        if self.bottom_lock_lost(t):
            return DvlVelocity(0.0, 0.0, 0.0, False, False, count), status
        n = self.c.dvl_sigma_mps * self._dvl_noise.normal(k)
        vx = self.dvl_scale * forward_speed + float(n[0])
        return DvlVelocity(vx, float(n[1]), float(n[2]), True, True, count), status

    def depth(self, t: float, depth: float) -> Depth:
        k = self._index(t, DEPTH_RATE_HZ)
        noise = self.c.depth_sigma_m * float(self._depth_noise.normal(k)[0])
        return Depth(depth + noise, self._count(DEPTH_ID, k))
