"""Sensor time (gateway.nav.sensor_time): the clock-offset estimator and the per-id timeline.

Tolerances come from the construction, not from a run. Two facts of the
estimator (its module docstring derives them) give every bound used here.
The truth is ``L(t) = offset(t) + floor``, and every frame has
``y = arrival - t = L(t) + x`` with excess ``x >= 0``:

* **LP bound.** With at least 3 buckets, a drift within ``max_drift`` and no
  restart, the estimate at any ``t`` between the window's first and last
  bucket minima is within ``max(x_first, x_last)`` of ``L(t)``, where these
  are the excesses of the frames the estimator keeps for the oldest and
  newest bucket. The true line is feasible, so the fit is no lower than it
  at the middle, and the fit lies below both ends. What happens in the
  middle of the window (a 60 s backlog) does not enter.
* **Olson bound.** For any frame ``i`` added so far and ``t >= t_i``, the
  estimate never exceeds ``L(t) + x_i + (max_drift - drift) * (t - t_i) +
  SLACK``. The line lies below every kept minimum with a slope within
  ``+-max_drift``, and the anchor relaxes at ``max_drift``.
  ``SLACK = 2 * max_drift * bucket_s`` covers a frame that is not its
  bucket's kept minimum: the kept one has the least ``y - d * t`` for a
  drift estimate ``|d| <= max_drift``.

Counting convention: ``lost = count - previous count - 1``. Dropping 3000
frames makes the counter advance by 3001, so ``lost == 3000``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.nav.models import FloatArray
from gateway.nav.sensor_time import (
    Accepted,
    ClockConfig,
    ClockOffsetEstimator,
    Rejected,
    SensorTimeline,
    TimelineConfig,
)

M16 = 1 << 16  # IMU_RATE, IMU_ATTITUDE, DEPTH (protocols.can_frames.SAMPLE_COUNT_MODULUS)
M14 = 1 << 14  # DVL_VELOCITY, DVL_STATUS
FLOOR = 0.012  # the delay floor: sensor latency plus the bus's minimum, s
CLOCK = ClockConfig()
MAX_DRIFT = CLOCK.max_drift
SLACK = 2 * MAX_DRIFT * CLOCK.bucket_s


# ----------------------------------------------------------------------------- constructions


@dataclass
class Stream:
    """Frames of one sensor: sensor times, arrivals, and the truth line ``L(t)`` they came from."""

    t: FloatArray
    arrival: FloatArray
    offset0: float
    drift: float

    def truth(self, t: float) -> float:
        return self.offset0 + self.drift * t + FLOOR

    @property
    def excess(self) -> FloatArray:
        return np.asarray(self.arrival - self.t - (self.offset0 + self.drift * self.t + FLOOR), dtype=np.float64)


def stream(rng: np.random.Generator, *, seconds: float, rate: float, drift: float = 0.0,
           jitter: float = 0.004, burst_every: float | None = None, burst_len: int = 50,
           starve: tuple[float, float] | None = None, extra: FloatArray | None = None,
           fifo: bool = True) -> Stream:
    """A sensor's frames over a FIFO link: delay = floor + exponential jitter (+ ``extra``).

    ``burst_every``: now and then ``burst_len`` frames are held and delivered
    together with the last of them. ``starve=(start, length)``: the receiver
    gets nothing for ``length`` s, then the whole backlog at once.
    Arrivals are made non-decreasing (a FIFO never overtakes) unless ``fifo`` is false.
    """
    t = np.arange(round(seconds * rate)) / rate + 1000.0  # the sensor clock's epoch is arbitrary
    offset0 = 5000.0
    delay = FLOOR + rng.exponential(jitter, t.size)
    if extra is not None:
        delay = delay + extra
    arrival = t + offset0 + drift * t + delay
    if burst_every is not None:
        i = 0
        while i < t.size:
            i += int(rng.integers(1, int(2 * burst_every * rate)))
            j = min(i + burst_len, t.size)
            if j > i:
                arrival[i:j] = arrival[j - 1]
            i = j
    if starve is not None:
        held = (t >= t[0] + starve[0]) & (t < t[0] + starve[0] + starve[1])
        arrival[held] = arrival[held].max()
    return Stream(t, np.maximum.accumulate(arrival) if fifo else arrival, offset0, drift)


@dataclass
class Window:
    """The estimator's bucket minima, rebuilt from the construction, for the LP bound."""

    config: ClockConfig
    kept: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # key -> (y, t, excess)
    newest: int | None = None
    restarts: int = 0

    def follow(self, est: ClockOffsetEstimator) -> None:
        """Call after ``est.add``, before :meth:`add`: a step down restarted the estimator's window."""
        if est.restarts != self.restarts:
            self.restarts = est.restarts
            self.kept.clear()

    def add(self, t: float, y: float, excess: float, drift: float) -> None:
        """``drift``: the estimator's drift as it compares the frame (read before ``est.add``)."""
        key = math.floor(t / self.config.bucket_s)
        self.newest = key if self.newest is None else max(self.newest, key)
        if key not in self.kept or y - drift * t < self.kept[key][0] - drift * self.kept[key][1]:
            self.kept[key] = (y, t, excess)
        assert self.newest is not None
        for k in [k for k in self.kept if k <= self.newest - self.config.window_buckets]:
            del self.kept[k]

    def ends(self) -> tuple[int, float, float, float]:
        """(buckets, t_first, t_last, LP bound = max(x_first, x_last))."""
        keys = sorted(self.kept)
        first, last = self.kept[keys[0]], self.kept[keys[-1]]
        return len(keys), first[1], last[1], max(first[2], last[2])


def check_lp_bound(s: Stream, est: ClockOffsetEstimator, window: Window, k: int) -> None:
    buckets, t_first, t_last, bound = window.ends()
    if buckets < CLOCK.min_drift_buckets:
        return
    for t in (t_first, 0.5 * (t_first + t_last), t_last):
        error = est.offset(t) - s.truth(t)
        assert abs(error) <= bound + 1e-9, (k, t, error, bound)
    # the slope error follows: both ends within the bound, over the span
    assert abs(est.drift - s.drift) <= 2 * bound / (t_last - t_first) + 1e-12


