"""Finding LSL streams without blocking.

One :class:`StreamFinder` (a liblsl continuous resolver in the background) serves every reader
of an acquisition: liblsl's one-shot ``resolve_*`` calls interfere when several run at once in one
process (measured here: a second concurrent 0.5 s resolve took 5.5 s), which delayed the second
headset by seconds. Readers poll :meth:`StreamFinder.find` instead, which returns at once.
"""

from __future__ import annotations

import threading

import pylsl


class StreamFinder:
    def __init__(self, forget_after: float = 2.0):
        self._resolver = pylsl.ContinuousResolver(forget_after=forget_after)
        self._lock = threading.Lock()

    def find(
        self, source_id: str | None = None, type: str | None = None, name: str | None = None
    ) -> list[pylsl.StreamInfo]:
        """Streams visible now that match every given property, the most recently created first
        (a restarted outlet shadows the one it replaced until that one is forgotten)."""
        with self._lock:
            infos = self._resolver.results()
        out = [
            i
            for i in infos
            if (source_id is None or i.source_id() == source_id)
            and (type is None or i.type() == type)
            and (name is None or i.name() == name)
        ]
        return sorted(out, key=lambda i: i.created_at(), reverse=True)

    def close(self) -> None:
        with self._lock:
            del self._resolver
