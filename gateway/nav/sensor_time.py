"""Sensor time: a frame's sample counter turned into its time of validity in mission time.

Why not the arrival time
------------------------
A frame's arrival is its time of validity plus a transport delay that is
never below the sensor's fixed latency but is otherwise unbounded and
bursty. A starved process gets a backlog of frames all at once, so their
arrival gaps are nearly zero and then one gap is tens of seconds. Integrating
a gyro rate or a DVL velocity over arrival gaps puts a minute of turning on
one sample. Every sensor frame therefore carries a sample counter that the
sensor increments once per sample at a known rate. Sample ``k`` is valid at
``k / rate_hz`` on the sensor's clock, and this module maps that clock to
mission time.

Two ways to map a sensor's clock (``TimelineConfig.sync``)
----------------------------------------------------------
* ``"mission"``: the sensor counts mission time from epoch 0 (the
  simulators, a sensor disciplined to the mission clock), so the offset is 0.
* ``"estimate"``: the sensor runs its own free-running clock (real hardware).
  :class:`ClockOffsetEstimator` estimates the offset from the frames'
  arrivals.

The clock-offset estimator
--------------------------
Each frame gives ``y = arrival - t_sensor = offset(t_sensor) + delay`` with
``delay >= d_min``. Every ``y`` is therefore an upper bound on
``offset + d_min``, and the frames that went through fastest lie on a line
of slope ``drift`` (the sensor's rate error) at ``offset + d_min``. Averaging
is wrong here, because one burst of frames 30 s late moves a mean by
seconds. What the estimator does instead:

* It keeps the minimum of each bucket of sensor time (``bucket_s``, 10 s)
  over a sliding window (``window_s``, 300 s), so memory and work stay
  bounded however high the frame rate. The minimum is drift-compensated: it
  is the frame of least ``y - drift * t``, with the drift as estimated when
  the frame is compared. Under a drift the least ``y`` is simply the
  bucket's earliest frame, and a line of that slope would pass above later
  frames of the bucket. With the compensation, the fitted line lies below
  every frame, not only below the kept ones, to within
  ``|slope - drift at comparison| * bucket_s``. That is 0 once the drift is
  steady and at most ``2 * max_drift * bucket_s`` (4 ms).
* It fits the line of the linear programme of Moon, Skelly and Towsley
  (*Estimation and removal of clock skew from network delay measurements*,
  INFOCOM 1999): the highest line, at the middle of the window, that lies
  below every bucket minimum. That line runs along the edge of the lower
  convex hull of the minima that straddles the middle. Its slope is the
  drift, and it is computed only with at least ``min_drift_buckets`` buckets;
  with fewer, the last drift is kept (initially 0). The slope is clipped to
  ``+-max_drift_ppm``, the bound on a sensor's clock error. Evaluating the
  line at the middle gives a tolerance the tests can compute. If the drift
  is within bound, the estimate is within ``eps`` of the truth over the
  whole window, where ``eps`` is the larger delay excess of the frames kept
  for the oldest and the newest bucket. The true line is feasible, so the
  fitted line is no lower than it at the middle and no higher than ``eps``
  above it at both ends. A backlog in between (a starved minute) does not
  enter.
* The offset is the line of that slope that touches the minima, and it is
  never above the bound the older, evicted minima still give (Olson, *A
  passive solution to the sensor synchronization problem*, IROS 2010): a
  minimum ``y_i`` at ``t_i`` bounds the offset at ``t`` by
  ``y_i + max_drift * |t - t_i|``. One anchor point holds that bound for all
  evicted minima.

Steps in the delay, and why they are handled differently
--------------------------------------------------------
* **Down** (frames suddenly arrive faster). A lower ``y`` is hard evidence,
  because no frame arrives before it was sent. The earlier minima were not
  the floor, or the sensor's clock stepped. The estimate follows at once:
  the line always lies below every minimum. When the new minimum is more
  than ``step_down_s`` below the estimate, the window restarts from it (the
  old minima go to the anchor) and keeps the drift, so the slope is not
  bent for half a window by minima that are now known to be loose.
* **Up** (every frame now takes longer). The true offset did not change,
  only the delay did, so the estimate should not follow. The old minima
  keep it where it was as long as they are in the window, and the anchor
  keeps it there after they leave. The one thing that can move it is the
  drift allowance. From one-way timestamps, a rise of the delay floor
  cannot be told from a sensor clock running slow within its bound, so the
  estimate rises by no more than ``max_drift`` per second of sensor time
  since the last minimum at the old floor, and never by more than the step.
  After a window of 300 s at the default 200 ppm that is at most 60 ms,
  however large the step. Following it at once, as a plain sliding minimum
  does when the old minima leave the window, would shift every later sample
  by the whole step.

The known fixed latency is not estimated here: :class:`SensorTimeline`
subtracts ``latency_s``.

The timeline
------------
:class:`SensorTimeline` (one per arbitration id) unwraps the counter, checks
each frame and counts the samples lost. The unwrapped count is the one
congruent to the raw count that is nearest the centre of the window of
times a frame may have (from ``max_delay_s`` before its arrival to
``max_skew_s`` after it). Centring on that window, rather than on the
arrival, means every count that could be accepted is found, even a delay of
more than half a wrap. A gap is therefore counted from sensor time, not
modulo the counter: 3000 frames or several wraps. The length of a gap does
not matter. What must stay below the wrap, less the acceptance window, is
the error of the offset extrapolated over it, at most
``2 * max_drift * gap``.

A frame is rejected, and the timeline is left as it was, when:

* its count is not after the last accepted one (a duplicate, or out of
  order);
* it would have arrived before it was sent (``future``): its time of
  validity plus the latency is more than ``max_skew_s`` after its arrival.
  In ``"estimate"`` mode an allowance of ``2 * max_drift`` times the time
  since the last frame is added for the drift extrapolated over a gap.
  The next count (``last + 1``) also gets one sample period. When a
  backlog drains after the offset was set from late frames (at start-up,
  or after a gap longer than the window), each drained frame leads the one
  before it by a sample period, and the frames come in receive order, so
  the next sample cannot lead the last accepted one by more. A stray frame
  that hits exactly that count lowers the offset by at most that period.
  If the drain also skips a count, the frames after the gap are rejected
  until the restart rule below takes them;
* its time of validity is more than ``max_delay_s`` before its arrival
  (``late``).

A frame from a foreign sender, or an injected one, has a random counter. It
is accepted only if that counter lands between the last accepted count and
its own arrival (plus the skew), which is a few counts out of 2**14 or
2**16. Even then it is bounded. It can only lead by the future check's
allowance (``max_skew_s``; in ``"estimate"`` mode plus the drift allowance,
and one sample period on the next count). So it marks at most that many
samples lost, makes at most that many genuine frames rejected, and lowers
an estimated offset by at most that much. The lost count is never a jump of
thousands.

**Sensor restart.** A restarted sensor's counter starts again somewhere
else, so its frames are rejected. After ``resync_frames`` consecutive
rejected frames that agree with each other (counts rising, and arrival
minus count time within ``resync_tolerance_s`` across them), the timeline
re-synchronises on them. In ``"estimate"`` mode it takes a new estimator
seeded with their times; in ``"mission"`` mode it only re-bases the last
count, and only on frames rejected for their order (a mission-mode sensor
whose times are out of the window is wrong, not restarted). The frame that
completes the run is returned as ``Accepted(resynced=True, lost=0)``: how
many samples a restart skipped is not known, and it is not a loss on the
bus. A burst of ``resync_frames`` frames arriving together can never look
consistent, because the configuration requires
``resync_tolerance_s < (resync_frames - 1) / rate_hz``.

In ``"estimate"`` mode the first frame initialises the offset. If it came
late (the gateway started during a backlog), the rest of the backlog drains
through the next-count allowance. Frames after a skipped count then look
like frames from the future, and are rejected until the restart rule takes
them: ``resync_frames`` frames later the timeline is right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Final, Literal, TypeAlias

__all__ = [
    "Accepted",
    "ClockConfig",
    "ClockOffsetEstimator",
    "RejectKind",
    "Rejected",
    "SensorTimeline",
    "SyncMode",
    "TimelineConfig",
]

SyncMode: TypeAlias = Literal["estimate", "mission"]
RejectKind: TypeAlias = Literal["order", "future", "late"]

_PPM: Final = 1e-6


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} is {value!r}; a finite number is required")


def _positive(name: str, value: float) -> None:
    _finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} is {value!r}; it must be > 0")


@dataclass(frozen=True, slots=True)
class ClockConfig:
    """Parameters of :class:`ClockOffsetEstimator` (see the module docstring).

    ``bucket_s`` is the bucket of sensor time that keeps one minimum (10 s).
    ``window_s`` is the sliding window of buckets the line is fitted to
    (300 s). ``max_drift_ppm`` is the bound on the sensor clock's rate error
    (200 ppm: a plain crystal over temperature and ageing). A sensor beyond
    it is mistracked, so set it from the data sheet. ``min_drift_buckets`` is
    the number of buckets before the drift is estimated (3).
    ``step_down_s`` is the size of a new minimum below the estimate that
    restarts the window (10 ms).
    """

    bucket_s: float = 10.0
    window_s: float = 300.0
    max_drift_ppm: float = 200.0
    min_drift_buckets: int = 3
    step_down_s: float = 0.01

    def __post_init__(self) -> None:
        _positive("bucket_s", self.bucket_s)
        _positive("window_s", self.window_s)
        _finite("max_drift_ppm", self.max_drift_ppm)
        _finite("step_down_s", self.step_down_s)
        if self.window_s < 3.0 * self.bucket_s:
            raise ValueError(
                f"window_s is {self.window_s!r} but bucket_s is {self.bucket_s!r}: "
                "the window must hold at least 3 buckets to estimate a drift"
            )
        if not 0.0 <= self.max_drift_ppm < 1e5:
            raise ValueError(f"max_drift_ppm is {self.max_drift_ppm!r}; it must be in [0, 1e5)")
        if isinstance(self.min_drift_buckets, bool) or not isinstance(self.min_drift_buckets, int) \
                or self.min_drift_buckets < 2:
            raise ValueError(f"min_drift_buckets is {self.min_drift_buckets!r}; an integer >= 2 is required")
        if self.step_down_s <= 0.0:
            raise ValueError(f"step_down_s is {self.step_down_s!r}; it must be > 0")

    @property
    def max_drift(self) -> float:
        """``max_drift_ppm`` as a rate (s/s)."""
        return self.max_drift_ppm * _PPM

    @property
    def window_buckets(self) -> int:
        """How many buckets the window holds (the newest, partial one included)."""
        return max(3, round(self.window_s / self.bucket_s))


@dataclass(frozen=True, slots=True)
class _Line:
    """``offset(t) = value + slope * (t - t_ref)``."""

    t_ref: float
    value: float
    slope: float

    def at(self, t: float) -> float:
        return self.value + self.slope * (t - self.t_ref)


def _lower_hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Lower convex hull (monotone chain) of points sorted by increasing, distinct ``t``."""
    hull: list[tuple[float, float]] = []
    for p in points:
        while len(hull) >= 2:
            (t0, y0), (t1, y1) = hull[-2], hull[-1]
            if (t1 - t0) * (p[1] - y0) - (y1 - y0) * (p[0] - t0) > 0.0:
                break
            hull.pop()
        hull.append(p)
    return hull