def run_estimator(s: Stream, config: ClockConfig = CLOCK,
                  check_every: int = 1) -> tuple[ClockOffsetEstimator, Window]:
    """Feed the stream and check both bounds at every frame (the LP one every ``check_every``)."""
    est = ClockOffsetEstimator(config)
    window = Window(config)
    rate = config.max_drift - s.drift  # how fast the Olson bound relaxes against the truth
    olson = math.inf  # min over frames of (x_i - rate * t_i): the bound is olson + rate * t + SLACK
    excess = s.excess
    for k in range(s.t.size):
        t, arrival, x = float(s.t[k]), float(s.arrival[k]), float(excess[k])
        drift = est.drift
        est.add(t, arrival)
        window.follow(est)
        window.add(t, arrival - t, x, drift)
        olson = min(olson, x - rate * t)
        error = est.offset(t) - s.truth(t)
        assert error <= olson + rate * t + 2 * config.max_drift * config.bucket_s + 1e-9, (k, error)
        if k % check_every == 0:
            check_lp_bound(s, est, window, k)
    check_lp_bound(s, est, window, s.t.size)
    return est, window


# ----------------------------------------------------------------------------- the estimator


def test_bursty_arrival_keeps_to_the_lp_bound() -> None:
    """Bursts of 50 frames arriving together and a 60 s starvation do not move the estimate."""
    rng = np.random.default_rng(11)
    s = stream(rng, seconds=1500, rate=20.0, burst_every=15.0, starve=(600.0, 60.0))
    assert s.excess.max() > 59.0  # the construction did starve: a frame 60 s late
    _, window = run_estimator(s)
    # what bounds the error is the jitter at the window's two ends, not the minute of backlog
    assert window.ends()[3] < 0.05


@pytest.mark.parametrize("ppm", [100.0, -100.0, 200.0])
def test_drift_is_tracked(ppm: float) -> None:
    """100 ppm either way, and the bound itself: within the LP bound, the drift to 2 bound / span."""
    rng = np.random.default_rng(12)
    s = stream(rng, seconds=1200, rate=10.0, drift=ppm * 1e-6, burst_every=20.0)
    _, window = run_estimator(s)
    _, t_first, t_last, bound = window.ends()
    # the test exercises the drift: after 1200 s a 100 ppm clock is 0.12 s off, and the drift's
    # error bound is a small part of the drift
    assert 2 * bound / (t_last - t_first) < 0.2 * abs(ppm) * 1e-6


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), ppm=st.floats(-200.0, 200.0), jitter=st.floats(1e-4, 0.05),
       burst_every=st.one_of(st.none(), st.floats(3.0, 60.0)))
def test_bounds_hold_for_any_delays_and_drift(seed: int, ppm: float, jitter: float,
                                              burst_every: float | None) -> None:
    s = stream(np.random.default_rng(seed), seconds=500, rate=10.0, drift=ppm * 1e-6, jitter=jitter,
               burst_every=burst_every)
    run_estimator(s, check_every=7)


def test_step_up_in_delay_is_not_followed() -> None:
    """+2 s of delay from t_s on (the offset did not change): the estimate stays near the truth.

    It may rise at most by max_drift per second since the last frame at the old floor (Olson bound),
    and never by more than the step. A window (300 s) after the step that is <= 60 ms; a plain sliding
    minimum would be off by the whole 2 s there.
    """
    rng = np.random.default_rng(13)
    step, t_step, seconds, rate = 2.0, 400.0, 1100.0, 10.0
    n = round(seconds * rate)
    extra = np.where(np.arange(n) / rate >= t_step, step, 0.0)
    s = stream(rng, seconds=seconds, rate=rate, extra=extra, burst_every=20.0)
    est = ClockOffsetEstimator()
    window = Window(CLOCK)  # excesses relative to each frame's own level: 0 before the step, 2 s after
    last_floor = (-math.inf, 0.0)  # (t, excess) of the last frame before the step
    checked_after_window = False
    for k in range(n):
        t, arrival, x = float(s.t[k]), float(s.arrival[k]), float(s.excess[k])
        after = t - s.t[0] >= t_step
        drift = est.drift
        est.add(t, arrival)
        window.follow(est)
        window.add(t, arrival - t, x - (step if after else 0.0), drift)
        if not after:
            last_floor = (t, x)
        error = est.offset(t) - s.truth(t)
        assert error <= x + SLACK + 1e-9  # never more than the step (plus this frame's jitter)
        assert error <= last_floor[1] + MAX_DRIFT * (t - last_floor[0]) + SLACK + 1e-9
        if after and not checked_after_window and t - s.t[0] >= t_step + CLOCK.window_s:
            assert error <= last_floor[1] + MAX_DRIFT * (CLOCK.window_s + 1 / rate) + SLACK + 1e-9
            checked_after_window = True
        # not below the truth: at the newest kept minimum the true line (mixed window: the oldest
        # bucket is at the old level) or the true line + step (only new buckets) is feasible, and the
        # anchor is never below the truth
        buckets, _, t_last, _ = window.ends()
        if buckets >= CLOCK.min_drift_buckets:
            x_first = window.kept[min(window.kept)][2]
            assert est.offset(t_last) - s.truth(t_last) >= -x_first - 1e-9
    assert checked_after_window and est.restarts == 0
    assert est.offset(float(s.t[-1])) - s.truth(float(s.t[-1])) < 0.2 * step  # not followed


