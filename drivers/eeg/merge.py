"""Merging the two Unicorn headsets onto one 250 Hz sample grid (pure; no LSL, no threads).

Every merged sample ("slot") has an absolute index ``k`` on one grid. A headset's samples are
placed by their **counter**: once a headset is synchronised, ``slot = counter + offset``, so a
counter jump (Bluetooth dropout) leaves exactly that many empty slots, and samples are never
duplicated or reordered. The **LSL timestamps** (clock-corrected by the inlet) decide the offset:
when a headset first appears, comes back after being lost, or its counter restarts,
``slot = round(time_to_slot(t))``; and they keep the second headset in step with the first.

Each headset's clock is smoothed here, against its counter: ``clock = EMA(t - counter / 250)``
with a 10 s time constant. This is liblsl's dejittering done right for a device that drops
samples: liblsl's ``proc_dejitter`` regresses time on the number of samples *received*, so after
a 15-sample dropout it dates every later sample 60 ms early for minutes; the counter knows
better. The two crystals drift apart by some ppm, so when the smoothed clocks say a headset sits
more than ``slip_threshold`` samples off its counter slot, its offset moves by one ("slip": one
empty slot if it runs slow, one dropped sample if it runs fast), recorded as a gap.

The time reference is the lowest-numbered headset that is delivering (device 1 normally):
``time_to_slot(t) = (t - clock_ref) * 250 + offset_ref``, which also maps marker timestamps to
sample indices, so markers and samples go through the same clock correction.

Slots are handed out in order by :meth:`PairAligner.pop` once every headset has delivered them,
or, for a headset that has delivered nothing for ``max_lag``, without it (its channels NaN, gap
reason ``lost``; the newest ``holdback`` slots are then held back so that the headset's first
samples after a return still find their slots: a new LSL inlet delivers its first samples in one
burst about 0.65 s after it opens, so the default holdback is 1 s). Samples that arrive for slots
already handed out are dropped and counted (``late``).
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
    clock: float | None = None  # smoothed (timestamp - counter / sfreq)
    synced_samples: int = 0  # samples since the offset was last set from timestamps
    settled: bool = False  # the offset has been checked against a settled clock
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
        clock_tau: float = 10.0,
        slip_after: float = 5.0,
    ):
        self.n_devices = n_devices
        self.sfreq = sfreq
        self.n_eeg = unicorn.N_EEG_PER_DEVICE
        self.max_lag_samples = int(round(max_lag * sfreq))
        self._max_lag_s = self.max_lag_samples / sfreq
        self.max_jump = int(round(max_counter_jump * sfreq))
        self.slip_threshold = slip_threshold
        self.holdback_samples = int(round(holdback * sfreq))
        self.slip_after_samples = int(round(slip_after * sfreq))
        self.devices = [_Device() for _ in range(n_devices)]
        self.next_emit = 0
        self._ref: int | None = None  # the device whose clock is the time reference
        self._t_first = float("nan")
        self._alpha = 1.0 / (clock_tau * sfreq)  # EMA weight per sample
        cap = 4 * int(sfreq)
        self._buf = np.full((cap, n_devices * self.n_eeg), np.nan, dtype=np.float32)
        self._have = np.zeros((cap, n_devices), dtype=bool)
        self._why = np.zeros((cap, n_devices), dtype=np.uint8)
        self._off = 0

    # ---- time model -------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self._ref is not None

    def time_to_slot(self, t: float) -> float:
        """Fractional slot index of LSL time ``t`` (clock-corrected); NaN before any sample."""
        if self._ref is None:
            return float("nan")
        ref = self.devices[self._ref]
        return (t - ref.clock) * self.sfreq + ref.offset

    def slot_to_time(self, k: float) -> float:
        if self._ref is None:
            return float("nan")
        ref = self.devices[self._ref]
        return ref.clock + (k - ref.offset) / self.sfreq

    def stats(self, device: int) -> DeviceStats:
        return self.devices[device].stats

    # ---- input ------------------------------------------------------------------------
    def push(self, device: int, samples: np.ndarray, timestamps: np.ndarray) -> None:
        """Add a chunk of one headset's stream: ``samples`` (n, 17) in the Unicorn layout."""
        n = len(samples)
        if n == 0:
            return
        if samples.ndim != 2 or samples.shape[1] != unicorn.N_STREAM_CHANNELS:
            raise ValueError(f"device {device + 1}: expected (n, 17) Unicorn samples, got {samples.shape}")
        dev = self.devices[device]
        st = dev.stats
        c_first = round(float(samples[0, unicorn.COUNTER_INDEX]))
        c_last = round(float(samples[-1, unicorn.COUNTER_INDEX]))
        t_last = float(timestamps[-1])
        st.received += n
        st.battery = float(samples[-1, unicorn.BATTERY_INDEX])
        st.last_timestamp = t_last
        if self._ref is None:
            self._t_first = float(timestamps[0])
        last = dev.last_counter
        if dev.offset is not None and last is not None and c_first == last + 1 and c_last - c_first == n - 1:
            # the common case: the counter runs on without a jump (counters only increase, so
            # matching ends mean every sample in between is there)
            dev.last_counter = st.last_counter = c_last
            # np.add.reduce(ts) / n is np.mean's own sum and division, without its Python wrapper
            self._smooth_clock(dev, float(np.add.reduce(timestamps)) / n - (c_first + c_last) / 2 / self.sfreq, n)
            self._place_run(device, c_first + dev.offset, samples[:, unicorn.EEG_SLICE])
            self._reference_and_slip(device, c_last + dev.offset)
            return
        timestamps = np.asarray(timestamps, dtype=np.float64)
        counters = np.rint(samples[:, unicorn.COUNTER_INDEX]).astype(np.int64)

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
            clock = float(np.mean(timestamps[a:b] - counters[a:b] / self.sfreq))
            if breaks[a]:
                if self._ref is None:  # the very first sample: slot 0
                    dev.offset = -int(counters[a])
                    self._ref = device
                else:
                    k = int(round(self.time_to_slot(clock + counters[a] / self.sfreq)))
                    if dev.offset is not None:
                        st.resyncs += 1
                    dev.offset = k - int(counters[a])
                dev.clock = clock
                dev.synced_samples = b - a
                dev.settled = False
            else:
                self._smooth_clock(dev, clock, b - a)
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
        self._reference_and_slip(device, int(slots[-1]))

    def _smooth_clock(self, dev: _Device, clock: float, n: int) -> None:
        # a running mean while the clock is young, then the EMA
        dev.synced_samples += n
        w = max(1.0 - (1.0 - self._alpha) ** n, n / dev.synced_samples)
        dev.clock += w * (clock - dev.clock)

    def _reference_and_slip(self, device: int, slot: int) -> None:
        # the reference is the lowest-numbered headset that delivered within the last max_lag
        stamps = [d.stats.last_timestamp for d in self.devices]
        newest = max([x for x in stamps if x == x])
        limit = newest - self.max_lag_samples / self.sfreq
        ref = device
        for i, x in enumerate(stamps):
            if x >= limit and self.devices[i].clock is not None:  # NaN compares False
                ref = i
                break
        self._ref = ref
        if device == ref:
            return
        dev, r = self.devices[device], self.devices[ref]
        if min(dev.synced_samples, r.synced_samples) < self.slip_after_samples:
            return  # the smoothed clocks are not settled yet
        # where this headset's samples sit in time, relative to their slots, in samples
        residual = (dev.clock - r.clock) * self.sfreq - (dev.offset - r.offset)
        if abs(residual) <= self.slip_threshold:
            dev.settled = True
            return
        # a settled clock drifts by single samples; a young one (its offset came from one
        # jittery chunk) is corrected once by the whole error
        step = (1 if residual > 0 else -1) if dev.settled else int(round(residual))
        dev.settled = True
        dev.offset += step
        dev.stats.slips += 1
        if step > 0:  # runs slow: leave empty slots
            self._mark(device, slot + 1, slot + 1 + step, _SLIP)
        # runs fast (step < 0): its next -step samples land on filled slots and are dropped

    # ---- pending grid -----------------------------------------------------------------
    # Slot k lives in row k - next_emit + _off of the pending arrays; rows before _off were
    # handed out already and are reclaimed by compacting once _off passes half the capacity.
    def _row(self, slot):
        return slot - self.next_emit + self._off

    def _ensure(self, stop_slot: int) -> None:
        """Make room for slots up to ``stop_slot`` (exclusive)."""
        cap = len(self._buf)
        if self._row(stop_slot) > cap:
            need = stop_slot - self.next_emit
            self._compact(cap if need <= cap // 2 else max(need, 2 * cap))

    def _compact(self, new_cap: int) -> None:
        off, keep = self._off, len(self._buf) - self._off
        buf = np.full((new_cap, self._buf.shape[1]), np.nan, dtype=np.float32)
        have = np.zeros((new_cap, self.n_devices), dtype=bool)
        why = np.zeros((new_cap, self.n_devices), dtype=np.uint8)
        buf[:keep], have[:keep], why[:keep] = self._buf[off:], self._have[off:], self._why[off:]
        self._buf, self._have, self._why = buf, have, why
        self._off = 0

    def _mark(self, device: int, start: int, stop: int, reason: int) -> None:
        start = max(start, self.next_emit)
        if stop <= start:
            return
        self._ensure(stop)
        self._why[self._row(start) : self._row(stop), device] = reason

    def _place_run(self, device: int, first: int, eeg: np.ndarray) -> None:
        """Place consecutive samples starting at slot ``first``."""
        dev = self.devices[device]
        fu = dev.filled_until
        n = len(eeg)
        if first >= self.next_emit and (fu is None or first >= fu):
            stop = first + n
            if self._row(stop) > len(self._buf):
                self._ensure(stop)
            r = first - self.next_emit + self._off
            self._buf[r : r + n, device * self.n_eeg : (device + 1) * self.n_eeg] = eeg
            self._have[r : r + n, device] = True
            dev.filled_until = stop
        else:
            self._place(device, np.arange(first, first + n), eeg)

    def _place(self, device: int, slots: np.ndarray, eeg: np.ndarray) -> None:
        dev = self.devices[device]
        lowest = self.next_emit if dev.filled_until is None else max(self.next_emit, dev.filled_until)
        cols = slice(device * self.n_eeg, (device + 1) * self.n_eeg)
        n = len(slots)
        first, last = int(slots[0]), int(slots[-1])
        if first >= lowest and last - first == n - 1:  # consecutive and all new: one slice
            self._ensure(last + 1)
            r = self._row(first)
            self._buf[r : r + n, cols] = eeg
            self._have[r : r + n, device] = True
            dev.filled_until = last + 1
            return
        # a slot written already (fast clock after a slip) or handed out is not written again;
        # only strictly increasing slots are kept
        ok = slots >= lowest
        if ok.any():
            idx = np.flatnonzero(ok)
            inc = np.concatenate([[True], np.diff(slots[idx]) > 0])
            ok[idx[~inc]] = False
        dev.stats.late += int((~ok).sum())
        if not ok.any():
            return
        s = slots[ok]
        self._ensure(int(s[-1]) + 1)
        rows = self._row(s)
        self._buf[rows, cols] = eeg[ok]
        self._have[rows, device] = True
        dev.filled_until = int(s[-1]) + 1 if dev.filled_until is None else max(dev.filled_until, int(s[-1]) + 1)

    # ---- output -----------------------------------------------------------------------
    def pop(self, now: float | None = None) -> Block | None:
        """Hand out every slot that all delivering headsets have filled.

        A headset whose newest sample is more than ``max_lag`` older than ``now`` (LSL time;
        default: the newest timestamp seen) is not waited for: its channels stay NaN.
        """
        if now is not None:
            # the common case, once per chunk: every headset delivering within max_lag; the
            # slots all of them have filled go out (what the general rule below gives then)
            limit = now - self._max_lag_s
            stop = None
            for d in self.devices:
                fu = d.filled_until
                if fu is None or not d.stats.last_timestamp >= limit:
                    break
                if stop is None or fu < stop:
                    stop = fu
            else:
                return None if stop is None else self._emit(stop)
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
        self._ensure(stop)
        start, a = self.next_emit, self._off
        eeg = self._buf[a : a + n].copy()
        have = self._have[a : a + n]
        gaps = self._gaps(start, have, self._why[a : a + n])
        self._buf[a : a + n] = np.nan
        self._have[a : a + n] = False
        self._why[a : a + n] = _LOST
        self.next_emit = stop
        self._off = a + n
        if self._off > len(self._buf) // 2:
            self._compact(len(self._buf))
        return Block(start, eeg, gaps)

    def _gaps(self, start: int, have: np.ndarray, why: np.ndarray) -> list[Gap]:
        """Runs of missing slots per device, merged across blocks; a run still open at the end
        of the block is reported when it ends."""
        out: list[Gap] = []
        n = len(have)
        if all(d.open_gap is None for d in self.devices) and have.all():
            return out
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
