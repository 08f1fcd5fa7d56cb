"""Eq. 9's USBL noise for one fix, compiled: for the loops that take fixes one at a time.

``models.usbl_noise`` is the reference (numpy, any shape). The batched
filter's compiled update (``batched_kernels``) and the planner's pass
predictor (``pass_prediction``) meet fixes one at a time inside compiled
loops, where a numpy call per fix, or per array of them, costs more than the
arithmetic; both call this, and the tests hold it to the reference. The algebra
is ``batched._usbl_noise``'s: the axis variances squared out rather than taken
as sigmas and squared, so it agrees with the reference to round-off.

This module imports numba (0.4 s): the gateway, which never predicts, does not import it.
"""

from __future__ import annotations

import math

import numba

from gateway.nav.models import FloatArray


@numba.njit(cache=True, error_model="numpy", inline="always")
def polar_noise(s: float, az: float, dz: float, usbl: FloatArray, noise: FloatArray) -> float:  # pragma: no cover
    """``R`` of ``[slant, azimuth]`` for a fix at slant range ``s``, azimuth ``az`` from the bow, the
    beacon ``dz`` below, into ``noise`` (2x2); returns the horizontal range (``models.horizontal_range``).
    ``usbl`` is ``models.UsblConstants.vector()``."""
    return polar_noise_cs(s, math.cos(az), math.sin(az), dz, usbl, noise)


@numba.njit(cache=True, error_model="numpy", inline="always")
def polar_noise_cs(s: float, cos_az: float, sin_az: float, dz: float, usbl: FloatArray,
                   noise: FloatArray) -> float:  # pragma: no cover
    """``polar_noise`` of the azimuth's cosine and sine: a caller that has the line of sight's
    direction need not take its angle only for this to take the angle's cosine and sine."""
    sound_speed, rel_c, timing, rel_phase, rho, floor = usbl[0], usbl[1], usbl[2], usbl[3], usbl[4], usbl[5]
    horiz = math.sqrt(max(s * s - dz * dz, 1e-6))
    ca = horiz * cos_az / s  # cosine to the array's x axis (bow)
    cb = horiz * sin_az / s  # to its y axis (starboard)
    cg = dz / s
    travel_time = s / sound_speed
    rel2 = (2.0 * rel_c) ** 2 + (timing / travel_time) ** 2 + rel_phase**2
    floor2 = floor**2
    scale = (1.0 + rho**2) * s * s
    vx = scale * (ca * ca * rel2 + floor2)
    vy = scale * (cb * cb * rel2 + floor2)
    vz = scale * (cg * cg * rel2 + floor2)
    px, py = -sin_az, cos_az  # the horizontal across the line of sight
    noise[0, 0] = vx * ca * ca + vy * cb * cb + vz * cg * cg
    noise[1, 1] = (vx * px * px + vy * py * py) / (horiz * horiz)
    noise[0, 1] = noise[1, 0] = (vx * ca * px + vy * cb * py) / horiz
    return horiz
