"""The flight recorder and replay, without processes: MCAP parts, flushing, candump, overrides.

A synthetic run (the gateway's input path, ``Navigation``, fed CAN frames and
USBL pings, its estimates logged as the gateway logs them) is recorded into
small rotated parts and replayed from them.
"""

from __future__ import annotations

import contextlib
import math
import struct
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.records import Channel as McapChannel
from mcap.records import Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from gateway.config import NavigationSettings, RecordingConfig, parse_config
from gateway.nav.filter import NavState
from gateway.navigation import FrameOutcome, Navigation, RawFrame
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from gateway.recording.flight_log import CAN_FRAMES, ESTIMATES, METADATA_NAME, FlightLog
from gateway.recording.recorder import McapRecorder
from gateway.recording.replay import (
    Replay,
    ReplayError,
    compare,
    filter_overrides,
    recording_files,
    run_replay,
)
from gateway.service import recording_metadata
from protocols import can_frames, payloads
from protocols.acoustic import BeaconDeployed, UsblPing
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate
from protocols.geodesy import LocalFrame
from protocols.telemetry import NavEstimate


@pytest.fixture(scope="module")
def plan():  # type: ignore[no-untyped-def]
    return make_plan(load_scenario("quick"), seed=0)


def _estimate(state: NavState, frame: LocalFrame, depth: float) -> NavEstimate:
    lat, lon = frame.to_geo(state.x, state.y)
    cov = state.covariance[:3, :3]
    return NavEstimate(state.time, state.x, state.y, state.theta, tuple(float(v) for v in cov.ravel()),
                       lat, lon, depth, state.compass_bias, "ok")