def _supporting_slope(hull: list[tuple[float, float]], t_mid: float) -> float:
    """The slope of the supporting line of the hull at ``t_mid`` (in the hull's span).

    At a vertex every slope between its two edges supports the hull; the
    middle of that interval is taken (the clipping afterwards keeps the
    result optimal, the objective being concave in the slope).
    """
    slopes = [(y1 - y0) / (t1 - t0) for (t0, y0), (t1, y1) in pairwise(hull)]
    for i, ((t0, _), (t1, _)) in enumerate(pairwise(hull)):
        if t0 < t_mid < t1:
            return slopes[i]
        if t_mid == t1 and i + 1 < len(slopes):
            return 0.5 * (slopes[i] + slopes[i + 1])
    return slopes[0] if t_mid <= hull[0][0] else slopes[-1]


class ClockOffsetEstimator:
    """Minimum-delay estimate of ``offset(t_sensor) = mission time - t_sensor``, with drift.

    Feed it ``(t_sensor, arrival)`` of frames (:meth:`add`); :meth:`offset`
    then gives the mission time of sensor time ``t`` as ``t + offset(t)``,
    which is the earliest arrival: the caller subtracts the fixed latency.
    Pure: no clock is read.
    """

    __slots__ = ("_anchor", "_buckets", "_config", "_drift", "_line", "_newest_key", "_newest_t", "_restarts")

    def __init__(self, config: ClockConfig | None = None) -> None:
        self._config = config if config is not None else ClockConfig()
        self._buckets: dict[int, tuple[float, float]] = {}
        self._newest_key: int | None = None
        self._newest_t: float | None = None
        self._anchor: tuple[float, float] | None = None
        self._drift = 0.0
        self._line: _Line | None = None
        self._restarts = 0

    @property
    def config(self) -> ClockConfig:
        return self._config

    @property
    def ready(self) -> bool:
        """Whether at least one sample has been added (:meth:`offset` needs one)."""
        return self._newest_t is not None

    @property
    def newest_sensor_time(self) -> float | None:
        """The latest sensor time added so far (None before the first)."""
        return self._newest_t

    @property
    def drift(self) -> float:
        """The estimated rate of change of the offset (s/s; 1e-4 is 100 ppm)."""
        self._fit()
        return self._drift

    @property
    def restarts(self) -> int:
        """How often a step down restarted the window."""
        return self._restarts

    def add(self, sensor_time: float, arrival: float) -> None:
        """Record one frame's sensor time and mission arrival time."""
        _finite("sensor_time", sensor_time)
        _finite("arrival", arrival)
        y = arrival - sensor_time
        if self._newest_t is not None and self.offset(sensor_time) - y > self._config.step_down_s:
            self._restart_window()
        key = math.floor(sensor_time / self._config.bucket_s)
        if self._newest_key is None or key > self._newest_key:
            self._newest_key = key
            self._evict()
        self._newest_t = sensor_time if self._newest_t is None else max(self._newest_t, sensor_time)
        if key <= self._newest_key - self._config.window_buckets:
            self._fold(sensor_time, y)
            return
        current = self._buckets.get(key)
        d = self._drift  # compare drift-compensated: the bucket's frame nearest the line, not the earliest
        if current is None or y - d * sensor_time < current[1] - d * current[0]:
            self._buckets[key] = (sensor_time, y)
            self._line = None

    def offset(self, sensor_time: float) -> float:
        """The offset at ``sensor_time`` (raises ``LookupError`` before the first sample)."""
        _finite("sensor_time", sensor_time)
        self._fit()
        estimate = math.inf if self._line is None else self._line.at(sensor_time)
        if self._anchor is not None:
            t_h, y_h = self._anchor
            estimate = min(estimate, y_h + self._config.max_drift * abs(sensor_time - t_h))
        if not math.isfinite(estimate):
            raise LookupError("no sample yet: add() a frame before asking for the offset")
        return estimate

    # ------------------------------------------------------------------ internals

    def _evict(self) -> None:
        assert self._newest_key is not None
        oldest_kept = self._newest_key - self._config.window_buckets + 1
        for key in sorted(k for k in self._buckets if k < oldest_kept):
            self._fold(*self._buckets.pop(key))
            self._line = None

    def _restart_window(self) -> None:
        self._fit()
        for key in sorted(self._buckets):
            self._fold(*self._buckets[key])
        self._buckets.clear()
        self._line = None
        self._restarts += 1

    def _fold(self, t: float, y: float) -> None:
        """Merge an evicted minimum into the anchor: one point bounding the offset for all of them."""
        rate = self._config.max_drift
        if self._anchor is None:
            self._anchor = (t, y)
            return
        t_h, y_h = self._anchor
        if t <= t_h:
            self._anchor = (t_h, min(y_h, y + rate * (t_h - t)))
        else:
            self._anchor = (t, min(y, y_h + rate * (t - t_h)))

    def _fit(self) -> None:
        if self._line is not None or not self._buckets:
            return
        points = sorted(self._buckets.values())
        t_mid = 0.5 * (points[0][0] + points[-1][0])
        rel = [(t - t_mid, y) for t, y in points]
        if len(rel) >= self._config.min_drift_buckets:
            slope = _supporting_slope(_lower_hull(rel), 0.0)
            bound = self._config.max_drift
            self._drift = min(max(slope, -bound), bound)
        slope = self._drift
        self._line = _Line(t_mid, min(y - slope * t for t, y in rel), slope)