@pytest.mark.parametrize("fifo", [True, False], ids=["queue-drains", "floor-changes"])
def test_step_down_in_delay_is_taken_at_once(fifo: bool) -> None:
    """Frames 2 s late until t_s (the first ones came from a backlog), then on time: followed at once.

    Through a FIFO the backlog drains (the frames after the step cannot overtake it), and each drained
    frame is a new step down. Without one (the receive path changed) the delay drops at once.
    Either way the estimate never exceeds what the newest frame proves: this is the Olson bound at
    ``t = t_i``, which the run checks at every frame. At the end the LP bound is the jitter again, not
    the 2 s.
    """
    rng = np.random.default_rng(14)
    step, t_step, seconds, rate = 2.0, 400.0, 800.0, 10.0
    n = round(seconds * rate)
    extra = np.where(np.arange(n) / rate < t_step, step, 0.0)
    s = stream(rng, seconds=seconds, rate=rate, extra=extra, jitter=0.002, fifo=fifo)
    est, window = run_estimator(s)
    assert s.excess[: round(t_step * rate)].min() > step  # the construction: the first floor was 2 s off
    buckets, _, _, bound = window.ends()
    assert buckets >= CLOCK.min_drift_buckets and bound < 0.05 * step
    if fifo:
        assert est.restarts >= 1
    else:
        assert est.restarts == 1  # once, on the first frame after the step


def test_step_down_restart_keeps_the_drift() -> None:
    """After the restart, while the new window has fewer than 3 buckets, the drift is the old one."""
    rng = np.random.default_rng(15)
    n, t_step = 8000, 400.0
    extra = np.where(np.arange(n) / 10.0 < t_step, 2.0, 0.0)
    s = stream(rng, seconds=800, rate=10.0, drift=80e-6, extra=extra, jitter=0.002, fifo=False)
    est = ClockOffsetEstimator()
    k_step = round(t_step * 10.0)
    for k in range(k_step):
        est.add(float(s.t[k]), float(s.arrival[k]))
    before = est.drift
    est.add(float(s.t[k_step]), float(s.arrival[k_step]))
    assert est.restarts == 1 and est.drift == before
    assert abs(before - 80e-6) < 20e-6


def test_estimator_refuses_bad_input() -> None:
    est = ClockOffsetEstimator()
    with pytest.raises(LookupError, match="no sample yet"):
        est.offset(0.0)
    with pytest.raises(ValueError, match="arrival"):
        est.add(0.0, math.nan)
    with pytest.raises(ValueError, match="window_s"):
        ClockConfig(bucket_s=10.0, window_s=20.0)
    with pytest.raises(ValueError, match="max_drift_ppm"):
        ClockConfig(max_drift_ppm=-1.0)


# ----------------------------------------------------------------------------- the timeline


IMU = TimelineConfig(rate_hz=10.0, modulus=M16, latency_s=FLOOR)
IMU_MISSION = TimelineConfig(rate_hz=10.0, modulus=M16, sync="mission")
DVL = TimelineConfig(rate_hz=5.0, modulus=M14, latency_s=FLOOR)


@dataclass
class Sensor:
    """A genuine sensor: sample k valid at ``epoch + k / rate`` of its clock, i.e. mission ``offset + ...``."""

    config: TimelineConfig
    first: int = 0
    offset: float = 0.0  # mission time of its count 0 (0 in mission mode)
    jitter: float = 0.005  # uniform in [0, jitter]: bounded, so the time bound below is a bound
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(3))
    received: float = -math.inf  # the last arrival: one receive path is a FIFO
    largest_excess: float = 0.0  # the largest delay beyond the floor handed out so far
    olson: float = math.inf  # min over arrivals of (excess - max_drift * validity), for the Olson bound
    olson_at: dict[int, float] = field(default_factory=dict)  # its value when sample k was handed out

    def validity(self, k: int) -> float:
        return self.offset + k / self.config.rate_hz

    def raw(self, k: int) -> int:
        return k % self.config.modulus

    def arrival(self, k: int, extra: float = 0.0) -> float:
        """Arrival of sample k: floor + jitter + ``extra``, never before the previous one (FIFO)."""
        natural = self.validity(k) + self.config.latency_s + float(self.rng.uniform(0.0, self.jitter)) + extra
        self.received = max(self.received, natural)
        excess = self.received - self.validity(k) - self.config.latency_s
        self.largest_excess = max(self.largest_excess, excess)
        self.olson = min(self.olson, excess - MAX_DRIFT * self.validity(k))
        self.olson_at[k] = self.olson
        return self.received


def feed(tl: SensorTimeline, sensor: Sensor, ks: range | list[int], extra: float = 0.0) -> list[Accepted]:
    out = []
    for k in ks:
        r = tl.observe(sensor.raw(k), sensor.arrival(k, extra))
        assert isinstance(r, Accepted), (k, r)
        out.append(r)
    return out


def time_tol(tl: SensorTimeline, sensor: Sensor) -> float:
    """The time's error bound: exact in mission mode; in estimate mode, with excesses <= J (the jitter)
    and no true drift, J from the LP bound plus J for a bucket of extrapolation at the slope error
    (<= 2 J / span, span >= 20 s), and after a window restart 2 J more for the carried slope over 30 s."""
    return 1e-9 if tl.config.sync == "mission" else 4 * sensor.jitter + 1e-9


def time_error_ok(tl: SensorTimeline, sensor: Sensor, r: Accepted, k: int) -> bool:
    """The general bounds, for any delays (every frame handed out accepted, no true drift, no resync).

    Above: the Olson bound over the frames so far. Below: the fit is never under the truth at the
    window's middle (the truth is feasible) and its slope errs by at most max_drift, over at most half a
    window and a bucket beyond it; the anchor is never under the truth.
    """
    error = r.time - sensor.validity(k)
    if tl.config.sync == "mission":
        return abs(error) <= 1e-9
    upper = sensor.olson_at[k] + MAX_DRIFT * sensor.validity(k) + SLACK + 1e-9
    lower = -MAX_DRIFT * (CLOCK.window_s / 2 + CLOCK.bucket_s) - 1e-9
    return lower <= error <= upper


@pytest.mark.parametrize("config", [IMU, IMU_MISSION, DVL], ids=["imu", "imu-mission", "dvl-14bit"])
def test_counter_wraps_around(config: TimelineConfig) -> None:
    start = 3 * config.modulus - 40  # mission mode: far into the mission, a few wraps already
    sensor = Sensor(config, offset=0.0 if config.sync == "mission" else 777.0)
    tl = SensorTimeline(config)
    for r, k in zip(feed(tl, sensor, range(start, start + 100)), range(start, start + 100), strict=True):
        expected = k if config.sync == "mission" else k - start + sensor.raw(start)
        assert r.count == expected and r.lost == 0
        assert abs(r.time - sensor.validity(k)) <= time_tol(tl, sensor)
    assert tl.lost == 0 and tl.rejected == 0


