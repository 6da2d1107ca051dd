"""Runs that did not come from a live session: imported public EEG, and simulated days.

Both are written exactly like a live run (a BDF+ recording with ``cue/X`` and ``cue/end``
markers, a ``recordings`` row and a ``runs`` row with status ``complete``), so training,
evaluation and export treat them the same way.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.storage.db import Database
from app.storage.recorder import relative_to
from drivers.eeg import unicorn
from drivers.eeg.recording import RecordingWriter


def write_run(
    db: Database,
    data_dir: Path,
    session_id: int,
    code: str,
    data: np.ndarray,
    annotations,
    *,
    phase_kind: str,
    block: int,
    run: int,
    phase_index: int = 0,
    kind: str = "import",
    note: str = "",
    sfreq: float = unicorn.SFREQ,
    seed: int = 0,
):
    """Write one run's ``(n_samples, 16)`` µV signal and markers; returns (recording id, summary)."""
    folder = Path(data_dir) / "recordings" / code
    folder.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    out = folder / f"{code}_{kind}_{stamp}_s{session_id}_{phase_kind}{block + 1:02d}-{run + 1:02d}.bdf"
    with RecordingWriter(out, unicorn.CHANNEL_NAMES, sfreq, subject_code=code) as w:
        w.append(data)
        for onset, dur, text in annotations:
            w.annotate(int(round(onset * sfreq)), int(round(dur * sfreq)), text)
    summ = w.close()
    rid = db.add_recording(
        relative_to(out, data_dir), session_id, kind=kind, channel_names=unicorn.CHANNEL_NAMES, sfreq=sfreq
    )
    db.update_recording(
        rid,
        status="complete",
        sha256=summ.sha256,
        n_samples=summ.n_samples,
        ended_at=datetime.now(UTC).isoformat(),
        message=note,
    )
    db.add_run(
        session_id=session_id,
        phase_index=phase_index,
        phase_kind=phase_kind,
        block=block,
        run=run,
        attempt=0,
        status="complete",
        seed=seed,
        schedule="[]",
        recording_id=rid,
        note=note,
    )
    return rid, summ


def simulate_day(
    db: Database,
    data_dir: Path,
    code: str,
    day_index: int,
    *,
    skill: float = 0.8,
    datasets: int = 3,
    runs_per_dataset: int = 6,
    validation_runs: int = 6,
    seed: int = 0,
    sequences_per_class: int = 3,
    lead_s: float = 5.0,
    progress=None,
) -> int:
    """A simulated participant's calibration datasets and validation dataset of one day, offline.

    The cue schedules are the paper's (9 sequences NR/NL/NK per run, 7 s cues); the EEG is the
    simulated participant's (:mod:`drivers.eeg.simulator`) following those cues, generated
    as fast as the CPU allows instead of in real time. Returns the session id.
    """
    from drivers.eeg.simulator import SimSettings, SimulatedParticipant
    from protocols import markers as mk
    from protocols.schedule import build_run, run_seed
    from protocols.schema import load_named

    protocol = load_named("paper-day0" if day_index == 0 else "paper-dayN")
    if sequences_per_class != protocol.sequences_per_class:
        import dataclasses

        protocol = dataclasses.replace(protocol, sequences_per_class=sequences_per_class)
    session_id = db.start_session(
        code, day_index, headsets=list(unicorn.DEFAULT_SIM_SERIALS), protocol=f"simulated (skill {skill:g})"
    )
    sim = SimulatedParticipant(SimSettings(seed=seed, skill=skill, day=day_index))
    sfreq = unicorn.SFREQ
    plan = [("calibration", b, r) for b in range(datasets) for r in range(runs_per_dataset)]
    plan += [("validation", 0, r) for r in range(validation_runs)]
    for i, (phase_kind, block, run) in enumerate(plan):
        schedule = build_run(
            protocol, run_seed(seed * 1000 + day_index, 1 if phase_kind == "calibration" else 2, block, run)
        )
        start = sim.n_generated
        sim.note_rest(start)
        ann = []
        for cue in schedule.cues:
            onset = lead_s + cue.onset
            sim.set_class(cue.cls, start + int(round(onset * sfreq)))
            ann.append((onset, 0.0, mk.cue_marker(cue.cls)))
        end_s = lead_s + schedule.cues[-1].onset + schedule.cues[-1].duration
        sim.note_rest(start + int(round(end_s * sfreq)))
        ann.append((end_s, 0.0, mk.CUE_END))
        rows, _delivered = sim.generate(int(round((end_s + 1.0) * sfreq)))
        eeg = np.concatenate([rows[:, 0, unicorn.EEG_SLICE], rows[:, 1, unicorn.EEG_SLICE]], axis=1)
        write_run(
            db,
            data_dir,
            session_id,
            code,
            eeg.astype(np.float64),
            ann,
            phase_kind=phase_kind,
            block=block,
            run=run,
            phase_index=1 if phase_kind == "calibration" else 2,
            kind="sim",
            note=f"simulated, skill {skill:g}",
            seed=schedule.seed,
        )
        rest = sim.generate(int(30 * sfreq))  # the 30 s rest between runs (fatigue recovers)
        del rest
        if progress:
            progress(i + 1, len(plan))
    db.end_session(session_id, "complete")
    return session_id
