"""Cue schedules: the order of cues in a run and the plan of a whole study day. Pure functions.

A run is ``3 * sequences_per_class`` sequences, ``sequences_per_class`` each of NR, NL and NK,
in a random order; each sequence is an N cue followed by the class cue, every cue
``cue_seconds`` long, back to back from the run's start (paper: 9 sequences, 18 cues, 126 s).

Reproducibility: the order is a Fisher-Yates shuffle driven by the raw 64-bit output of
``numpy.random.PCG64(seed)`` (integers drawn by rejection sampling, so unbiased). We use the
bit generator's raw stream and our own shuffle, not ``Generator.shuffle``/``random.shuffle``,
because NumPy guarantees the stream of its bit generators (and of SeedSequence) across
versions and machines, but not the output of ``Generator`` methods, and Python guarantees only
``random.random()``. So a seed gives the same run on every machine and version.

Seeds: a day has one seed (``day_seed`` makes one from, e.g., participant code and day index);
each run's seed is ``run_seed(day_seed, phase_index, block, run, attempt)``, a redone run
(``attempt`` > 0) gets a new but reproducible order. Indices (phase, block, run, ordinal) are
0-based everywhere in this module and in ``plan_to_dict``; labels for people are 1-based.
"""

from __future__ import annotations

import hashlib
import operator
from dataclasses import dataclass, replace

import numpy as np

from .schema import SEQUENCES, Phase, Protocol

_MASK64 = 1 << 64


@dataclass(frozen=True)
class Cue:
    index: int  # 0-based position in the run
    cls: str  # R, L, K or N
    onset: float  # seconds from the run's start
    duration: float  # seconds


@dataclass(frozen=True)
class RunSchedule:
    seed: int
    cues: tuple[Cue, ...]
    duration: float  # seconds: the protocol's run_seconds (>= the cues' total)

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(c.cls for c in self.cues)

    @property
    def sequences(self) -> tuple[str, ...]:
        """("NR", "NK", ...): the run's sequences in order."""
        cl = self.classes
        return tuple(cl[i] + cl[i + 1] for i in range(0, len(cl), 2))

    def cue_at(self, t: float) -> Cue | None:
        """The cue shown t seconds after the run's start, None outside the cues."""
        for c in self.cues:
            if c.onset <= t < c.onset + c.duration:
                return c
        return None


def _seed_int(value, what: str) -> int:
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{what} must be an integer, got {value!r}") from None
    if isinstance(value, bool) or v < 0:
        raise ValueError(f"{what} must be an integer >= 0, got {value!r}")
    return v


def _below(bitgen: np.random.PCG64, n: int) -> int:
    """An unbiased integer in [0, n) from the raw 64-bit stream (rejection sampling)."""
    limit = _MASK64 - (_MASK64 % n)
    while True:
        x = int(bitgen.random_raw())
        if x < limit:
            return x % n


def shuffled(items, seed: int) -> list:
    """Fisher-Yates shuffle of a copy of items, driven by PCG64(seed)'s raw stream."""
    bitgen = np.random.PCG64(_seed_int(seed, "seed"))
    out = list(items)
    for i in range(len(out) - 1, 0, -1):
        j = _below(bitgen, i + 1)
        out[i], out[j] = out[j], out[i]
    return out


def build_run(protocol: Protocol, seed: int) -> RunSchedule:
    """The cues of one run: sequences_per_class each of NR, NL, NK in a seed-given order."""
    seed = _seed_int(seed, "seed")
    order = shuffled([s for s in SEQUENCES for _ in range(protocol.sequences_per_class)], seed)
    d = float(protocol.cue_seconds)
    classes = [c for seq in order for c in seq]
    cues = tuple(Cue(i, c, i * d, d) for i, c in enumerate(classes))
    return RunSchedule(seed, cues, float(protocol.run_seconds))