@pytest.mark.parametrize("config", [IMU, IMU_MISSION, DVL], ids=["imu", "imu-mission", "dvl-14bit"])
@pytest.mark.parametrize("dropped", [3000, "wrap+"], ids=["3000", "more-than-a-wrap"])
def test_gap_is_counted_from_sensor_time(config: TimelineConfig, dropped: int | str) -> None:
    """3000 frames dropped: lost == 3000 (the counter advanced by 3001), not (3001 mod 2**16) - 1 or so."""
    gap = int(dropped) if isinstance(dropped, int) else config.modulus + 1234  # 1.02 wraps
    sensor = Sensor(config, offset=0.0 if config.sync == "mission" else 321.0)
    tl = SensorTimeline(config)
    feed(tl, sensor, range(100, 200))
    after = feed(tl, sensor, range(200 + gap, 220 + gap))
    assert after[0].lost == gap
    assert all(r.lost == 0 for r in after[1:])
    assert tl.lost == gap
    assert abs(after[0].time - sensor.validity(200 + gap)) <= time_tol(tl, sensor)


def test_gap_with_a_drifting_clock() -> None:
    """100 ppm over a gap of 1.2 wraps (7900 s): the count from the extrapolated offset is still exact."""
    config = IMU
    rng = np.random.default_rng(5)
    tl = SensorTimeline(config)
    drift = 100e-6

    def arrival(k: int) -> float:
        return 50.0 + k / 10.0 * (1 + drift) + FLOOR + float(rng.uniform(0.0, 0.005))

    for k in range(4000):  # 400 s: a full window, the drift estimated
        assert isinstance(tl.observe(k % M16, arrival(k)), Accepted)
    k = 4000 + 79_000
    r = tl.observe(k % M16, arrival(k))
    assert isinstance(r, Accepted) and r.lost == 79_000
    # the window was evicted by the gap: the time is this frame's own bound, within its jitter above
    # the truth and the carried drift error (<= 2 * 5 ms / 390 s) over a bucket below it
    assert -0.005 <= r.time - (50.0 + k / 10.0 * (1 + drift)) <= 0.005 + 1e-9


def test_a_backlog_is_timed_by_its_counter_not_by_its_arrival() -> None:
    """60 s of frames arriving in one burst (a stopped process): each keeps its own time of validity."""
    for config in (IMU, IMU_MISSION):
        sensor = Sensor(config, offset=0.0 if config.sync == "mission" else 99.0)
        tl = SensorTimeline(config)
        feed(tl, sensor, range(0, 3000))
        burst_arrival = sensor.arrival(3600)
        for k in range(3000, 3600):
            r = tl.observe(sensor.raw(k), burst_arrival)
            assert isinstance(r, Accepted) and r.lost == 0
            assert abs(r.time - sensor.validity(k)) <= time_tol(tl, sensor)
        assert tl.lost == 0


def test_duplicates_and_out_of_order_frames_are_rejected_and_leave_the_timeline() -> None:
    sensor = Sensor(IMU, offset=10.0)
    tl = SensorTimeline(IMU)
    feed(tl, sensor, range(50))
    dup = tl.observe(sensor.raw(49), sensor.arrival(49) + 0.01)
    assert isinstance(dup, Rejected) and dup.kind == "order" and "duplicate" in dup.reason
    r = tl.observe(sensor.raw(51), sensor.arrival(51))
    assert isinstance(r, Accepted) and r.lost == 1  # 50 has not come (yet)
    late = tl.observe(sensor.raw(50), sensor.arrival(50) + 0.02)
    assert isinstance(late, Rejected) and late.kind == "order" and "out of order" in late.reason
    r = tl.observe(sensor.raw(52), sensor.arrival(52))
    assert isinstance(r, Accepted) and r.lost == 0 and r.count == 52
    assert (tl.accepted, tl.rejected, tl.lost) == (52, 2, 1)


def test_future_and_late_frames_at_the_limits() -> None:
    """Mission mode (offset 0, known exactly): just inside each limit accepted, just outside rejected."""
    config = TimelineConfig(rate_hz=10.0, modulus=M16, sync="mission", max_skew_s=0.1, max_delay_s=30.0)
    k = 5000
    t = k / 10.0
    cases = [
        (t - 0.099, Accepted),  # the frame arrives 99 ms before its count says it was taken
        (t - 0.101, Rejected),
        (t + 29.999, Accepted),  # 29.999 s in transit
        (t + 30.001, Rejected),
    ]
    for arrival, expected in cases:
        tl = SensorTimeline(config)
        r = tl.observe(k % M16, arrival)
        assert isinstance(r, expected), (arrival, r)
        if isinstance(r, Rejected):
            assert r.kind == ("future" if arrival < t else "late")
            assert tl.last_count is None
    # after a genuine series too: a frame 2 counts ahead of its arrival is from the future
    sensor = Sensor(config)
    tl = SensorTimeline(config)
    feed(tl, sensor, range(k, k + 20))
    r = tl.observe(sensor.raw(k + 22), sensor.validity(k + 20))
    assert isinstance(r, Rejected) and r.kind == "future"
    r = tl.observe(sensor.raw(k + 20), sensor.arrival(k + 20))
    assert isinstance(r, Accepted) and r.lost == 0


def test_future_frame_in_estimate_mode_does_not_pull_the_offset() -> None:
    sensor = Sensor(IMU, offset=500.0)
    tl = SensorTimeline(IMU)
    feed(tl, sensor, range(200))
    r = tl.observe(sensor.raw(205), sensor.arrival(200))  # 0.5 s ahead of its arrival
    assert isinstance(r, Rejected) and r.kind == "future"
    for a in feed(tl, sensor, range(200, 220)):
        assert abs(a.time - sensor.validity(a.count - sensor.raw(0))) <= time_tol(tl, sensor)


