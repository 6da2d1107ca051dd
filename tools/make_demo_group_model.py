"""Rebuild the demo's group model, ``resources/demo_group_model.pt`` and its ``.json``, in one command::

    python tools/make_demo_group_model.py            # about 15-30 min on 2 CPU cores, a few on a GPU

It runs ``mi-teleop simulate`` for a few simulated participants (different seeds, none of them the
demo's default participant: seed 0) into a work folder, ``mi-teleop pretrain-group`` on them, and
writes the model to ``resources/`` with its SHA-256, its pool and its validation in the json (the
model file's metadata holds only the recipe, not the work folder's run ids or recording hashes,
so that the same command gives the same weights and the same file on the same torch version).
``mi-teleop demo`` (protocols/demo.yaml, ``base_model: demo``) fine-tunes it on the day's short
calibration. Rerun after a change of the decoder, the windows or the simulator; an interrupted run
continues (participants already simulated are kept, the pre-training resumes from its checkpoint).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "resources" / "demo_group_model.pt"
#: the recipe (the shipped model's); seeds 1001.. keep clear of the demo's default participant (seed 0)
PARTICIPANTS = 4
FIRST_SEED = 1001
DATASETS = 2
VALIDATION_RUNS = 1
SKILL = 0.8
EPOCHS = 20


def cli(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "app.cli", *args]
    print("$ mi-teleop " + " ".join(args), flush=True)
    res = subprocess.run(cmd, cwd=REPO, text=True, stdout=None if args[0] != "models" else subprocess.PIPE)
    if res.returncode != 0:
        raise SystemExit(f"make_demo_group_model: `mi-teleop {' '.join(args)}` failed (exit {res.returncode})")
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, default=REPO / "build" / "demo-group-pool", help="work data folder")
    p.add_argument("--out", type=Path, default=OUT, help="the model file to write (its .json beside it)")
    p.add_argument("--participants", type=int, default=PARTICIPANTS)
    p.add_argument("--epochs", type=int, default=EPOCHS)
    p.add_argument("--datasets", type=int, default=DATASETS, help="calibration datasets per participant")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    a = p.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from app.storage.db import Database
    from decoder.model_files import load_model, save_model, sha256_bytes
    from drivers.eeg import unicorn

    codes = [f"SIM-{i + 1:02d}" for i in range(a.participants)]  # codes no lab gives a participant
    dd = ["--data-dir", str(a.work)]
    a.work.mkdir(parents=True, exist_ok=True)
    db_path = a.work / "mi-teleop.sqlite"
    for i, code in enumerate(codes):
        if db_path.exists():
            db = Database(db_path)
            n = db.db.execute(
                "select count(*) from runs join sessions on runs.session_id = sessions.id where "
                "sessions.participant = ? and runs.phase_kind = 'calibration' and runs.status = 'complete'",
                [code],
            ).fetchone()[0]
            done = n >= 6 * a.datasets  # an interrupted simulate is redone: delete --work to start over
            db.close()
            if done:
                continue
        seed = str(FIRST_SEED + i)
        sim = ["--seed", seed, "--skill", str(SKILL), "--datasets", str(a.datasets)]
        cli("simulate", *dd, "--participant", code, *sim, "--validation-runs", str(VALIDATION_RUNS))
        print()
    train = ["pretrain-group", *dd, "--participants", *codes, "--epochs", str(a.epochs), "--name", "demo"]
    train += [*(["--device", a.device] if a.device else []), *(["--threads", str(a.threads)] if a.threads else [])]
    cli(*train)
    db = Database(db_path)
    row = [r for r in db.models() if (r["metrics"] or {}).get("group", {}).get("name") == "demo"][-1]
    db.close()
    model, info = load_model(a.work / row["path"], expected_sha256=row["sha256"], channel_names=unicorn.CHANNEL_NAMES)
    seeds = {code: FIRST_SEED + i for i, code in enumerate(codes)}
    recipe = {
        "participants": codes,
        "simulated": {"seeds": seeds, "skill": SKILL, "day": 0, "calibration_datasets": a.datasets},
        "validation_runs": VALIDATION_RUNS,
        "epochs": a.epochs,
        "seed": 0,
    }
    meta = {"mode": "group", "name": "demo", "participants": codes, "recipe": recipe}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    save_model(a.out, model, channel_names=unicorn.CHANNEL_NAMES, meta=meta)
    sha = sha256_bytes(a.out.read_bytes())
    metrics = row["metrics"]
    doc = {
        "sha256": sha,
        "participants": codes,
        "days": [0],
        "n_windows": row["n_windows"],
        "recipe": recipe,
        "pool": {c: {"seed": seeds[c], "classes": v["classes"]} for c, v in metrics["group"]["pool"].items()},
        "validation": metrics.get("validation"),
        "validation_data": metrics.get("validation_data"),
        "hyperparameters": {k: v for k, v in row["hyperparameters"].items() if k not in ("model", "device")},
        "command": "python tools/make_demo_group_model.py",
    }
    a.out.with_suffix(".json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    size = a.out.stat().st_size
    val = (metrics.get("validation") or {}).get("balanced_accuracy")
    print(
        f"make_demo_group_model: {a.out} ({size / 1e6:.2f} MB, sha256 {sha[:12]}), pool {', '.join(codes)}"
        + (f", validation accuracy {val:.1%} on the pool's validation runs" if val is not None else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
