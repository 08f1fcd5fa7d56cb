"""``auvgw replay``: a flight recording's sensor inputs through the gateway's own input path, offline.

The recording's metadata holds the plan and the navigation settings the
gateway ran with; its ``/can/frames``, ``/usbl/pings`` and
``/beacons/deployed`` messages hold every input as it came (the CAN bytes
with their mission time of arrival, the Zenoh payloads byte for byte), in
the order the gateway handled them. Replay feeds them, in that order, to a
fresh ``gateway.navigation.Navigation`` (the code the gateway runs), as fast
as it can, and compares the estimates with the recorded ``/nav/estimate``:
for an unchanged configuration they are the same to the last bit
(``max_position_difference_m`` 0). With ``--set filter.FIELD=VALUE`` the
filter runs with other parameters, which is how a user tunes it after a
mission; the difference then says how much the change moved the track.

A recording cut short (a killed gateway: no summary at the end of the last
file) is replayed up to its last complete record, and ``replay.json`` says
where it ended.
"""

from __future__ import annotations

import base64
import binascii
import csv
import json
import logging
import math
import struct
import sys
import tomllib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from tqdm import tqdm

from gateway.config import NavigationSettings
from gateway.nav.filter import FilterParams, NavState
from gateway.navigation import Navigation, RawFrame
from gateway.planning.plan import Plan
from gateway.recording.flight_log import CAN_FRAMES, DEPLOYMENTS, ESTIMATES, METADATA_NAME, RECORDING_FORMAT, USBL_PINGS
from protocols.settings import SettingsError

log = logging.getLogger("gateway.replay")


class ReplayError(SettingsError):
    """A recording that cannot be replayed, or an override that does not apply."""


@dataclass
class Ended:
    """Where the recording's last part ended."""

    complete: bool = True
    file: str = ""
    messages: int = 0  # messages read from that file
    last_log_time_s: float | None = None
    at_byte: int | None = None  # where the readable data of a cut file ends
    reason: str = "end of recording"


@dataclass
class ReplayResult:
    # time -> the last estimate for it: a late fix rewinds the filter and publishes again the
    # times it re-runs, so a time may be published twice (``*_count`` counts every one)
    recorded: dict[float, tuple[float, float]] = field(default_factory=dict)
    replayed: dict[float, NavState] = field(default_factory=dict)
    recorded_count: int = 0
    replayed_count: int = 0
    inputs: Counter[str] = field(default_factory=Counter)
    outcomes: Counter[str] = field(default_factory=Counter)
    ended: Ended = field(default_factory=Ended)