def run_with_foreign(config: TimelineConfig, foreign_raw: list[int], seed: int) -> tuple[SensorTimeline, int, int]:
    """Genuine frames k = 10.. with one foreign frame (random counter) before each of the first ones.

    Returns (timeline, foreign accepted, genuine rejected) and asserts the
    bounds. A foreign frame is accepted only with a count in (last, its
    arrival + skew], so it leads the genuine series by at most ``lead``
    counts: it marks at most ``lead - 1`` lost, makes at most ``lead``
    genuine frames rejected, and in estimate mode lowers the offset by at
    most the skew. Without an accepted foreign frame nothing is lost and
    nothing genuine is rejected.
    """
    rng = np.random.default_rng(seed)
    sensor = Sensor(config, offset=0.0 if config.sync == "mission" else 42.0, rng=rng)
    tl = SensorTimeline(config)
    lead = math.ceil((config.max_skew_s + 4 * sensor.jitter) * config.rate_hz) + 1
    foreign_ok = genuine_rejected = 0
    base = 0 if config.sync == "mission" else sensor.raw(10) - 10  # estimate mode: counts from the first raw
    feed(tl, sensor, range(10, 20))
    k = 20
    results: list[tuple[int, Accepted | Rejected]] = []
    for raw in foreign_raw:
        r = tl.observe(raw, sensor.arrival(k) - 0.5 / config.rate_hz)  # between two genuine frames
        foreign_ok += isinstance(r, Accepted)
        results.append((k, tl.observe(sensor.raw(k), sensor.arrival(k))))
        k += 1
    results += [(j, tl.observe(sensor.raw(j), sensor.arrival(j))) for j in range(k, k + lead + 10)]
    genuine_rejected = sum(isinstance(r, Rejected) for _, r in results)
    assert all(isinstance(r, Accepted) and r.lost == 0 for _, r in results[-10:])
    assert tl.lost <= foreign_ok * (lead - 1)
    assert genuine_rejected <= foreign_ok * lead
    skew = config.max_skew_s if foreign_ok and config.sync == "estimate" else 0.0
    for j, r in results:
        if isinstance(r, Accepted):
            assert r.count == j + base
            assert -skew - time_tol(tl, sensor) <= r.time - sensor.validity(j) <= time_tol(tl, sensor)
    return tl, foreign_ok, genuine_rejected


@pytest.mark.parametrize("config", [IMU, IMU_MISSION, DVL], ids=["imu", "imu-mission", "dvl-14bit"])
def test_foreign_frames_count_nothing_lost(config: TimelineConfig) -> None:
    """1000 foreign frames with random counters among genuine ones.

    The window a random counter must hit is about (jitter + skew) * rate ~ 2
    counts of 2**16 (2**14), so the expected number accepted is ~0.03
    (0.12): the bound asserted is 2, whose probability of being exceeded is
    below 1e-3. With none accepted, lost is exactly 0.
    """
    rng = np.random.default_rng(21)
    foreign = [int(v) for v in rng.integers(0, config.modulus, 1000)]
    tl, accepted, rejected = run_with_foreign(config, foreign, seed=22)
    assert accepted <= 2
    if accepted == 0:
        assert tl.lost == 0 and rejected == 0
    assert tl.resyncs == 0


@settings(max_examples=40, deadline=None)
@given(foreign=st.lists(st.integers(0, M16 - 1), min_size=1, max_size=60), seed=st.integers(0, 1000))
def test_foreign_frames_never_do_more_than_their_bound(foreign: list[int], seed: int) -> None:
    run_with_foreign(IMU, foreign, seed)
    run_with_foreign(IMU_MISSION, foreign, seed)


def test_foreign_counter_just_ahead_is_the_worst_case_and_stays_bounded() -> None:
    """The one foreign counter that can be accepted (just ahead of the genuine one) costs a few frames, once."""
    sensor = Sensor(IMU_MISSION)
    tl = SensorTimeline(IMU_MISSION)
    feed(tl, sensor, range(1000, 1100))
    r = tl.observe(sensor.raw(1101), sensor.validity(1100) + 0.001)  # 0.099 s ahead: within the skew
    assert isinstance(r, Accepted) and r.lost == 1  # it skipped 1100, which now comes too late
    assert isinstance(tl.observe(sensor.raw(1100), sensor.arrival(1100)), Rejected)
    after = feed(tl, sensor, range(1102, 1110))
    assert [a.lost for a in after] == [0] * 8 and tl.lost == 1 and tl.rejected == 1


@pytest.mark.parametrize("config", [IMU, DVL], ids=["imu", "dvl-14bit"])
def test_sensor_restart_resynchronises(config: TimelineConfig) -> None:
    """The sensor restarts: new counter, new clock offset. resync_frames - 1 rejected, then resynced."""
    old = Sensor(config, offset=100.0)
    tl = SensorTimeline(config)
    feed(tl, old, range(5000, 6000))
    restart = old.validity(6000) + 3.0  # it comes back 3 s later, counting from 17
    new = Sensor(config, offset=restart - 17 / config.rate_hz, rng=np.random.default_rng(8))
    results = [tl.observe(new.raw(k), new.arrival(k)) for k in range(17, 17 + config.resync_frames + 30)]
    n = config.resync_frames
    assert all(isinstance(r, Rejected) for r in results[: n - 1])
    first = results[n - 1]
    assert isinstance(first, Accepted) and first.resynced and first.lost == 0
    assert all(isinstance(r, Accepted) and not r.resynced and r.lost == 0 for r in results[n:])
    for k, r in zip(range(17, 17 + len(results)), results, strict=True):
        if isinstance(r, Accepted):
            assert abs(r.time - new.validity(k)) <= time_tol(tl, new)
    assert tl.resyncs == 1 and tl.lost == 0


def test_a_burst_never_looks_like_a_restart() -> None:
    """Frames with a random counter delivered together are not consistent: no resync, however many."""
    sensor = Sensor(IMU, offset=100.0)
    tl = SensorTimeline(IMU)
    feed(tl, sensor, range(100))
    arrival = sensor.arrival(100)
    for j in range(3 * IMU.resync_frames):  # a foreign series counting at the rate, all arriving at once
        assert isinstance(tl.observe((30_000 + j) % M16, arrival), Rejected)
    assert tl.resyncs == 0
    assert feed(tl, sensor, range(100, 110))[0].lost == 0  # the last genuine frame was 99


