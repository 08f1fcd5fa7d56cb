"""The flight recorder: the flight log into MCAP files, rotated by size, flushed every second.

Each file of a flight is ``flight-<UTC start>-<part>.mcap`` in the recording
folder. Every part starts with the ``auvgw.recording`` metadata record (the
plan and the navigation settings the gateway ran with), so each is readable
alone; a replay takes the parts of one flight in order. ``flush`` (the
gateway calls it every ``flush_s``) closes the chunk in progress and writes
it out, so a killed gateway loses at most that much; its last file then has
no summary, which ``replay`` reads up to the cut.

With ``candump = true`` every CAN frame also goes, as it came off the bus,
to ``flight-<UTC start>.candump.log`` (python-can's can-utils writer), which
``canplayer``, ``candump -r`` users and SavvyCAN read.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from pathlib import Path
from typing import IO

import can
from mcap.writer import CompressionType, Writer

from gateway.config import RecordingConfig
from gateway.recording.flight_log import METADATA_NAME, Channel

log = logging.getLogger("gateway.recording")


def flight_stem(started_unix_s: float) -> str:
    return "flight-" + time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(started_unix_s))


class McapRecorder:
    def __init__(self, config: RecordingConfig, metadata: dict[str, str], started_unix_s: float | None = None) -> None:
        self.config = config
        self.metadata = metadata
        self.stem = flight_stem(time.time() if started_unix_s is None else started_unix_s)
        self.max_bytes = int(config.max_file_mb * 1024 * 1024)
        self.files: list[Path] = []
        self.counts: Counter[str] = Counter()  # messages per topic, over every part
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._candump: can.CanutilsLogWriter | None = None
        self.candump_path: Path | None = config.folder / f"{self.stem}.candump.log" if config.candump else None

    def __enter__(self) -> McapRecorder:
        self.config.folder.mkdir(parents=True, exist_ok=True)
        self._open_part()
        if self.candump_path is not None:
            self._candump = can.CanutilsLogWriter(self.candump_path, channel="can0")
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open_part(self) -> None:
        path = self.config.folder / f"{self.stem}-{len(self.files):03d}.mcap"
        self._stream = path.open("wb")
        # Chunks are closed by flush() (time) or at chunk_size, whichever comes first.
        self._writer = Writer(self._stream, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="auvgw")
        self._writer.add_metadata(METADATA_NAME, self.metadata)
        self._channel_ids.clear()
        self._schema_ids.clear()
        self.files.append(path)
        log.info("recording to %s", path)

    def _close_part(self) -> None:
        if self._writer is not None and self._stream is not None:
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._stream.close()
        self._writer, self._stream = None, None

    def write(self, channel: Channel, data: bytes, log_time_ns: int) -> None:
        if self._writer is None:
            return  # closed: the gateway is stopping
        channel_id = self._channel_ids.get(channel.topic)
        if channel_id is None:
            schema_id = self._schema_ids.get(channel.schema_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(channel.schema_name, channel.schema_encoding,
                                                         channel.schema_data)
                self._schema_ids[channel.schema_name] = schema_id
            channel_id = self._writer.register_channel(channel.topic, channel.message_encoding, schema_id)
            self._channel_ids[channel.topic] = channel_id
        self._writer.add_message(channel_id, log_time_ns, data, log_time_ns, sequence=self.counts[channel.topic])
        self.counts[channel.topic] += 1

    def can_message(self, msg: can.Message) -> None:
        if self._candump is not None:
            self._candump.on_message_received(msg)

    def flush(self) -> None:
        """Write out what is buffered; start the next part once this one has reached ``max_file_mb``."""
        if self._writer is None or self._stream is None:
            return
        self._writer.flush()  # type: ignore[no-untyped-call]
        if self._candump is not None:
            self._candump.file.flush()
        if self._stream.tell() >= self.max_bytes:
            self._close_part()
            self._open_part()

    def close(self) -> None:
        self._close_part()
        if self._candump is not None:
            self._candump.stop()
            self._candump = None

    def stats(self) -> dict[str, object]:
        return {"files": [str(p) for p in self.files], "messages": dict(self.counts),
                "candump": None if self.candump_path is None else str(self.candump_path)}
