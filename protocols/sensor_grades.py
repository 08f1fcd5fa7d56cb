"""The ``[sensors]`` table: error terms of an AUV's dead-reckoning sensors.

One schema for every file that describes them: a scenario's ``[sensors]``
(what the planner predicts with and the Monte Carlo simulates) and the
simulated AUV's ``[sensors]`` (what it draws its errors from). It lives here,
beside the other formats, because both the planner and the simulator read
it and neither may import the other.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocols.settings import Limits


@dataclass(frozen=True)
class SensorGrades:
    """Gyro angle random walk and bias, compass noise and Gauss-Markov bias, DVL noise, scale factor
    and bottom-lock dropouts, depth noise; defaults of a small AUV with a magnetic compass."""

    dvl_sigma_mps: float = 0.02
    dvl_scale_factor_sigma: float = 0.001
    dvl_rate_hz: float = 5.0
    dvl_dropout_per_hour: float = 0.0
    gyro_arw_deg_rt_s: float = 0.05
    gyro_bias_deg_s: float = 0.0005
    imu_rate_hz: float = 10.0
    compass_sigma_deg: float = 1.0
    compass_bias_sigma_deg: float = 1.5
    compass_bias_tau_s: float = 1800.0
    depth_sigma_m: float = 0.05
    dvl_dropout_s: float = 60.0  # how long a bottom-lock dropout lasts


# Beyond these the prediction overflows or the simulation stops meaning anything.
SENSOR_LIMITS: Limits = {
    "dvl_sigma_mps": (0.0, 10.0, False), "dvl_scale_factor_sigma": (0.0, 1.0, False),
    "dvl_rate_hz": (0.0, 1000.0, True), "dvl_dropout_per_hour": (0.0, 3600.0, False),
    "gyro_arw_deg_rt_s": (0.0, 100.0, False), "gyro_bias_deg_s": (0.0, 10.0, False),
    "imu_rate_hz": (0.0, 1000.0, True), "compass_sigma_deg": (0.0, 180.0, False),
    "compass_bias_sigma_deg": (0.0, 180.0, False), "compass_bias_tau_s": (0.0, 1e7, True),
    "depth_sigma_m": (0.0, 100.0, False), "dvl_dropout_s": (0.0, 86400.0, False),
}