def run_seed(day_seed: int, phase_index: int, block: int, run: int, attempt: int = 0) -> int:
    """The seed of one run: SeedSequence([day_seed, phase_index, block, run, attempt]).generate_state(1)[0]
    (a 32-bit int). Deterministic; every argument an integer >= 0."""
    words = [
        _seed_int(day_seed, "day_seed"),
        _seed_int(phase_index, "phase_index"),
        _seed_int(block, "block"),
        _seed_int(run, "run"),
        _seed_int(attempt, "attempt"),
    ]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def day_seed(*parts) -> int:
    """A stable day seed (63-bit int, fits SQLite/JSON) from any parts, e.g.
    ``day_seed("P01", 2)``: sha256 of their str() joined by U+001F."""
    digest = hashlib.sha256("\x1f".join(str(p) for p in parts).encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") >> 1


# ---- the day --------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannedRun:
    phase_index: int
    phase_kind: str
    block: int  # dataset / session index within the phase (practice: 0)
    run: int  # index within its block
    ordinal: int  # index within its phase
    seed: int
    schedule: RunSchedule
    rest_after_s: float  # rest after it: between runs, between blocks, 0 after a phase's last run
    attempt: int = 0  # 0 = as planned; >0 = a redone run (DayPlan.redo)

    @property
    def label(self) -> str:
        """e.g. "calibration dataset 3 run 2" (1-based)."""
        block = {"calibration": "dataset", "validation": "dataset", "robot": "session"}.get(self.phase_kind)
        core = (
            f"{self.phase_kind} {block} {self.block + 1} run {self.run + 1}"
            if block
            else f"{self.phase_kind} run {self.ordinal + 1}"
        )
        return core + (f" (attempt {self.attempt + 1})" if self.attempt else "")


@dataclass(frozen=True)
class DayPlan:
    protocol: Protocol
    seed: int
    runs: tuple[PlannedRun, ...]

    def runs_in_phase(self, phase_index: int) -> tuple[PlannedRun, ...]:
        return tuple(r for r in self.runs if r.phase_index == phase_index)

    def counts(self) -> dict[str, int]:
        """{phase kind: number of runs}, for the kinds that have runs, in day order."""
        out: dict[str, int] = {}
        for r in self.runs:
            out[r.phase_kind] = out.get(r.phase_kind, 0) + 1
        return out

    def find(self, phase_index: int, block: int, run: int) -> PlannedRun | None:
        for r in self.runs:
            if (r.phase_index, r.block, r.run) == (phase_index, block, run):
                return r
        return None

    def redo(self, phase_index: int, block: int, run: int, attempt: int) -> PlannedRun:
        """The planned run again with a new, reproducible order (attempt >= 1)."""
        r = self.find(phase_index, block, run)
        if r is None:
            raise KeyError(f"no run {run} in block {block} of phase {phase_index}")
        seed = run_seed(self.seed, phase_index, block, run, attempt)
        return replace(r, seed=seed, schedule=build_run(self.protocol, seed), attempt=attempt)

    @property
    def n_cues(self) -> int:
        return sum(len(r.schedule.cues) for r in self.runs)

    @property
    def recording_seconds(self) -> float:
        """The runs themselves (run_seconds each)."""
        return sum(r.schedule.duration for r in self.runs)

    @property
    def get_ready_total_s(self) -> float:
        return len(self.runs) * self.protocol.get_ready_seconds

    @property
    def rest_seconds(self) -> float:
        return sum(r.rest_after_s for r in self.runs)

    @property
    def total_seconds(self) -> float:
        """get-ready screens + runs + rests. The signal check, training and the transitions
        between phases take as long as they take and are not counted."""
        return self.get_ready_total_s + self.recording_seconds + self.rest_seconds

    def start_times(self) -> tuple[float, ...]:
        """Planned start of each run's get-ready screen, seconds from the first one (runs
        back to back with their rests; non-run phases take no time here)."""
        t, out = 0.0, []
        for r in self.runs:
            out.append(t)
            t += self.protocol.get_ready_seconds + r.schedule.duration + r.rest_after_s
        return tuple(out)


def _phase_runs(protocol: Protocol, phase: Phase, day: int) -> list[PlannedRun]:
    out = []
    for b in range(phase.blocks):
        for k in range(phase.runs_per_block):
            last_in_block = k == phase.runs_per_block - 1
            last_in_phase = last_in_block and b == phase.blocks - 1
            rest = (
                0.0 if last_in_phase else (phase.rest_between_blocks_s if last_in_block else phase.rest_between_runs_s)
            )
            seed = run_seed(day, phase.index, b, k)
            out.append(
                PlannedRun(
                    phase.index,
                    phase.kind,
                    b,
                    k,
                    b * phase.runs_per_block + k,
                    seed,
                    build_run(protocol, seed),
                    float(rest),
                )
            )
    return out


def build_day(protocol: Protocol, seed: int) -> DayPlan:
    """Every run of the day with its cue order (seeded by run_seed(seed, ...)) and rests."""
    seed = _seed_int(seed, "seed")
    runs = [r for p in protocol.phases for r in _phase_runs(protocol, p, seed)]
    return DayPlan(protocol, seed, tuple(runs))


def plan_to_dict(plan: DayPlan) -> dict:
    """A JSON-ready description of the plan (0-based indices, seconds)."""
    p = plan.protocol
    starts = plan.start_times()
    return {
        "protocol": {
            "name": p.name,
            "sha256": p.sha256,
            "source": p.source,
            "schema": p.schema,
            "day_kind": p.day_kind,
            "cue_seconds": p.cue_seconds,
            "sequences_per_class": p.sequences_per_class,
            "cues_per_run": p.cues_per_run,
            "run_seconds": p.run_seconds,
            "get_ready_seconds": p.get_ready_seconds,
            "classes": {
                k: {"imagery": c.imagery, "command": c.command, "symbol": c.symbol} for k, c in p.classes.items()
            },
        },
        "seed": plan.seed,
        "phases": [
            {
                "index": ph.index,
                "kind": ph.kind,
                "mode": ph.mode,
                "blocks": ph.blocks,
                "block_label": ph.block_label,
                "runs_per_block": ph.runs_per_block,
                "runs": ph.n_runs,
                "rest_between_runs_s": ph.rest_between_runs_s,
                "rest_between_blocks_s": ph.rest_between_blocks_s,
                "command_source": ph.command_source,
                "instructions": ph.instructions,
            }
            for ph in p.phases
        ],
        "runs": [
            {
                "phase_index": r.phase_index,
                "phase_kind": r.phase_kind,
                "block": r.block,
                "run": r.run,
                "ordinal": r.ordinal,
                "label": r.label,
                "seed": r.seed,
                "attempt": r.attempt,
                "start_s": t,
                "get_ready_s": p.get_ready_seconds,
                "duration_s": r.schedule.duration,
                "rest_after_s": r.rest_after_s,
                "sequences": list(r.schedule.sequences),
                "cues": [
                    {"index": c.index, "class": c.cls, "onset": c.onset, "duration": c.duration}
                    for c in r.schedule.cues
                ],
            }
            for r, t in zip(plan.runs, starts)
        ],
        "totals": {
            "runs": len(plan.runs),
            "cues": plan.n_cues,
            "counts": plan.counts(),
            "recording_s": plan.recording_seconds,
            "get_ready_s": plan.get_ready_total_s,
            "rest_s": plan.rest_seconds,
            "total_s": plan.total_seconds,
            "total_minutes": plan.total_seconds / 60.0,
            "not_counted": "signal check, training and transitions between phases",
        },
    }


def _min(s: float) -> str:
    return f"{s / 60:.1f} min"


def summary_text(plan: DayPlan) -> str:
    """A few lines for people: classes, the run, each phase, totals."""
    p = plan.protocol
    spc = p.sequences_per_class
    symbol = {"none": "crosshair", "right": "right arrow", "left": "left arrow", "up": "up arrow", "down": "down arrow"}
    lines = [
        f"{p.name}: {'first day (day 0)' if p.day_kind == 'first' else 'later day (day N)'}, "
        f"schema {p.schema}, sha256 {p.sha256[:12]}, seed {plan.seed}",
    ]
    if p.description.strip():
        lines.append("  " + " ".join(p.description.split()))
    lines.append(
        "classes: " + "; ".join(f"{k} {c.imagery} -> {c.command} ({symbol[c.symbol]})" for k, c in p.classes.items())
    )
    run = (
        f"run: {3 * spc} sequences ({spc} each of NR, NL, NK) = {p.cues_per_run} cues x "
        f"{p.cue_seconds:g} s = {p.cue_time_per_run:g} s"
    )
    if p.run_seconds != p.cue_time_per_run:
        run += f", run {p.run_seconds:g} s"
    lines.append(run + f"; get ready {p.get_ready_seconds:g} s before each run")
    lines.append("phases:")
    for ph in p.phases:
        name = ph.kind + (f" ({ph.mode})" if ph.mode else "")
        if not ph.has_runs:
            lines.append(f"  [{ph.index}] {name}")
            continue
        runs = plan.runs_in_phase(ph.index)
        secs = sum(p.get_ready_seconds + r.schedule.duration + r.rest_after_s for r in runs)
        if ph.kind == "practice":
            shape = f"{ph.n_runs} run{'s' * (ph.n_runs != 1)}"
        else:
            lbl = ph.block_label
            shape = (
                f"{ph.blocks} {lbl}{'s' * (ph.blocks != 1)} x {ph.runs_per_block} "
                f"run{'s' * (ph.runs_per_block != 1)} = {ph.n_runs} run{'s' * (ph.n_runs != 1)}"
            )
        rests = []
        if ph.runs_per_block > 1:
            rests.append(f"{ph.rest_between_runs_s:g} s rest between runs")
        if ph.blocks > 1:
            rests.append(f"{ph.rest_between_blocks_s:g} s between {ph.block_label}s")
        lines.append(
            f"  [{ph.index}] {name:<12} "
            + ", ".join([shape, f"{sum(len(r.schedule.cues) for r in runs)} cues", *rests, _min(secs)])
        )
    c = plan.counts()
    datasets = sum(ph.blocks for ph in p.phases if ph.kind in ("calibration", "validation"))
    lines.append(
        f"total: {len(plan.runs)} runs ({', '.join(f'{n} {k}' for k, n in c.items())}), "
        f"{datasets} datasets, {plan.n_cues} cues; recording {_min(plan.recording_seconds)}, "
        f"get ready {_min(plan.get_ready_total_s)}, rests {_min(plan.rest_seconds)}; "
        f"total {_min(plan.total_seconds)} ({plan.total_seconds / 3600:.2f} h; signal check, training "
        "and phase transitions not counted)"
    )
    return "\n".join(lines)