def test_start_in_a_backlog_then_on_time_frames_resync() -> None:
    """Estimate mode: the first frame 5 s late initialises the offset 5 s high; on-time frames then
    look like frames from the future and are taken after resync_frames (module docstring)."""
    sensor = Sensor(IMU, offset=60.0)
    tl = SensorTimeline(IMU)
    assert isinstance(tl.observe(sensor.raw(0), sensor.arrival(0, extra=5.0)), Accepted)
    results = [tl.observe(sensor.raw(k), sensor.arrival(k)) for k in range(60, 60 + IMU.resync_frames + 5)]
    assert all(isinstance(r, Rejected) and r.kind == "future" for r in results[: IMU.resync_frames - 1])
    r = results[IMU.resync_frames - 1]
    assert isinstance(r, Accepted) and r.resynced
    last = results[-1]
    assert isinstance(last, Accepted)
    assert abs(last.time - sensor.validity(60 + len(results) - 1)) <= time_tol(tl, sensor)


def test_mission_mode_resyncs_only_on_frames_whose_time_is_right() -> None:
    """Mission mode: a sensor whose counts went back 3 s (valid times, wrong order) is re-based after
    resync_frames; one whose counts are from the future never is (offset 0 is the definition)."""
    sensor = Sensor(IMU_MISSION)
    tl = SensorTimeline(IMU_MISSION)
    feed(tl, sensor, range(1000, 1100))
    back = [tl.observe(sensor.raw(k - 30), sensor.arrival(k)) for k in range(1100, 1100 + IMU_MISSION.resync_frames)]
    assert all(isinstance(r, Rejected) and r.kind == "order" for r in back[:-1])
    assert isinstance(back[-1], Accepted) and back[-1].resynced and back[-1].count == 1100 + 9 - 30
    ahead = [tl.observe(sensor.raw(k + 30), sensor.arrival(k)) for k in range(1110, 1150)]
    assert all(isinstance(r, Rejected) and r.kind == "future" for r in ahead)
    assert tl.resyncs == 1


@pytest.mark.parametrize("sync", ["estimate", "mission"])
def test_unwrapping_covers_the_whole_acceptance_window(sync: str) -> None:
    """A DVL (2**14 at 5 Hz: a wrap every 3277 s) allowed 2900 s of delay: a frame 2500 s late, more
    than half a wrap, is still counted right. The count is unwrapped around the middle of the times a
    frame may have, not around its arrival, whose nearest congruent count would be a wrap ahead."""
    config = TimelineConfig(rate_hz=5.0, modulus=M14, sync=sync, max_delay_s=2900.0)  # type: ignore[arg-type]
    sensor = Sensor(config, offset=0.0 if sync == "mission" else 600.0)
    tl = SensorTimeline(config)
    first = 40_000 if sync == "mission" else 0
    feed(tl, sensor, range(first, first + 100))
    r = tl.observe(sensor.raw(first + 100), sensor.arrival(first + 100, extra=2500.0))
    assert isinstance(r, Accepted) and r.lost == 0
    assert abs(r.time - sensor.validity(first + 100)) <= time_tol(tl, sensor)


def test_mission_mode_time_is_the_count() -> None:
    config = TimelineConfig(rate_hz=5.0, modulus=M14, sync="mission", latency_s=0.05)
    tl = SensorTimeline(config)
    for k in range(2 * M14, 2 * M14 + 30):
        r = tl.observe(k % M14, k / 5.0 + 0.3)
        assert isinstance(r, Accepted) and r.count == k and r.time == pytest.approx(k / 5.0 - 0.05, abs=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       gaps=st.lists(st.one_of(st.integers(0, 5), st.integers(200, 5000), st.integers(65_536, 70_000)),
                     min_size=1, max_size=8),
       mission=st.booleans())
def test_lost_equals_dropped_for_any_gaps(seed: int, gaps: list[int], mission: bool) -> None:
    """Any pattern of drops (a few, thousands, more than a wrap): lost == dropped, nothing rejected."""
    config = IMU_MISSION if mission else IMU
    rng = np.random.default_rng(seed)
    sensor = Sensor(config, offset=0.0 if mission else 1e4 * rng.random(), rng=rng)
    tl = SensorTimeline(config)
    k = int(rng.integers(0, 10 * M16)) if mission else int(rng.integers(0, M16))
    base = 0 if mission else sensor.raw(k) - k
    dropped = 0
    for gap in gaps:
        for r in feed(tl, sensor, range(k, k + 15)):
            assert abs(r.time - sensor.validity(r.count - base)) <= time_tol(tl, sensor)
        k += 15 + gap
        dropped += gap
    feed(tl, sensor, range(k, k + 3))
    assert tl.lost == dropped
    assert tl.rejected == 0 and tl.resyncs == 0


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), mission=st.booleans(),
       groups=st.lists(st.tuples(st.integers(0, 400), st.floats(0.0, 30.0)), min_size=1, max_size=8))
def test_late_groups_keep_their_times(seed: int, mission: bool, groups: list[tuple[int, float]]) -> None:
    """Groups of frames up to 30 s late through a FIFO (each group drains behind the one before it),
    with gaps up to 40 s (inside the window): every frame accepted, each at its own time, lost ==
    dropped. Estimate mode: within the general bounds (:func:`time_error_ok`); the drained groups
    may tilt the fit up by max_drift per second since the last frame at the floor, like a step up."""
    config = IMU_MISSION if mission else IMU
    rng = np.random.default_rng(seed)
    sensor = Sensor(config, offset=0.0 if mission else 1e4 * rng.random(), rng=rng)
    tl = SensorTimeline(config)
    k = int(rng.integers(0, 10 * M16)) if mission else int(rng.integers(0, M16))
    base = 0 if mission else sensor.raw(k) - k
    feed(tl, sensor, range(k, k + 400))  # 40 s on time: four buckets of floor frames
    k += 400
    dropped = 0
    for gap, late in groups:
        k += gap
        dropped += gap
        for r in feed(tl, sensor, range(k, k + 20), extra=late) + feed(tl, sensor, range(k + 20, k + 40)):
            assert time_error_ok(tl, sensor, r, r.count - base), (r, sensor.validity(r.count - base))
        k += 40
    assert tl.lost == dropped and tl.rejected == 0