@dataclass(frozen=True, slots=True)
class TimelineConfig:
    """One sensor stream's timing (one arbitration id).

    * ``rate_hz``: the rate the sensor increments ``sample_count`` at (its
      sample rate, configured on the sensor: the DBC's ``GenMsgCycleTime``).
    * ``modulus``: where the counter wraps
      (``protocols.can_frames.SAMPLE_COUNT_MODULUS[arbitration_id]``).
    * ``sync``: ``"estimate"`` (the sensor's own clock, offset estimated;
      the default, for hardware) or ``"mission"`` (the sensor counts mission
      time from epoch 0: simulators, a disciplined sensor).
    * ``latency_s``: the sensor's fixed latency, from the time of validity
      to the earliest possible arrival (0). Known from the data sheet or
      measured, never estimated here.
    * ``max_delay_s``: a frame whose time of validity lies further back
      than this before its arrival is rejected as late (120 s, room for a
      backlog of tens of seconds; the fusion decides what it can still use).
    * ``max_skew_s``: how far a time of validity plus latency may lie after
      the arrival (0.1 s). It covers the sender's stamping error and the
      mission clock's error between processes. It also bounds what a stray
      frame can do, so keep it small.
    * ``resync_frames``: the consecutive, mutually consistent rejected
      frames that re-synchronise the timeline after a sensor restart (10).
    * ``resync_tolerance_s``: how far arrival minus count time may spread
      across them (20 ms).
    * ``clock``: the clock-offset estimator's parameters (``"estimate"``).
    """

    rate_hz: float
    modulus: int
    sync: SyncMode = "estimate"
    latency_s: float = 0.0
    max_delay_s: float = 120.0
    max_skew_s: float = 0.1
    resync_frames: int = 10
    resync_tolerance_s: float = 0.02
    clock: ClockConfig = field(default_factory=ClockConfig)

    def __post_init__(self) -> None:
        _positive("rate_hz", self.rate_hz)
        if isinstance(self.modulus, bool) or not isinstance(self.modulus, int) or self.modulus < 2:
            raise ValueError(f"modulus is {self.modulus!r}; an integer >= 2 is required")
        if self.sync not in ("estimate", "mission"):
            raise ValueError(f"sync is {self.sync!r}; expected 'estimate' or 'mission'")
        for name in ("latency_s", "max_skew_s"):
            value = getattr(self, name)
            _finite(name, value)
            if value < 0.0:
                raise ValueError(f"{name} is {value!r}; it must be >= 0")
        _positive("max_delay_s", self.max_delay_s)
        wrap_s = self.modulus / self.rate_hz
        if self.max_delay_s + self.max_skew_s >= 0.9 * wrap_s:
            raise ValueError(
                f"max_delay_s + max_skew_s = {self.max_delay_s + self.max_skew_s:g} s but the counter wraps "
                f"every {wrap_s:g} s ({self.modulus} at {self.rate_hz:g} Hz): the count would be ambiguous; "
                f"lower max_delay_s below {0.9 * wrap_s - self.max_skew_s:g} s"
            )
        if isinstance(self.resync_frames, bool) or not isinstance(self.resync_frames, int) \
                or self.resync_frames < 2:
            raise ValueError(f"resync_frames is {self.resync_frames!r}; an integer >= 2 is required")
        _positive("resync_tolerance_s", self.resync_tolerance_s)
        span = (self.resync_frames - 1) / self.rate_hz
        if self.resync_tolerance_s >= span:
            raise ValueError(
                f"resync_tolerance_s is {self.resync_tolerance_s!r} s but {self.resync_frames} frames at "
                f"{self.rate_hz:g} Hz span only {span:g} s: a burst of frames arriving together would look "
                "like a consistent restart; raise resync_frames or lower resync_tolerance_s"
            )


