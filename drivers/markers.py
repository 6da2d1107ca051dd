"""The app's LSL marker outlet: string markers on a stream of type "Markers" (one channel,
irregular rate), each with the LSL timestamp of the moment it marks."""

from __future__ import annotations

import uuid

import pylsl

from protocols.markers import MARKER_STREAM_NAME, MARKER_STREAM_TYPE


class MarkerOutlet:
    def __init__(self, source_id: str | None = None, name: str = MARKER_STREAM_NAME):
        self.source_id = source_id or f"mi-teleop-markers-{uuid.uuid4().hex[:8]}"
        info = pylsl.StreamInfo(name, MARKER_STREAM_TYPE, 1, pylsl.IRREGULAR_RATE, pylsl.cf_string, self.source_id)
        info.desc().append_child_value("manufacturer", "mi-teleop")
        self._outlet = pylsl.StreamOutlet(info)
        self.pushed: list[tuple[str, float]] = []

    def push(self, text: str, timestamp: float | None = None) -> float:
        """Push ``text`` stamped ``timestamp`` (default: now, LSL clock); returns the stamp."""
        ts = pylsl.local_clock() if timestamp is None else timestamp
        self._outlet.push_sample([text], ts)
        self.pushed.append((text, ts))
        return ts

    def have_consumers(self) -> bool:
        return self._outlet.have_consumers()

    def close(self) -> None:
        self._outlet = None