def test_drain_with_a_skipped_count_after_the_window_was_lost_resyncs() -> None:
    """The documented limit. After a gap longer than the window the old floor bounds the offset only
    to within max_drift times the gap (here 5000 s: 1 s). If the first frames then come 0.5 s late,
    they set the offset, and if the backlog drains with a count missing, the frames after it lead
    their arrival: rejected as from the future. Once on time, they are consistent, so the restart
    rule takes them resync_frames frames later, at their right times."""
    sensor = Sensor(IMU, offset=77.0)
    tl = SensorTimeline(IMU)
    feed(tl, sensor, range(0, 600))
    k = 600 + 50_000
    feed(tl, sensor, range(k, k + 15), extra=0.5)
    k += 16  # one lost in the drain
    results = [tl.observe(sensor.raw(j), sensor.arrival(j)) for j in range(k, k + 40)]
    resynced = [i for i, r in enumerate(results) if isinstance(r, Accepted) and r.resynced]
    assert len(resynced) == 1 and tl.resyncs == 1
    i = resynced[0]
    drain = math.ceil(0.5 * IMU.rate_hz) + 1  # the frames the FIFO holds behind the late group
    assert IMU.resync_frames - 1 <= i <= drain + IMU.resync_frames  # on-time frames from the drain's end
    assert all(isinstance(r, Rejected) and r.kind == "future" for r in results[:i])
    for j, r in zip(range(k + i, k + 40), results[i:], strict=True):
        assert isinstance(r, Accepted) and r.lost == 0
        assert abs(r.time - sensor.validity(j)) <= time_tol(tl, sensor)


def test_drain_after_the_window_was_lost_is_taken_frame_by_frame() -> None:
    """The same without a missing count: each drained frame is the next count, leads the one before it
    by one sample period (0.1 s, more than this skew of 0.05 s) and is accepted thanks to the next
    count's allowance (module docstring); the offset comes down with the drain."""
    config = TimelineConfig(rate_hz=10.0, modulus=M16, latency_s=FLOOR, max_skew_s=0.05)
    sensor = Sensor(config, offset=77.0)
    tl = SensorTimeline(config)
    feed(tl, sensor, range(0, 600))
    k = 600 + 50_000
    feed(tl, sensor, range(k, k + 15), extra=0.5)
    after = feed(tl, sensor, range(k + 15, k + 40))  # FIFO: the first ones drain behind the late group
    assert all(r.lost == 0 for r in after) and tl.rejected == 0
    assert all(time_error_ok(tl, sensor, r, k + 15 + i) for i, r in enumerate(after))


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        TimelineConfig(rate_hz=0.0, modulus=M16)
    with pytest.raises(ValueError, match="modulus"):
        TimelineConfig(rate_hz=10.0, modulus=1)
    with pytest.raises(ValueError, match="sync"):
        TimelineConfig(rate_hz=10.0, modulus=M16, sync="gps")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_delay_s"):
        TimelineConfig(rate_hz=1000.0, modulus=M16)  # wraps every 65.5 s, less than 120 s of delay
    with pytest.raises(ValueError, match="resync_tolerance_s"):
        TimelineConfig(rate_hz=10.0, modulus=M16, resync_frames=2, resync_tolerance_s=0.2)
    with pytest.raises(ValueError, match="sample count"):
        SensorTimeline(IMU).observe(M16, 0.0)


# ----------------------------------------------------------------------------- issue 16: edges mutants found


def test_the_clock_configuration_edges() -> None:
    ClockConfig(min_drift_buckets=2)  # the fewest buckets a drift can be fitted through
    with pytest.raises(ValueError, match="min_drift_buckets"):
        ClockConfig(min_drift_buckets=1)
    ClockConfig(max_drift_ppm=1e5 * (1.0 - 1e-12))
    with pytest.raises(ValueError, match="max_drift_ppm"):
        ClockConfig(max_drift_ppm=1e5)  # [0, 1e5): 10 % is no crystal


def test_a_resync_tolerance_equal_to_the_frames_span_is_refused() -> None:
    """Two frames at 10 Hz span 0.1 s: a tolerance of 0.1 s would take two frames arriving together
    for a restart."""
    with pytest.raises(ValueError, match="resync_tolerance_s"):
        TimelineConfig(rate_hz=10.0, modulus=M16, resync_frames=2, resync_tolerance_s=0.1)
    TimelineConfig(rate_hz=10.0, modulus=M16, resync_frames=2, resync_tolerance_s=0.0999)


def test_a_step_down_of_exactly_step_down_s_does_not_restart_the_window() -> None:
    est = ClockOffsetEstimator(ClockConfig(step_down_s=0.5))
    est.add(0.0, 10.0)
    est.add(1.0, 10.5)  # 0.5 s below the offset of 10 s: "more than step_down_s" restarts, this does not
    assert est.restarts == 0 and est.offset(1.0) == 9.5
    est.add(2.0, 11.0 - 1e-6)
    assert est.restarts == 1


def test_a_frame_exactly_max_skew_ahead_of_its_arrival_is_accepted() -> None:
    """Mission mode at 10 Hz: count 15 is time 1.5 s, arriving at 1.0 s is 0.5 s ahead (exact in binary)."""
    config = TimelineConfig(rate_hz=10.0, modulus=M16, sync="mission", max_skew_s=0.5, max_delay_s=30.0)
    assert isinstance(SensorTimeline(config).observe(15, 1.0), Accepted)
    assert isinstance(SensorTimeline(config).observe(16, 1.0), Rejected)


