"""Replay for analysis: the decisions a registered model would have made on a stored robot run.

The run's recording is high-passed with the same causal FIR as the live acquisition (its 65 taps
forget the start-up after 65 samples, so the windows are the ones the online decoder saw, to
float rounding), cut on the run's decision grid and decoded with the same
:class:`decoder.online.OnlineDecoder` checks and the same :class:`decoder.online.CommandPolicy`.
The grid is the one the run was decoded on (its stored decisions' window ends) or, for a run
without decisions, the online rule: one window ending every 250 samples, anchored at the
recording's first cue marker. Labels come from the recording's own markers. Nothing is written
(``mi-teleop replay-decisions`` hands it the read-only database of
:func:`app.storage.readonly.open_readonly`): the result is rows shaped like the ``decisions``
table (without latencies) and their accuracy.
Faster than real time: a 126 s run is a few hundred milliseconds of inference.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.paths import stored_path
from app.storage.db import Database
from app.training.job import load_registered
from decoder.live_scores import live_accuracy
from decoder.online import STEP, WINDOW, CommandPolicy, CueSpan, OnlineDecoder, label_window
from decoder.windows import cues_from_annotations
from drivers.eeg import unicorn
from drivers.eeg.filters import highpass
from drivers.eeg.recording import RecordingError, read_recording
from protocols.markers import CLASSES
from protocols.schema import parse_protocol


class ReplayError(RuntimeError):
    pass


def replay_run(db: Database, data_dir: str | Path, run_id: int, model_id: int) -> dict:
    """``{"rows": [...], "accuracy": float | None, "n_scored", "n_correct", "n_none", "model_id", "run_id"}``."""
    run = db.run(run_id)
    if run is None:
        raise ReplayError(f"no run {run_id} in {db.path}")
    if run["phase_kind"] != "robot":
        raise ReplayError(f"run {run_id} is a {run['phase_kind']} run, not a robot run")
    if not run["recording_id"]:
        raise ReplayError(f"run {run_id} has no recording")
    rec_row = db.recording(run["recording_id"])
    path = stored_path(Path(data_dir), rec_row["path"])
    try:
        rec = read_recording(path)
    except (RecordingError, OSError) as e:
        raise ReplayError(f"run {run_id}: cannot read its recording {path}: {e}") from e
    session = db.session(run["session_id"])
    protocol = parse_protocol(session["protocol_text"], session["protocol"]) if session.get("protocol_text") else None
    mapping = dict(protocol.mapping) if protocol else {"R": "yaw_left", "L": "yaw_right", "K": "forward", "N": "stand"}
    try:
        model = load_registered(db, data_dir, db.model(model_id))
    except KeyError as e:
        raise ReplayError(str(e)) from None
    decoder = OnlineDecoder(model, CLASSES, unicorn.CHANNEL_NAMES)
    policy = CommandPolicy(mapping, list(CLASSES))
    filtered = highpass(rec.data).astype(np.float32)
    cues = [CueSpan(c.start, c.stop, c.cls) for c in cues_from_annotations(rec.annotations, rec.sfreq, len(rec.data))]
    if not cues:
        raise ReplayError(f"run {run_id}: its recording {path} has no cue markers")
    stored = db.decisions(run_id=run_id)
    if stored and all(d["rec_end_sample"] is not None for d in stored):
        ends = [(d["k"], int(d["rec_end_sample"])) for d in stored]
    else:
        anchor = cues[0].start
        n = (cues[-1].stop - anchor) // STEP
        ends = [(k, anchor + STEP * (k + 1)) for k in range(n)]
    rows = []
    for k, end in ends:
        if end - WINDOW < 0 or end > len(filtered):
            window = np.full((WINDOW, filtered.shape[1]), np.nan, np.float32)  # not in the recording: no decision
        else:
            window = filtered[end - WINDOW : end]
        d = decoder.decide(window, end)
        command, _ = policy(d)
        cued, scored = label_window(end, cues)
        rows.append(
            {
                "run_id": run_id,
                "model_id": model_id,
                "k": k,
                "rec_end_sample": end,
                "cued": cued,
                "scored": int(scored),
                "cls": d.cls,
                "probs": list(d.probs) if d.probs else None,
                "command": command.value,
                "reason": d.reason,
            }
        )
    acc, n_scored, n_correct, n_none = live_accuracy(
        (r["cued"], r["cls"], bool(r["scored"])) for r in rows if r["cued"] is not None
    )
    return {
        "run_id": run_id,
        "model_id": model_id,
        "rows": rows,
        "accuracy": acc,
        "n_scored": n_scored,
        "n_correct": n_correct,
        "n_none": n_none,
    }