def recording_files(paths: list[Path]) -> list[Path]:
    """The parts to replay, in order: files as given; a folder: the parts of its newest flight."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            parts = sorted(path.glob("flight-*.mcap"))
            if not parts:
                raise ReplayError(f"{path}: no flight-*.mcap recording in this folder")
            newest = parts[-1].name.rsplit("-", 1)[0]
            files += [p for p in parts if p.name.rsplit("-", 1)[0] == newest]
        elif path.is_file():
            files.append(path)
        else:
            raise ReplayError(f"{path}: no such recording")
    return files


def filter_overrides(settings: list[str]) -> dict[str, Any]:
    """``filter.FIELD=VALUE`` (TOML values; ``filter.usbl.FIELD`` for the USBL constants) as a nested dict."""
    out: dict[str, Any] = {}
    for item in settings:
        key, sep, text = item.partition("=")
        path = key.strip().split(".")
        if not sep or len(path) < 2 or path[0] != "filter" or not all(path):
            raise ReplayError(f"--set {item!r}: expected filter.FIELD=VALUE")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise ReplayError(f"--set {item!r}: {text.strip()!r} is not a TOML value (a number, true/false, "
                              "a quoted string)") from None
        node = out
        for name in path[1:-1]:
            node = node.setdefault(name, {})
        node[path[-1]] = value
    return out


def _merged(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in overrides.items():
        merged[key] = _merged(base.get(key, {}), value) if isinstance(value, dict) else value
    return merged


class Replay:
    def __init__(self, overrides: dict[str, Any] | None = None) -> None:
        self.overrides = overrides or {}
        self.nav: Navigation | None = None
        self.counters: Counter[str] = Counter()
        self.result = ReplayResult()

    def _start(self, metadata: dict[str, str], source: str) -> None:
        if metadata.get("format") != RECORDING_FORMAT:
            raise ReplayError(f"{source}: recording format {metadata.get('format')!r}, this replay reads "
                              f"{RECORDING_FORMAT!r}")
        try:
            plan = Plan.from_dict(json.loads(metadata["plan"]), f"{source}: plan")
            settings = NavigationSettings.from_dict(json.loads(metadata["navigation"]), f"{source}: navigation")
        except (KeyError, ValueError) as exc:
            raise ReplayError(f"{source}: metadata {METADATA_NAME!r} is incomplete ({exc})") from None
        params = FilterParams.from_dict(_merged(plan.filter_params, self.overrides), "--set", "filter",
                                        error=ReplayError)
        self.nav = Navigation(plan, settings, self._reject, lambda kind, message: None, self.counters, params)

    def _reject(self, kind: str, reason: object) -> None:
        self.counters[kind] += 1

    def _states(self, states: list[NavState]) -> None:
        for state in states:
            self.result.replayed[state.time] = state
            self.result.replayed_count += 1

    def _message(self, topic: str, body: dict[str, Any]) -> None:
        nav = self.nav
        if nav is None:
            raise ReplayError(f"a {topic} message before the recording's {METADATA_NAME!r} metadata")
        if topic != ESTIMATES.topic:
            self.result.inputs[topic] += 1
        if topic == CAN_FRAMES.topic:
            raw = RawFrame(int(body["arbitration_id"]), bytes.fromhex(body["data"]), bool(body["is_extended_id"]),
                           bool(body["is_remote_frame"]), bool(body["is_error_frame"]))
            outcome = nav.on_can(raw, float(body["arrival_s"]))
            self.result.outcomes[f"can {outcome.outcome}"] += 1
            self._states(outcome.states)
        elif topic == USBL_PINGS.topic:
            what, states = nav.on_usbl(base64.b64decode(body["payload"]))
            self.result.outcomes[f"usbl {what}"] += 1
            self._states(states)
        elif topic == DEPLOYMENTS.topic:
            self.result.outcomes[f"deployment {nav.on_deployed(base64.b64decode(body['payload']))}"] += 1
        elif topic == ESTIMATES.topic:
            self.result.recorded[float(body["time"])] = (float(body["x"]), float(body["y"]))
            self.result.recorded_count += 1

    def _take(self, topic: str, data: bytes, index: int) -> None:
        """One recorded input or estimate; a damaged one is counted and skipped, the rest replayed."""
        try:
            self._message(topic, json.loads(data))
        except ReplayError:
            raise
        except (KeyError, TypeError, ValueError, binascii.Error) as exc:
            self.result.outcomes["damaged record"] += 1
            if self.result.outcomes["damaged record"] <= 5:
                log.warning("message %d on %s is damaged, skipped: %s: %s", index, topic, type(exc).__name__, exc)

    def read(self, path: Path, progress: tqdm[Any] | None = None) -> None:
        """One part of the recording, up to its end or its cut; ``progress`` counts its bytes."""
        ended = Ended(complete=False, file=str(path), reason="cut: the file ends inside a record "
                      "(the gateway was killed, or the file was truncated)")
        channels: dict[int, str] = {}
        readable = 0  # the end of the last record read whole
        wanted = {CAN_FRAMES.topic, USBL_PINGS.topic, DEPLOYMENTS.topic, ESTIMATES.topic}
        with path.open("rb") as stream:
            try:
                for record in StreamReader(stream, skip_magic=False).records:
                    if progress is not None and stream.tell() > readable:
                        progress.update(stream.tell() - readable)
                    readable = stream.tell()
                    if isinstance(record, Metadata) and record.name == METADATA_NAME:
                        if self.nav is None:
                            self._start(dict(record.metadata), str(path))
                    elif isinstance(record, Channel):
                        channels[record.id] = record.topic
                    elif isinstance(record, Message):
                        ended.messages += 1
                        ended.last_log_time_s = record.log_time * 1e-9
                        topic = channels.get(record.channel_id, "")
                        if topic in wanted:
                            self._take(topic, record.data, ended.messages)
                    elif isinstance(record, Footer):
                        ended.complete, ended.reason = True, "end of recording"
            except (McapError, struct.error, EOFError) as exc:
                ended.reason += f" ({type(exc).__name__})"
            if not ended.complete:
                ended.at_byte = readable
        self.result.ended = ended


def compare(result: ReplayResult) -> dict[str, Any]:
    """The replayed estimates against the recorded ones, at the times both have (the last of each).

    ``recorded_estimates`` and ``replayed_estimates`` count every estimate, ``recorded_times`` the
    times they are for: fewer where a late fix made the gateway publish a time again."""
    common = sorted(set(result.recorded) & set(result.replayed))
    diffs = [math.hypot(result.replayed[t].x - result.recorded[t][0], result.replayed[t].y - result.recorded[t][1])
             for t in common]
    return {"recorded_estimates": result.recorded_count, "replayed_estimates": result.replayed_count,
            "recorded_times": len(result.recorded), "compared_estimates": len(common),
            "max_position_difference_m": max(diffs) if diffs else None,
            "mean_position_difference_m": sum(diffs) / len(diffs) if diffs else None}


def run_replay(paths: list[Path], out: Path, settings: list[str], show_progress: bool = False) -> dict[str, Any]:
    overrides = filter_overrides(settings)  # a mistyped --set costs nothing: checked before any reading
    files = recording_files(paths)
    replay = Replay(overrides)
    with tqdm(total=sum(p.stat().st_size for p in files), unit="B", unit_scale=True, desc="replay",
              disable=not show_progress, file=sys.stderr,
              mininterval=1.0 if sys.stderr.isatty() else 10.0) as progress:
        for path in files:
            replay.read(path, progress)
            if not replay.result.ended.complete:
                if path != files[-1]:
                    log.warning("%s is cut short: the parts after it are not replayed", path)
                break
    if replay.nav is None:
        raise ReplayError(f"{files[0]}: no {METADATA_NAME!r} metadata: not a recording of auvgw gateway")
    out.mkdir(parents=True, exist_ok=True)
    result = replay.result
    report: dict[str, Any] = {
        "files": [str(p) for p in files], "overrides": settings, **compare(result),
        "ended": vars(result.ended), "inputs": dict(result.inputs), "outcomes": dict(result.outcomes),
        "counters": {**replay.counters, **(replay.nav.fusion.counters if replay.nav.fusion is not None else {})}}
    _write_estimates(out / "estimates.csv", result)
    (out / "replay.json").write_text(json.dumps(report, indent=1))
    _plot(out / "replay.png", result, settings)
    return report


def _write_estimates(path: Path, result: ReplayResult) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s", "x_m", "y_m", "theta_rad", "horizontal_sigma_m", "recorded_x_m", "recorded_y_m"])
        for t in sorted(result.replayed):
            s = result.replayed[t]
            rx, ry = result.recorded.get(t, (math.nan, math.nan))
            w.writerow([repr(t), repr(s.x), repr(s.y), repr(s.theta), repr(s.horizontal_sigma), repr(rx), repr(ry)])


def _plot(path: Path, result: ReplayResult, settings: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (track, diff) = plt.subplots(1, 2, figsize=(12, 5.5))
    rec_t = sorted(result.recorded)
    rep_t = sorted(result.replayed)
    if rec_t:
        track.plot([result.recorded[t][1] for t in rec_t], [result.recorded[t][0] for t in rec_t],
                   color="0.6", lw=3, label="recorded estimate")
    if rep_t:
        track.plot([result.replayed[t].y for t in rep_t], [result.replayed[t].x for t in rep_t], color="C0",
                   lw=1, label="replayed")
    track.set(xlabel="east (m)", ylabel="north (m)", title="Track", aspect="equal")
    track.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncols=2, fontsize=9)
    fig.suptitle("Replay" + (f" with {', '.join(settings)}" if settings else " (recorded configuration)"))
    common = sorted(set(rec_t) & set(rep_t))
    diff.plot(common, [math.hypot(result.replayed[t].x - result.recorded[t][0],
                                  result.replayed[t].y - result.recorded[t][1]) for t in common], color="C3")
    diff.set(xlabel="mission time (s)", ylabel="replayed - recorded (m)", title="Position difference")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