def test_a_sensor_latency_does_not_loosen_the_future_check() -> None:
    """The latency moves a frame's validity earlier, not the time its count was read: count 13 (1.3 s)
    arriving at 1.0 s is 0.3 s ahead whatever the latency, beyond a skew of 0.1 s."""
    for latency in (0.0, 0.2):
        config = TimelineConfig(rate_hz=10.0, modulus=M16, sync="mission", max_skew_s=0.1, latency_s=latency)
        r = SensorTimeline(config).observe(13, 1.0)
        assert isinstance(r, Rejected) and r.kind == "future"
        ok = SensorTimeline(config).observe(10, 1.0)
        assert isinstance(ok, Accepted) and ok.time == pytest.approx(1.0 - latency)


def test_the_first_frame_is_not_a_resync_and_the_results_are_immutable() -> None:
    tl = SensorTimeline(TimelineConfig(rate_hz=10.0, modulus=M16))
    first = tl.observe(123, 50.0)
    assert isinstance(first, Accepted) and not first.resynced and tl.resyncs == 0
    rejected = tl.observe(123, 50.1)
    assert isinstance(rejected, Rejected)
    for obj, name in ((first, "time"), (rejected, "kind")):
        with pytest.raises(AttributeError):
            setattr(obj, name, None)


def test_the_lower_hull_is_every_point_below_all_chords_of_the_others() -> None:
    """Against a brute force: a point is a lower-hull vertex iff it lies strictly below every chord
    between a point before it and a point after it (random points: no three collinear)."""
    from gateway.nav.sensor_time import _lower_hull

    rng = np.random.default_rng(16)
    for _ in range(20):
        t = np.sort(rng.uniform(0.0, 100.0, 25))
        y = rng.normal(0.0, 1.0, 25) + 0.01 * t
        points = [(float(a), float(b)) for a, b in zip(t, y, strict=True)]
        want = [p for i, p in enumerate(points)
                if all(p[1] < a[1] + (b[1] - a[1]) * (p[0] - a[0]) / (b[0] - a[0])
                       for a in points[:i] for b in points[i + 1:])]
        assert _lower_hull(points) == want


def test_a_refused_frame_is_rejected_not_lost() -> None:
    """A frame that came but was refused (late, or from the future) is counted once, as rejected;
    lost counts only the samples that never came."""
    config = TimelineConfig(rate_hz=10.0, modulus=M16, sync="mission", max_skew_s=0.1, max_delay_s=30.0)
    sensor = Sensor(config)
    tl = SensorTimeline(config)
    feed(tl, sensor, range(1000, 1010))
    late = tl.observe(sensor.raw(1010), sensor.validity(1010) + 30.5)  # 30.5 s in transit
    assert isinstance(late, Rejected) and late.kind == "late"
    early = tl.observe(sensor.raw(1011), sensor.validity(1011) - 0.5)  # half a second before it was taken
    assert isinstance(early, Rejected) and early.kind == "future"
    r = tl.observe(sensor.raw(1013), sensor.arrival(1013))  # 1012 never comes
    assert isinstance(r, Accepted) and r.lost == 1
    assert (tl.accepted, tl.rejected, tl.lost) == (11, 2, 1)


def test_at_a_hull_vertex_the_supporting_slope_is_the_middle_of_its_two_edges() -> None:
    """Slopes -1, -0.5 and 0 (exact in binary): inside an edge its slope, at each inner vertex the mean
    of the edges either side (the last inner vertex too), beyond the ends the end edges'."""
    from gateway.nav.sensor_time import _supporting_slope

    hull = [(0.0, 0.0), (1.0, -1.0), (3.0, -2.0), (4.0, -2.0)]
    assert _supporting_slope(hull, 2.0) == -0.5
    assert _supporting_slope(hull, 1.0) == -0.75
    assert _supporting_slope(hull, 3.0) == -0.25
    assert _supporting_slope(hull, -1.0) == -1.0
    assert _supporting_slope(hull, 5.0) == 0.0
    assert _supporting_slope(hull[:3], 1.0) == -0.75  # three points: the one inner vertex


def test_the_next_count_may_lead_by_one_sample_period_and_no_more() -> None:
    """Estimate mode at 10 Hz, skew 0.1 s: the next count (last + 1) may lead its arrival by the skew
    plus one sample period (0.1 s), a later count by the skew alone, and the next count half a second
    ahead is from the future. The estimated offset is high by at most the jitter (5 ms)."""
    sensor = Sensor(IMU, offset=500.0)
    tl = SensorTimeline(IMU)
    feed(tl, sensor, range(200))
    after = tl.observe(sensor.raw(201), sensor.validity(201) + IMU.latency_s - 0.15)  # not the next count
    assert isinstance(after, Rejected) and after.kind == "future"
    ahead = tl.observe(sensor.raw(200), sensor.validity(200) + IMU.latency_s - 0.5)
    assert isinstance(ahead, Rejected) and ahead.kind == "future"
    r = tl.observe(sensor.raw(200), sensor.validity(200) + IMU.latency_s - 0.15)
    assert isinstance(r, Accepted) and r.count == 200 and r.lost == 0


@pytest.mark.parametrize(("spread", "resynced"), [(0.25, True), (0.25 + 2.0**-6, False)])
def test_a_restart_whose_frames_spread_by_exactly_the_tolerance_is_consistent(spread: float,
                                                                               resynced: bool) -> None:
    """At 8 Hz every count time is exact in binary: a restarted sensor's 4 frames (counts 17..20) whose
    arrival minus count time spreads by exactly resync_tolerance_s (0.25 s) resynchronise on the 4th;
    a 64th of a second more and the 4th starts a new run instead."""
    config = TimelineConfig(rate_hz=8.0, modulus=M16, resync_frames=4, resync_tolerance_s=0.25)
    tl = SensorTimeline(config)
    feed(tl, Sensor(config, offset=100.0), range(400))
    arrivals = [200.0, 200.125, 200.25, 200.375 + spread]  # on time from 200 s, the last one late
    results = [tl.observe(17 + j, a) for j, a in enumerate(arrivals)]
    assert all(isinstance(r, Rejected) and r.kind == "order" for r in results[:3])
    last = results[3]
    assert isinstance(last, Accepted if resynced else Rejected), last
    assert tl.resyncs == (1 if resynced else 0)
    if isinstance(last, Accepted):
        assert last.resynced and last.count == 20
