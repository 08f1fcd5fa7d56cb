"""Beacon drop points by Algorithm 1 of the paper.

Walk the path at the filter step, grow the predicted error (covariance with
compass updates plus the eq. 4 bias); where its 95 % radius reaches
``V_max = eta * d_max`` a calibration point goes on the track, the predicted
error is reset to what a USBL fix at that geometry leaves, and the walk goes on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.nav.filter import FilterParams
from gateway.nav.models import FloatArray
from gateway.nav.prediction import (
    ErrorPropagator,
    NominalPath,
    fix_covariance,
    pass_heading_variance,
)


@dataclass(frozen=True, slots=True)
class CalibrationPoint:
    step: int  # index into the nominal path
    x: float
    y: float
    time_s: float  # planned AUV time at the point, from the AUV's start
    predicted_radius_m: float


@dataclass(frozen=True, slots=True)
class ErrorWalk:
    points: tuple[CalibrationPoint, ...]
    radius: FloatArray  # predicted 95 % error radius per step, with the planned fixes
    radius_no_fix: FloatArray  # the same without any fix


def place_calibration_points(path: NominalPath, params: FilterParams, p0: FloatArray,
                             d_max: float, eta: float, dz: float, use_compass: bool = True) -> ErrorWalk:
    v_max = eta * d_max
    with_fix = ErrorPropagator(params, p0, use_compass)
    no_fix = ErrorPropagator(params, p0, use_compass)
    n = len(path.u)
    radius = np.zeros(n + 1)
    radius_nf = np.zeros(n + 1)
    radius[0] = radius_nf[0] = with_fix.radius()
    # A fix is taken with the beacon close by: its slant is the vertical separation.
    reset = fix_covariance(params, max(abs(dz), 1.0), dz)
    reset_heading = pass_heading_variance(reset, d_max, dz)
    points: list[CalibrationPoint] = []
    for k in range(n):
        theta = float(path.theta[k])
        r = with_fix.step(theta, path.u[k])
        radius_nf[k + 1] = no_fix.step(theta, path.u[k])
        if r >= v_max:
            points.append(CalibrationPoint(k + 1, float(path.xy[k + 1, 0]), float(path.xy[k + 1, 1]),
                                           float(path.time[k + 1]), r))
            with_fix.reset(reset, reset_heading)
            r = with_fix.radius()
        radius[k + 1] = r
    return ErrorWalk(tuple(points), radius, radius_nf)

