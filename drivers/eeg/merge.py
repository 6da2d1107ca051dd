"""Merging the two Unicorn headsets onto one 250 Hz sample grid (pure; no LSL, no threads).

Every merged sample ("slot") has an absolute index ``k`` on one grid. A headset's samples are
placed by their **counter**: once a headset is synchronised, ``slot = counter + offset``, so a
counter jump (Bluetooth dropout) leaves exactly that many empty slots, and samples are never
duplicated or reordered. The **LSL timestamps** (clock-corrected and dejittered by the inlet)
decide the offset: when a headset first appears, comes back after being lost, or its counter
restarts, ``slot = round(time_to_slot(t))``; and they keep the second headset in step with the
first: the two crystals drift apart by some ppm, so when a headset's timestamps say it sits more
than ``slip_threshold`` samples off its counter slot, its offset moves by one ("slip": one empty
slot if it runs slow, one dropped sample if it runs fast), recorded as a gap.

The time reference is the lowest-numbered headset that is delivering (device 1 normally): its
newest sample anchors ``time_to_slot``, which also maps marker timestamps to sample indices, so
markers and samples go through the same clock correction.

Slots are handed out in order by :meth:`PairAligner.pop` once every headset has delivered them,
or, for a headset that has delivered nothing for ``max_lag``, without it (its channels NaN, gap
reason ``lost``; the newest ``holdback`` slots are then held back so that the headset's first
samples after a return still find their slots: a new LSL inlet delivers its first samples in one
burst about 0.65 s after it opens, so the default holdback is 1 s). Samples that arrive for slots already handed out are dropped and counted (``late``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import unicorn

REASONS = ("lost", "dropout", "slip")
_LOST, _DROPOUT, _SLIP = 0, 1, 2


@dataclass(frozen=True)
class Gap:
    device: int  # 0 = device 1
    start: int  # first missing slot
    length: int
    reason: str  # "lost" (no data), "dropout" (counter jump), "slip" (clock drift correction)

    @property
    def stop(self) -> int:
        return self.start + self.length


@dataclass
class Block:
    start: int  # absolute slot index of the first row
    eeg: np.ndarray  # (n, 16) float32 uV, NaN where a headset had no sample
    gaps: list[Gap]  # gaps that ended inside (or before the end of) this block

    @property
    def stop(self) -> int:
        return self.start + len(self.eeg)


@dataclass
class DeviceStats:
    received: int = 0
    dropped: int = 0  # samples missing by counter jumps
    late: int = 0  # samples that arrived after their slot was handed out (dropped)
    slips: int = 0
    resyncs: int = 0
    battery: float = float("nan")
    last_timestamp: float = float("nan")
    last_counter: int | None = None


@dataclass
class _Device:
    offset: int | None = None
    last_counter: int | None = None
    filled_until: int | None = None  # one past the highest slot written
    open_gap: list | None = None  # [start, length, reason]
    stats: DeviceStats = field(default_factory=DeviceStats)


class PairAligner:
    def __init__(
        self,
        n_devices: int = 2,
        sfreq: float = unicorn.SFREQ,
        max_lag: float = 0.3,
        max_counter_jump: float = 10.0,
        slip_threshold: float = 0.75,
        holdback: float = 1.0,
    ):
        self.n_devices = n_devices
        self.sfreq = sfreq
        self.n_eeg = unicorn.N_EEG_PER_DEVICE
        self.max_lag_samples = int(round(max_lag * sfreq))
        self.max_jump = int(round(max_counter_jump * sfreq))
        self.slip_threshold = slip_threshold
        self.holdback_samples = int(round(holdback * sfreq))
        self.devices = [_Device() for _ in range(n_devices)]
        self.next_emit = 0
        self._anchor: tuple[float, float] | None = None  # (slot, timestamp)
        self._anchor_device: int | None = None
        self._t_first = float("nan")
        cap = 4 * int(sfreq)
        self._buf = np.full((cap, n_devices * self.n_eeg), np.nan, dtype=np.float32)
        self._have = np.zeros((cap, n_devices), dtype=bool)
        self._why = np.zeros((cap, n_devices), dtype=np.uint8)

    # ---- time model -------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self._anchor is not None

    def time_to_slot(self, t: float) -> float:
        """Fractional slot index of LSL time ``t`` (clock-corrected); NaN before any sample."""
        if self._anchor is None:
            return float("nan")
        k, t_ref = self._anchor
        return k + (t - t_ref) * self.sfreq

    def slot_to_time(self, k: float) -> float:
        if self._anchor is None:
            return float("nan")
        k_ref, t_ref = self._anchor
        return t_ref + (k - k_ref) / self.sfreq

    def stats(self, device: int) -> DeviceStats:
        return self.devices[device].stats

    # ---- input ------------------------------------------------------------------------
    def push(self, device: int, samples: np.ndarray, timestamps: np.ndarray) -> None:
        """Add a chunk of one headset's stream: ``samples`` (n, 17) in the Unicorn layout."""
        samples = np.asarray(samples)
        timestamps = np.asarray(timestamps, dtype=np.float64)
        n = len(samples)
        if n == 0:
            return
        if samples.ndim != 2 or samples.shape[1] != unicorn.N_STREAM_CHANNELS:
            raise ValueError(f"device {device + 1}: expected (n, 17) Unicorn samples, got {samples.shape}")
        dev = self.devices[device]
        st = dev.stats
        st.received += n
        st.battery = float(samples[-1, unicorn.BATTERY_INDEX])
        st.last_timestamp = float(timestamps[-1])
        counters = np.rint(samples[:, unicorn.COUNTER_INDEX]).astype(np.int64)
        if self._anchor is None:
            self._anchor = (0.0, float(timestamps[0]))
            self._t_first = float(timestamps[0])
            self._anchor_device = device

        # split where the counter does not simply run on (start, restart, huge jump)
        prev = np.concatenate([[dev.last_counter if dev.last_counter is not None else -1], counters[:-1]])
        steps = counters - prev
        breaks = (steps <= 0) | (steps > self.max_jump)
        if dev.last_counter is None or dev.offset is None:
            breaks[0] = True
        slots = np.empty(n, dtype=np.int64)
        seg_starts = np.flatnonzero(breaks)
        bounds = list(seg_starts) + [n]
        if bounds[0] != 0:
            bounds = [0] + bounds
        for a, b in zip(bounds[:-1], bounds[1:]):
            if breaks[a]:
                k = int(round(self.time_to_slot(timestamps[a])))
                if dev.offset is not None:
                    st.resyncs += 1
                dev.offset = k - int(counters[a])
            slots[a:b] = counters[a:b] + dev.offset
        # dropouts: counter jumps inside synchronised segments
        jumps = np.flatnonzero(~breaks & (steps > 1))
        for j in jumps:
            missing = int(steps[j] - 1)
            st.dropped += missing
            self._mark(device, int(slots[j]) - missing, int(slots[j]), _DROPOUT)
        dev.last_counter = int(counters[-1])
        st.last_counter = dev.last_counter

        self._place(device, slots, samples[:, unicorn.EEG_SLICE])
        self._update_anchor_and_slip(device, int(slots[-1]), float(timestamps[-1]))

    def _update_anchor_and_slip(self, device: int, slot: int, t: float) -> None:
        # the reference is the lowest-numbered headset that delivered within the last max_lag
        newest = max(
            (d.stats.last_timestamp for d in self.devices if not np.isnan(d.stats.last_timestamp)),
            default=t,
        )
        ref = next(
            i for i, d in enumerate(self.devices)
            if not np.isnan(d.stats.last_timestamp)
            and d.stats.last_timestamp >= newest - self.max_lag_samples / self.sfreq
        )
        if device == ref:
            self._anchor = (float(slot), t)
            self._anchor_device = device
            return
        residual = self.time_to_slot(t) - slot
        dev = self.devices[device]
        if residual > self.slip_threshold:  # runs slow: leave one empty slot
            dev.offset += 1
            dev.stats.slips += 1
            self._mark(device, slot + 1, slot + 2, _SLIP)
        elif residual < -self.slip_threshold:  # runs fast: its next sample is dropped
            dev.offset -= 1
            dev.stats.slips += 1

    # ---- pending grid -----------------------------------------------------------------
    def _ensure(self, stop_slot: int) -> None:
        need = stop_slot - self.next_emit
        cap = len(self._buf)
        if need <= cap:
            return
        new = max(need, 2 * cap)
        buf = np.full((new, self._buf.shape[1]), np.nan, dtype=np.float32)
        have = np.zeros((new, self.n_devices), dtype=bool)
        why = np.zeros((new, self.n_devices), dtype=np.uint8)
        buf[:cap], have[:cap], why[:cap] = self._buf, self._have, self._why
        self._buf, self._have, self._why = buf, have, why

    def _mark(self, device: int, start: int, stop: int, reason: int) -> None:
        start = max(start, self.next_emit)
        if stop <= start:
            return
        self._ensure(stop)
        self._why[start - self.next_emit: stop - self.next_emit, device] = reason

    def _place(self, device: int, slots: np.ndarray, eeg: np.ndarray) -> None:
        dev = self.devices[device]
        base = self.next_emit
        ok = slots >= base
        if dev.filled_until is not None:
            # a slot written already (fast clock after a slip) is not written twice
            ok &= slots >= dev.filled_until
        # keep strictly increasing slots only
        if ok.any():
            idx = np.flatnonzero(ok)
            inc = np.concatenate([[True], np.diff(slots[idx]) > 0])
            ok[idx[~inc]] = False
        dev.stats.late += int((~ok).sum())
        if not ok.any():
            return
        s = slots[ok]
        self._ensure(int(s[-1]) + 1)
        rows = s - base
        cols = slice(device * self.n_eeg, (device + 1) * self.n_eeg)
        self._buf[rows, cols] = eeg[ok]
        self._have[rows, device] = True
        dev.filled_until = int(s[-1]) + 1 if dev.filled_until is None else max(dev.filled_until, int(s[-1]) + 1)

    # ---- output -----------------------------------------------------------------------
    def pop(self, now: float | None = None) -> Block | None:
        """Hand out every slot that all delivering headsets have filled.

        A headset whose newest sample is more than ``max_lag`` older than ``now`` (LSL time;
        default: the newest timestamp seen) is not waited for: its channels stay NaN.
        """
        live = [d for d in self.devices if d.filled_until is not None]
        if not live:
            return None
        if now is None:
            now = max(d.stats.last_timestamp for d in live)
        if len(live) < self.n_devices and now - self._t_first <= self.max_lag_samples / self.sfreq:
            return None  # give a headset that has not delivered yet max_lag to appear
        waiting = [d.filled_until for d in live if d.stats.last_timestamp >= now - self.max_lag_samples / self.sfreq]
        stop = min(waiting) if waiting else max(d.filled_until for d in live)
        if len(waiting) < self.n_devices:
            # while a headset is missing, hold the last `holdback` slots back so that its first
            # samples after a return still find their slots
            stop = min(stop, max(d.filled_until for d in live) - self.holdback_samples)
        return self._emit(stop)

    def flush(self) -> Block | None:
        """Hand out everything pending (at the end of acquisition), closing open gaps."""
        fills = [d.filled_until for d in self.devices if d.filled_until is not None]
        block = self._emit(max(fills)) if fills else None
        closed = []
        for i, d in enumerate(self.devices):
            if d.open_gap is not None:
                closed.append(Gap(i, d.open_gap[0], d.open_gap[1], REASONS[d.open_gap[2]]))
                d.open_gap = None
        if block is None:
            return Block(self.next_emit, np.empty((0, self._buf.shape[1]), np.float32), closed) if closed else None
        block.gaps.extend(closed)
        return block

    def _emit(self, stop: int) -> Block | None:
        n = stop - self.next_emit
        if n <= 0:
            return None
        start = self.next_emit
        eeg = self._buf[:n].copy()
        have = self._have[:n].copy()
        why = self._why[:n].copy()
        gaps = self._gaps(start, have, why)
        # shift the pending window
        cap = len(self._buf)
        self._buf[: cap - n] = self._buf[n:]
        self._buf[cap - n:] = np.nan
        self._have[: cap - n] = self._have[n:]
        self._have[cap - n:] = False
        self._why[: cap - n] = self._why[n:]
        self._why[cap - n:] = _LOST
        self.next_emit = stop
        return Block(start, eeg, gaps)

    def _gaps(self, start: int, have: np.ndarray, why: np.ndarray) -> list[Gap]:
        """Runs of missing slots per device, merged across blocks; a run still open at the end
        of the block is reported when it ends."""
        out: list[Gap] = []
        n = len(have)
        for i, dev in enumerate(self.devices):
            code = np.where(~have[:, i], why[:, i].astype(np.int16), -1)
            edges = np.flatnonzero(np.diff(code)) + 1
            runs = [
                (int(a), int(b), int(code[a]))
                for a, b in zip(np.concatenate([[0], edges]), np.concatenate([edges, [n]]))
                if code[a] >= 0
            ]
            g = dev.open_gap
            if g is not None and not (runs and runs[0][0] == 0 and runs[0][2] == g[2]):
                out.append(Gap(i, g[0], g[1], REASONS[g[2]]))
                dev.open_gap = None
            for a, b, c in runs:
                if dev.open_gap is not None:  # continues from the previous block
                    dev.open_gap[1] += b - a
                else:
                    dev.open_gap = [start + a, b - a, c]
                if b < n:
                    g = dev.open_gap
                    out.append(Gap(i, g[0], g[1], REASONS[g[2]]))
                    dev.open_gap = None
        return out
