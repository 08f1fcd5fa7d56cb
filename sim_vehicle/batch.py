"""The simulated sensors, vectorised over Monte Carlo runs at the filter's step.

The same error terms as ``sim_vehicle.sensors`` (gyro angle random walk and
bias, compass white noise and Gauss-Markov bias, DVL white noise and scale
factor), aggregated to what the gateway integrates per filter step: the
distance run, the heading change and the step's mean compass reading. Used
by the consistency tests and the Monte Carlo evaluation; like the rest of
the simulator it does not import the gateway's estimator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocols.sensor_grades import SensorGrades

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StepMeasurements:
    truth: FloatArray  # (R, n + 1, 3) true x, y, theta at each step boundary
    d: FloatArray  # (R, n) measured distance per step
    omega: FloatArray  # (R, n) measured heading change per step
    compass: FloatArray  # (R, n) mean compass reading over each step, at the step's end
    compass_bias: FloatArray  # (R, n + 1) true compass bias at each step boundary
    gyro_bias: FloatArray  # (R,) rad/s
    dvl_scale: FloatArray  # (R,) 1 + scale factor error


def wrap(a: FloatArray) -> FloatArray:
    return np.asarray(np.mod(a + np.pi, 2.0 * np.pi) - np.pi)


def simulate_steps(d_true: FloatArray, omega_true: FloatArray, start: FloatArray,
                   config: SensorGrades, step_s: float, rng: np.random.Generator) -> StepMeasurements:
    """Truth and measurements of vehicles that all run the inputs ``d_true``, ``omega_true``.

    ``start`` (R, 3) is each run's true initial x, y, theta; the motion is the
    turn-then-step of every model here.
    """
    n = len(d_true)
    runs = len(start)
    c = config
    theta = start[:, 2:3] + np.concatenate([np.zeros((runs, 1)), np.cumsum(
        np.broadcast_to(omega_true, (runs, n)), axis=1)], axis=1)
    truth = np.empty((runs, n + 1, 3))
    truth[:, :, 2] = wrap(theta)
    truth[:, 0, :2] = start[:, :2]
    truth[:, 1:, 0] = start[:, :1] + np.cumsum(d_true * np.cos(theta[:, 1:]), axis=1)
    truth[:, 1:, 1] = start[:, 1:2] + np.cumsum(d_true * np.sin(theta[:, 1:]), axis=1)
    gyro_bias = math.radians(c.gyro_bias_deg_s) * rng.standard_normal(runs)
    dvl_scale = 1.0 + c.dvl_scale_factor_sigma * rng.standard_normal(runs)
    samples_dvl = max(c.dvl_rate_hz * step_s, 1.0)
    samples_compass = max(c.imu_rate_hz * step_s, 1.0)
    d = dvl_scale[:, None] * d_true[None, :] + (
        c.dvl_sigma_mps * step_s / math.sqrt(samples_dvl)) * rng.standard_normal((runs, n))
    omega = omega_true[None, :] + gyro_bias[:, None] * step_s + (
        math.radians(c.gyro_arw_deg_rt_s) * math.sqrt(step_s)) * rng.standard_normal((runs, n))
    sigma_b = math.radians(c.compass_bias_sigma_deg)
    phi = math.exp(-step_s / c.compass_bias_tau_s)
    drive = sigma_b * math.sqrt(1.0 - phi * phi) * rng.standard_normal((runs, n))
    bias = np.empty((runs, n + 1))
    bias[:, 0] = sigma_b * rng.standard_normal(runs)
    for k in range(n):
        bias[:, k + 1] = phi * bias[:, k] + drive[:, k]
    compass = wrap(theta[:, 1:] + bias[:, 1:] + (
        math.radians(c.compass_sigma_deg) / math.sqrt(samples_compass)) * rng.standard_normal((runs, n)))
    return StepMeasurements(truth, d, omega, compass, bias, gyro_bias, dvl_scale)


class StepSensors:
    """``simulate_steps``' error terms one step at a time, for vehicles steered in a closed loop.

    When guidance reacts to the estimate, the true inputs of step ``k`` are not
    known before step ``k - 1`` is filtered, so the sensors cannot be drawn for a
    whole mission up front. The statistics are those of ``simulate_steps``; the
    draws are not (a different order). Call ``measure`` for ``k = 0, 1, 2, ...``
    in order: the compass bias is a state.

    The white noise of every step comes in chunks from generators seeded by
    ``(seed, chunk)`` only, so the noise of run ``r`` at step ``k`` is the same
    whatever the runs did (common random numbers across compared methods).
    """

    CHUNK = 1024

    def __init__(self, config: SensorGrades, runs: int, step_s: float, seed: int) -> None:
        c = config
        self.runs, self.step_s, self.seed = runs, step_s, seed
        constants = np.random.default_rng(np.random.SeedSequence([seed, 0]))
        self.gyro_bias = math.radians(c.gyro_bias_deg_s) * constants.standard_normal(runs)
        self.dvl_scale = 1.0 + c.dvl_scale_factor_sigma * constants.standard_normal(runs)
        sigma_b = math.radians(c.compass_bias_sigma_deg)
        self.compass_bias = sigma_b * constants.standard_normal(runs)  # at the current step boundary
        self._phi = math.exp(-step_s / c.compass_bias_tau_s)
        self._sigma = np.array([
            c.dvl_sigma_mps * step_s / math.sqrt(max(c.dvl_rate_hz * step_s, 1.0)),
            math.radians(c.gyro_arw_deg_rt_s) * math.sqrt(step_s),
            sigma_b * math.sqrt(1.0 - self._phi * self._phi),
            math.radians(c.compass_sigma_deg) / math.sqrt(max(c.imu_rate_hz * step_s, 1.0)),
        ])[:, None]
        self._chunk_index = -1
        self._chunk = np.empty((0, 4, runs))

    def _noise(self, k: int) -> FloatArray:
        """Scaled white noise of step ``k``: (4, R) of DVL, gyro, compass bias drive, compass."""
        chunk, offset = divmod(k, self.CHUNK)
        if chunk != self._chunk_index:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 1, chunk]))
            self._chunk = rng.standard_normal((self.CHUNK, 4, self.runs)) * self._sigma
            self._chunk_index = chunk
        return np.asarray(self._chunk[offset])

    def measure(self, k: int, d_true: FloatArray, omega_true: FloatArray,
                theta_after: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Measured distance, heading change and mean compass reading of step ``k``.

        ``theta_after`` is the true heading at the step's end (where the
        compass reading is carried), as in ``simulate_steps``.
        """
        noise = self._noise(k)
        d = self.dvl_scale * d_true + noise[0]
        omega = omega_true + self.gyro_bias * self.step_s + noise[1]
        self.compass_bias = self._phi * self.compass_bias + noise[2]
        compass = wrap(theta_after + self.compass_bias + noise[3])
        return d, omega, compass


def usbl_axis_sigma(slant: FloatArray, cosines: FloatArray, sound_speed: float, rel_sound_speed_error: float,
                    timing_error_s: float, rel_phase_error: float, angle_floor_rad: float) -> FloatArray:
    """Eq. 9 per array axis with the angular floor (the simulator's own copy)."""
    travel = slant / sound_speed
    rel = np.sqrt((2 * rel_sound_speed_error) ** 2 + (timing_error_s / travel) ** 2 + rel_phase_error**2)
    return np.asarray(slant[..., None] * np.sqrt((cosines * rel[..., None]) ** 2 + angle_floor_rad**2))