@dataclass(frozen=True, slots=True)
class Accepted:
    """A frame taken: its time of validity (mission time), unwrapped count, samples lost before it.

    ``lost`` is ``count - previous accepted count - 1`` (0 for the first
    frame and after a resync): a counter that advanced by 3001 means 3000
    samples missing. ``resynced`` marks the frame on which the timeline
    re-synchronised after a sensor restart; its ``count`` starts a new
    series (in ``"estimate"`` mode the sensor's new epoch).
    """

    time: float
    count: int
    lost: int
    resynced: bool = False


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame refused; the timeline is unchanged. ``kind`` is ``order``, ``future`` or ``late``."""

    reason: str
    kind: RejectKind


@dataclass(frozen=True, slots=True)
class _Candidate:
    """A rejected frame that may belong to a restarted sensor."""

    raw: int
    count: int
    arrival: float


class SensorTimeline:
    """One arbitration id's sample counter turned into times of validity (see the module docstring).

    ``observe(raw_count, arrival)`` per decoded frame, in receive order. The
    caller counts the rejections and fuses only accepted frames, at
    ``Accepted.time``. ``name`` only labels the messages.
    """

    __slots__ = (
        "_accepted",
        "_clock",
        "_config",
        "_last_count",
        "_lost",
        "_name",
        "_refused",
        "_rejected",
        "_resyncs",
        "_run",
    )

    def __init__(self, config: TimelineConfig, name: str = "sensor") -> None:
        self._config = config
        self._name = name
        self._clock = ClockOffsetEstimator(config.clock)
        self._last_count: int | None = None
        self._run: list[_Candidate] = []
        self._accepted = 0
        self._rejected = 0
        self._lost = 0
        self._resyncs = 0
        # counts after the last accepted one whose frames came but were refused (late, future): not lost
        self._refused: set[int] = set()

    @property
    def config(self) -> TimelineConfig:
        return self._config

    @property
    def last_count(self) -> int | None:
        """The unwrapped count of the last accepted frame (None before the first)."""
        return self._last_count

    @property
    def accepted(self) -> int:
        return self._accepted

    @property
    def rejected(self) -> int:
        return self._rejected

    @property
    def lost(self) -> int:
        """Samples missing between accepted frames, summed (restarts excluded); a frame that came
        but was refused (late, from the future) is counted as rejected, not as lost."""
        return self._lost

    @property
    def resyncs(self) -> int:
        """How often the timeline re-synchronised on a restarted sensor."""
        return self._resyncs

    @property
    def clock(self) -> ClockOffsetEstimator:
        """The offset estimator (``"estimate"`` mode; unused in ``"mission"`` mode)."""
        return self._clock

    def observe(self, raw_count: int, arrival: float) -> Accepted | Rejected:
        """Judge one frame of this id: ``raw_count`` as received, ``arrival`` in mission time."""
        c = self._config
        if isinstance(raw_count, bool) or not isinstance(raw_count, int) or not 0 <= raw_count < c.modulus:
            raise ValueError(f"{self._name}: sample count {raw_count!r} is not an integer in 0..{c.modulus - 1}")
        _finite("arrival", arrival)
        if self._last_count is None and c.sync == "estimate":
            return self._accept(raw_count, arrival, 0, resynced=False)  # the first frame sets the offset
        count = self._unwrap(raw_count, arrival)
        verdict = self._judge(count, arrival)
        if isinstance(verdict, Rejected):
            if self._last_count is not None and count > self._last_count:
                self._refused.add(count)
            return self._reject(verdict, raw_count, count, arrival)
        last = self._last_count
        lost = 0 if last is None else count - last - 1 - sum(1 for k in self._refused if last < k < count)
        return self._accept(count, arrival, lost, resynced=False)

    # ------------------------------------------------------------------ internals

    def _offset(self, t: float) -> tuple[float, float]:
        """(offset at sensor time ``t``, the drift allowance of the future check)."""
        if self._config.sync == "mission":
            return 0.0, 0.0
        newest = self._clock.newest_sensor_time
        assert newest is not None
        gap = max(0.0, t - newest)
        return self._clock.offset(t), 2.0 * self._config.clock.max_drift * gap

    def _unwrap(self, raw: int, arrival: float) -> int:
        """The count congruent to ``raw`` nearest the centre of the times this frame may have."""
        c = self._config
        if c.sync == "mission":
            offset, allowance = 0.0, 0.0
        else:
            newest = self._clock.newest_sensor_time
            assert newest is not None
            guess = arrival - self._clock.offset(newest)
            offset, allowance = self._offset(guess)
        centre = arrival - offset + 0.5 * (c.latency_s - c.max_delay_s + c.max_skew_s + allowance)
        expected = centre * c.rate_hz
        return raw + c.modulus * round((expected - raw) / c.modulus)

    def _judge(self, count: int, arrival: float) -> Rejected | None:
        c = self._config
        t = count / c.rate_hz
        offset, allowance = self._offset(t)
        last = self._last_count
        if c.sync == "estimate" and last is not None and count == last + 1:
            allowance += 1.0 / c.rate_hz  # the next sample: a draining backlog (module docstring)
        validity = t + offset - c.latency_s
        ahead = validity + c.latency_s - arrival
        if ahead > c.max_skew_s + allowance:
            return Rejected(
                f"{self._name}: count {count} is from the future: valid at {validity:.3f} s, "
                f"{ahead:.3f} s after its arrival at {arrival:.3f} s (allowed {c.max_skew_s + allowance:.3f} s)",
                "future",
            )
        if validity < arrival - c.max_delay_s:
            return Rejected(
                f"{self._name}: count {count} is late: valid at {validity:.3f} s, "
                f"{arrival - validity:.3f} s before its arrival (max_delay_s {c.max_delay_s:g})",
                "late",
            )
        if last is not None and count <= last:
            what = "a duplicate" if count == last else "out of order"
            return Rejected(f"{self._name}: count {count} is {what} (last accepted {last})", "order")
        return None

    def _accept(self, count: int, arrival: float, lost: int, *, resynced: bool) -> Accepted:
        c = self._config
        t = count / c.rate_hz
        if c.sync == "estimate":
            self._clock.add(t, arrival)
            offset = self._clock.offset(t)
        else:
            offset = 0.0
        self._last_count = count
        self._run.clear()
        self._refused.clear()
        self._accepted += 1
        self._lost += lost
        return Accepted(t + offset - c.latency_s, count, lost, resynced)

    def _reject(self, verdict: Rejected, raw: int, count: int, arrival: float) -> Accepted | Rejected:
        """Count the rejection, unless it completes a restarted sensor's run (then resync)."""
        c = self._config
        candidate: _Candidate | None
        if c.sync == "mission":
            # only a frame whose time is right but whose order is not may start a new series
            candidate = _Candidate(raw, count, arrival) if verdict.kind == "order" else None
        elif not self._run:
            candidate = _Candidate(raw, raw, arrival)
        else:
            prev = self._run[-1]
            step = (raw - prev.raw) % c.modulus
            step += c.modulus * round(((arrival - prev.arrival) * c.rate_hz - step) / c.modulus)
            candidate = _Candidate(raw, prev.count + step, arrival)
        if candidate is None:
            self._run.clear()
        elif not self._consistent(candidate):
            self._run = [_Candidate(raw, raw if c.sync == "estimate" else count, arrival)]
        else:
            self._run.append(candidate)
            if len(self._run) >= c.resync_frames:
                return self._resync()
        self._rejected += 1
        return verdict

    def _consistent(self, candidate: _Candidate) -> bool:
        if not self._run:
            return True
        if candidate.count <= self._run[-1].count:
            return False
        rate = self._config.rate_hz
        ys = [f.arrival - f.count / rate for f in (*self._run, candidate)]
        return max(ys) - min(ys) <= self._config.resync_tolerance_s

    def _resync(self) -> Accepted:
        c = self._config
        run, self._run = self._run, []
        if c.sync == "estimate":
            self._clock = ClockOffsetEstimator(c.clock)
            for f in run[:-1]:
                self._clock.add(f.count / c.rate_hz, f.arrival)
        self._resyncs += 1
        return self._accept(run[-1].count, run[-1].arrival, 0, resynced=True)