def _record(plan, folder: Path, max_file_mb: float,  # type: ignore[no-untyped-def]
            seconds: float = 120.0) -> tuple[McapRecorder, dict[float, tuple[float, float]]]:
    """A straight run from the launch point at 2 m/s past a beacon, a ping a second while in range:
    recorded as the gateway records it (each input, then the estimates it gave)."""
    # the sensors count on clocks of their own, whose offset the gateway estimates from the arrivals
    config = parse_config({"version": 1, "vehicle_id": "auv1", "plan": "plan.json",
                           "sensor_time": {"sync": "estimate"}})
    nav = Navigation(plan, config.navigation, lambda kind, reason: None, lambda kind, message: None, Counter())
    frame = LocalFrame(*plan.origin)
    published: dict[float, tuple[float, float]] = {}
    recorder = McapRecorder(RecordingConfig(folder=folder, max_file_mb=max_file_mb, candump=True),
                            recording_metadata(config, plan))
    with recorder:
        log = FlightLog([recorder])

        def publish(states: list[NavState]) -> None:
            for state in states:
                assert nav.fusion is not None
                log.estimate(_estimate(state, frame, nav.fusion.depth))
                published[state.time] = (state.x, state.y)

        def can_in(frame_: can_frames.SensorFrame, t: float) -> None:
            arbitration_id, data = can_frames.encode(frame_)
            raw = RawFrame(arbitration_id, data)
            arrival = t + 0.01 + 0.004 * math.sin(7.0 * t)  # a little jitter on the bus
            result = nav.on_can(raw, arrival)
            log.can_frame(raw, 1e9 + t, arrival, result)
            recorder.can_message(can.Message(timestamp=1e9 + t, arbitration_id=arbitration_id, data=data,
                                             is_extended_id=False))
            publish(result.states)

        start = plan.auv_route[0]
        heading = math.radians(plan.auv_start_heading_deg)
        along = (math.cos(heading), math.sin(heading))
        # the USV dropped the plan's first beacon 40 m beside the track, 150 m ahead (the deployment
        # report, not the plan, says where it is)
        bx, by = (start.x + 150.0 * along[0] - 40.0 * along[1], start.y + 150.0 * along[1] + 40.0 * along[0])
        blat, blon = frame.to_geo(bx, by)
        beacon_id, beacon_depth = plan.beacons[0].beacon_id, 60.0
        deployed = payloads.encode(BeaconDeployed(beacon_id, blat, blon, beacon_depth, 0.0))
        log.deployment(deployed, nav.on_deployed(deployed), 0.0)
        for step in range(int(seconds * 10)):
            t = step * 0.1
            can_in(ImuRate(0.0, 0.0, 0.0, step % 65536), t)
            can_in(ImuAttitude(heading, 0.0, 0.0, step % 65536), t)
            if step % 2 == 0:
                can_in(DvlVelocity(2.0, 0.0, 0.0, True, True, (step // 2) % 16384), t)
            if step % 10 == 0:
                can_in(Depth(30.0, (step // 10) % 65536), t)
                x, y = start.x + 2.0 * t * along[0], start.y + 2.0 * t * along[1]
                dx, dy, dz = bx - x, by - y, beacon_depth - 30.0
                slant = math.sqrt(dx * dx + dy * dy + dz * dz)
                if slant < 0.9 * plan.d_max_m:
                    ping = payloads.encode(UsblPing(beacon_id, blat, blon, beacon_depth, t - slant / 1500.0, t,
                                                    math.atan2(dy, dx), math.atan2(dz, math.hypot(dx, dy)), 0.9))
                    outcome, states = nav.on_usbl(ping)
                    log.usbl_ping(ping, outcome, t)
                    publish(states)
            if step % 10 == 9:
                recorder.flush()
    return recorder, published


def test_a_recording_rotated_into_parts_replays_to_the_same_bits(plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    recorder, published = _record(plan, tmp_path / "rec", max_file_mb=0.05)
    parts = recording_files([tmp_path / "rec"])
    assert parts == recorder.files and len(parts) >= 3  # rotated, found in order
    for part in parts:  # every part opens with what a replay needs
        with part.open("rb") as f:
            first = next(r for r in StreamReader(f).records if isinstance(r, Metadata | Message))
        assert isinstance(first, Metadata) and first.name == METADATA_NAME
    report = run_replay(parts, tmp_path / "out", [])
    assert report["ended"]["complete"] is True
    assert report["inputs"]["/can/frames"] == recorder.counts[CAN_FRAMES.topic]
    assert report["outcomes"]["usbl fused"] > 0  # the run passed the beacon and fused its pings
    assert report["compared_estimates"] == report["recorded_times"] == len(published) > 100  # one a filter step
    # each ping's late fix publishes the re-run steps again: every estimate recorded and replayed
    assert report["recorded_estimates"] == report["replayed_estimates"] == recorder.counts[ESTIMATES.topic]
    assert report["recorded_estimates"] > report["recorded_times"]
    assert report["max_position_difference_m"] == 0.0
    # a changed filter moves the track: the replay really runs the filter, it does not copy the record
    tuned = run_replay(parts, tmp_path / "tuned", ["filter.sigma_compass=0.1", "filter.usbl.random_to_constant=2.0"])
    assert tuned["max_position_difference_m"] > 1e-3
    assert (tmp_path / "tuned" / "replay.png").stat().st_size > 0


def test_a_flushed_recording_is_readable_before_it_is_closed(plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    config = RecordingConfig(folder=tmp_path, max_file_mb=100.0)
    with McapRecorder(config, {"format": "x"}) as recorder:
        log = FlightLog([recorder])
        raw = RawFrame(0x100, bytes(8))
        for k in range(5):
            log.can_frame(raw, 0.0, float(k), FrameOutcome("can_rejected", []))
        recorder.flush()
        log.can_frame(raw, 0.0, 5.0, FrameOutcome("can_rejected", []))  # buffered, not yet out
        seen = []
        with recorder.files[0].open("rb") as f, contextlib.suppress(McapError, struct.error):
            for r in StreamReader(f).records:  # until the file ends: no summary, no footer yet
                if isinstance(r, Message):
                    seen.append(r.log_time)
        assert seen == [k * 1_000_000_000 for k in range(5)]


def test_the_candump_log_holds_every_frame_as_it_came(plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    recorder, _ = _record(plan, tmp_path / "rec", max_file_mb=100.0, seconds=5.0)
    assert recorder.candump_path is not None
    frames = list(can.CanutilsLogReader(recorder.candump_path))
    assert len(frames) == recorder.counts[CAN_FRAMES.topic] == 50 + 50 + 25 + 5
    assert frames[0].arbitration_id == can_frames.encode(ImuRate(0.0, 0.0, 0.0, 0))[0]
    assert bytes(frames[2].data) == can_frames.encode(DvlVelocity(2.0, 0.0, 0.0, True, True, 0))[1]


def test_navigation_settings_travel_with_the_recording() -> None:
    settings = NavigationSettings(sensor_latency_s={"DVL_VELOCITY": 0.25}, beacon_tolerance_m=12.0)
    assert NavigationSettings.from_dict(settings.to_dict(), "recording") == settings


@pytest.mark.parametrize(("items", "expected"), [
    (["filter.sigma_d=0.1"], {"sigma_d": 0.1}),
    (["filter.usbl.timing_error_s = 2e-4", "filter.alpha=0.5"], {"usbl": {"timing_error_s": 2e-4}, "alpha": 0.5}),
])
def test_filter_overrides_are_parsed_as_toml_values(items: list[str], expected: dict[str, object]) -> None:
    assert filter_overrides(items) == expected


@pytest.mark.parametrize(("item", "says"), [
    ("sigma_d=0.1", "expected filter.FIELD=VALUE"),
    ("filter.sigma_d", "expected filter.FIELD=VALUE"),
    ("filter.sigma_d=abc", "not a TOML value"),
    ("vehicle.speed=1", "expected filter.FIELD=VALUE"),
])
def test_a_bad_override_says_what_is_wrong(item: str, says: str) -> None:
    with pytest.raises(ReplayError, match=says):
        filter_overrides([item])


def test_an_override_of_an_unknown_or_out_of_range_field_is_refused(plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _record(plan, tmp_path / "rec", max_file_mb=100.0, seconds=2.0)
    for item, says in (("filter.nope=1", "filter.nope"), ("filter.sigma_d=-1", "filter.sigma_d")):
        with pytest.raises(ReplayError, match=says):
            run_replay([tmp_path / "rec"], tmp_path / "out", [item])


def test_something_that_is_not_a_recording_is_named(tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(ReplayError, match="not a recording"):
        run_replay([tmp_path / "x.mcap"], tmp_path / "out", [])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReplayError, match="no flight"):
        recording_files([tmp_path / "empty"])


def test_log_records_from_another_thread_are_written_on_the_event_loops() -> None:
    """The recorder is not thread-safe; python-can and Zenoh log from threads of their own."""
    import asyncio
    import logging
    import threading

    from gateway.recording.flight_log import LOG, Channel, LogRecords

    class Sink:
        def __init__(self) -> None:
            self.writes: list[tuple[str, int]] = []

        def write(self, channel: Channel, data: bytes, log_time_ns: int) -> None:
            self.writes.append((channel.topic, threading.get_ident()))

    async def main() -> tuple[Sink, int]:
        sink = Sink()
        handler = LogRecords(FlightLog([sink]), lambda: 12.5, asyncio.get_running_loop())
        logger = logging.getLogger("test.recording.threads")
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        written = asyncio.Event()
        try:
            logger.info("from the loop")
            worker = threading.Thread(target=lambda: logger.warning("from a library thread"))
            worker.start()
            worker.join()
            asyncio.get_running_loop().call_soon(written.set)  # after the hand-off queued before it
            await written.wait()
        finally:
            logger.removeHandler(handler)
        return sink, threading.get_ident()

    sink, loop_thread = asyncio.run(main())
    assert sink.writes == [(LOG.topic, loop_thread), (LOG.topic, loop_thread)]


def test_a_damaged_record_is_counted_and_skipped_and_the_rest_replayed(plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    recorder, _ = _record(plan, tmp_path / "rec", max_file_mb=100.0, seconds=20.0)
    clean = run_replay(recorder.files, tmp_path / "clean", [])
    # the same recording with one IMU frame's record damaged: its JSON cut, as a bad disk might leave it
    damaged = tmp_path / "damaged" / recorder.files[0].name
    damaged.parent.mkdir()
    with recorder.files[0].open("rb") as src, damaged.open("wb") as out:
        writer = Writer(out)
        writer.start()
        ids: dict[int, int] = {}
        cut = False
        for record in StreamReader(src).records:
            if isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Schema):
                writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, McapChannel):
                ids[record.id] = writer.register_channel(record.topic, record.message_encoding, record.schema_id)
            elif isinstance(record, Message):
                data = record.data
                if not cut and b'"arbitration_id":256' in data and record.log_time > 10_000_000_000:
                    data, cut = data[: len(data) // 2], True
                writer.add_message(ids[record.channel_id], record.log_time, data, record.publish_time)
        writer.finish()
    report = run_replay([damaged], tmp_path / "out", [])
    assert cut and report["outcomes"]["damaged record"] == 1
    assert report["inputs"]["/can/frames"] == clean["inputs"]["/can/frames"] - 1
    assert report["compared_estimates"] == clean["compared_estimates"]
    # one IMU rate sample fewer (the held rate is the same: a straight run) changes nothing
    assert report["max_position_difference_m"] == 0.0


def test_a_time_published_again_after_a_late_fix_counts_as_two_estimates_and_one_time() -> None:
    """A late fix rewinds the filter and the gateway publishes the re-run times again: the report
    counts every estimate, compares the last one of each time, and says how many times there were."""
    replay = Replay()
    cov = np.eye(5)
    for t, x in ((1.0, 10.0), (2.0, 20.0), (2.0, 21.0), (3.0, 30.0)):  # 2.0 again, moved by the fix
        replay.result.recorded[t] = (x, 0.0)
        replay.result.recorded_count += 1
    replay._states([NavState(t, x, 0.0, 0.0, 0.0, 0.0, cov) for t, x in ((1.0, 10.0), (2.0, 20.0))])
    replay._states([NavState(t, x, 0.0, 0.0, 0.0, 0.0, cov) for t, x in ((2.0, 21.0), (3.0, 30.0))])
    report = compare(replay.result)
    assert (report["recorded_estimates"], report["replayed_estimates"]) == (4, 4)
    assert report["recorded_times"] == report["compared_estimates"] == 3
    assert report["max_position_difference_m"] == 0.0  # the last of time 2.0 on both sides
