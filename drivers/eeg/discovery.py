"""Finding LSL streams without blocking, and without resolving while nobody is looking.

One :class:`StreamFinder` (a liblsl continuous resolver in the background) serves every reader
of an acquisition: liblsl's one-shot ``resolve_*`` calls interfere when several run at once in one
process (measured here: a second concurrent 0.5 s resolve took 5.5 s), which delayed the second
headset by seconds. Readers poll :meth:`StreamFinder.find` instead, which returns at once.

The resolver runs only while some reader is searching: :meth:`find` with a ``searcher`` key marks
that reader as searching (and starts the resolver if it is stopped), :meth:`found` marks it done,
and when no reader searches any more the resolver is closed. A continuous resolver queries the
network every half second for as long as it lives, which cost 0.4 % of a core here, as much as
the merge, filter and ring buffer together; with every headset connected nothing resolves. A reader
whose stream is lost searches again, and the new resolver's first query goes out at once (the
stream is listed within a few hundred ms; ``HeadsetReader`` polls every 0.1 s). :meth:`find`
without a key (a one-off look) runs the resolver too but registers nobody: the next
:meth:`found` stops it if nobody else searches.
"""

from __future__ import annotations

import threading
from collections.abc import Hashable

import pylsl


class StreamFinder:
    def __init__(self, forget_after: float = 2.0):
        self.forget_after = forget_after
        self._lock = threading.Lock()
        self._searching: set[Hashable] = set()
        self._resolver: pylsl.ContinuousResolver | None = pylsl.ContinuousResolver(forget_after=forget_after)
        self._closed = False

    @property
    def resolving(self) -> bool:
        """Whether the background resolver is running (someone is searching)."""
        with self._lock:
            return self._resolver is not None

    def find(
        self,
        source_id: str | None = None,
        type: str | None = None,
        name: str | None = None,
        searcher: Hashable | None = None,
    ) -> list[pylsl.StreamInfo]:
        """Streams visible now that match every given property, the most recently created first
        (a restarted outlet shadows the one it replaced until that one is forgotten).

        ``searcher``: who is looking (kept searching until :meth:`found`); a stopped resolver is
        started again for it (its first answers come with a later call)."""
        with self._lock:
            if self._closed:
                return []
            if searcher is not None:
                self._searching.add(searcher)
            if self._resolver is None:
                self._resolver = pylsl.ContinuousResolver(forget_after=self.forget_after)
            infos = self._resolver.results()
        out = [
            i
            for i in infos
            if (source_id is None or i.source_id() == source_id)
            and (type is None or i.type() == type)
            and (name is None or i.name() == name)
        ]
        return sorted(out, key=lambda i: i.created_at(), reverse=True)

    def found(self, searcher: Hashable) -> None:
        """``searcher`` has its stream; the resolver stops once nobody searches any more."""
        with self._lock:
            self._searching.discard(searcher)
            if not self._searching and self._resolver is not None:
                self._resolver = None  # liblsl's resolver is destroyed with the object

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._searching.clear()
            self._resolver = None
