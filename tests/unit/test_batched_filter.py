"""The batched filter equals filterpy's, step by step, on identical inputs."""

from __future__ import annotations

import math

import numpy as np

from gateway.nav import models
from gateway.nav.batched import BatchedNavFilter
from gateway.nav.filter import FilterParams, NavFilter


def test_batched_filter_equals_filterpy_step_by_step() -> None:
    rng = np.random.default_rng(11)
    params = FilterParams()
    runs = 6
    x0 = np.column_stack([rng.normal(0, 5, runs), rng.normal(0, 5, runs), rng.uniform(-3, 3, runs),
                          rng.normal(0, 0.02, runs), rng.normal(0, 0.003, runs)])
    p0 = np.diag([4.0, 4.0, math.radians(10) ** 2, params.sigma_compass_bias**2, params.sigma_scale**2])
    singles = [NavFilter(x0[r], p0, params) for r in range(runs)]
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params)
    beacon = np.array([150.0, 40.0])
    dz = 30.0
    worst = 0.0
    for k in range(200):
        u = np.column_stack([rng.uniform(1.5, 3.0, runs), rng.normal(0, 0.05, runs)])
        dt = 1.0 if k % 7 else 0.4  # split steps, as around a fix
        batched.predict(u, dt)
        for r, f in enumerate(singles):
            f.predict(u[r], f.time + dt)
        heading = np.array([f.state().theta for f in singles]) + rng.normal(0, 0.01, runs)
        mask = rng.random(runs) < 0.8
        accepted, _ = batched.update_compass(heading, mask)
        for r, f in enumerate(singles):
            if mask[r]:
                assert f.update_compass(float(heading[r])).accepted == accepted[r]
        if k % 5 == 0:
            states = [f.state() for f in singles]
            slant = np.array([math.hypot(math.hypot(beacon[0] - s.x, beacon[1] - s.y), dz) for s in states])
            slant += rng.normal(0, 1.0, runs)
            az = np.array([math.atan2(beacon[1] - s.y, beacon[0] - s.x) - s.theta for s in states])
            az = (az + rng.normal(0, 0.01, runs) + math.pi) % (2 * math.pi) - math.pi
            mask = rng.random(runs) < 0.7
            accepted, _ = batched.update_usbl(slant, az, np.broadcast_to(beacon, (runs, 2)),
                                              np.full(runs, dz), mask)
            for r, f in enumerate(singles):
                if mask[r]:
                    assert f.update_usbl(float(slant[r]), float(az[r]), beacon, dz).accepted == accepted[r]
        for r, f in enumerate(singles):
            s = f.state()
            single = np.array([s.x, s.y, s.theta, s.compass_bias, s.scale])
            diff = single - batched.x[r]
            diff[2] = (diff[2] + math.pi) % (2 * math.pi) - math.pi
            worst = max(worst, float(np.abs(diff).max()), float(np.abs(s.covariance - batched.p[r]).max()))
    assert worst < 1e-9, worst


def test_gate_rejects_a_50_m_outlier_in_every_run() -> None:
    params = FilterParams()
    runs = 4
    x0 = np.zeros((runs, 5))
    p0 = np.broadcast_to(np.diag([4.0, 4.0, 1e-4, 1e-4, 1e-6]), (runs, 5, 5))
    f = BatchedNavFilter(x0, p0, params)
    slant = np.full(runs, math.hypot(100.0 + 50.0, 30.0))
    accepted, d2 = f.update_usbl(slant, np.zeros(runs), np.tile([100.0, 0.0], (runs, 1)),
                                 np.full(runs, 30.0), np.ones(runs, bool))
    assert not accepted.any()
    assert (d2 > 100).all()
    assert np.array_equal(f.x, x0)


def test_batched_filter_equals_filterpy_on_fixes_from_a_wide_prior() -> None:
    """The body-frame offset form (a beacon inside the position spread) is the same in both filters."""
    rng = np.random.default_rng(12)
    params = FilterParams()
    runs = 8
    beacon = np.array([40.0, 25.0])
    dz = 30.0
    x0 = np.column_stack([rng.normal(0, 30, runs), rng.normal(0, 30, runs), rng.uniform(-3, 3, runs),
                          rng.normal(0, 0.02, runs), rng.normal(0, 0.003, runs)])
    p0 = np.diag([40.0**2, 30.0**2, math.radians(3) ** 2, params.sigma_compass_bias**2, params.sigma_scale**2])
    singles = [NavFilter(x0[r], p0, params) for r in range(runs)]
    batched = BatchedNavFilter(x0, np.broadcast_to(p0, (runs, 5, 5)), params)
    offset_fixes = 0
    worst = 0.0
    for k in range(12):
        u = np.column_stack([rng.uniform(1.5, 3.0, runs), rng.normal(0, 0.05, runs)])
        batched.predict(u, 1.0)
        for r, f in enumerate(singles):
            f.predict(u[r], f.time + 1.0)
        states = [f.state() for f in singles]
        # fixes about the estimates, so that the gate passes them while the spread is wide
        horiz = np.array([math.hypot(beacon[0] - s.x, beacon[1] - s.y) for s in states]) + rng.normal(0, 1.0, runs)
        slant = np.hypot(horiz, dz)
        az = np.array([math.atan2(beacon[1] - s.y, beacon[0] - s.x) - s.theta for s in states])
        az = (az + rng.normal(0, 0.02, runs) + math.pi) % (2 * math.pi) - math.pi
        predicted = np.hypot(beacon[0] - batched.x[:, 0], beacon[1] - batched.x[:, 1])
        near = ~models.polar_usable(horiz, predicted, batched.p[:, :2, :2], params.polar_min_sigmas)
        mask = rng.random(runs) < 0.8
        offset_fixes += int((near & mask & models.bearing_usable(slant, dz, params.max_bearing_elevation_rad)).sum())
        accepted, _ = batched.update_usbl(slant, az, np.broadcast_to(beacon, (runs, 2)), np.full(runs, dz), mask,
                                          1.0 + k)
        for r, f in enumerate(singles):
            if mask[r]:
                assert f.update_usbl(float(slant[r]), float(az[r]), beacon, dz, 1.0 + k).accepted == accepted[r]
        for r, f in enumerate(singles):
            s = f.state()
            diff = np.array([s.x, s.y, s.theta, s.compass_bias, s.scale]) - batched.x[r]
            diff[2] = (diff[2] + math.pi) % (2 * math.pi) - math.pi
            worst = max(worst, float(np.abs(diff).max()), float(np.abs(s.covariance - batched.p[r]).max()))
    assert offset_fixes >= runs // 2, offset_fixes  # the form under test was taken (then the polar one)
    assert worst < 1e-9, worst
