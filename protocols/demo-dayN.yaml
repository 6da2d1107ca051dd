# A later demo day in a few minutes, for demos and tests: fine-tune the demo day 0 model and drive.
# Cues keep the paper's 7 s; a run is 3 sequences (NR, NL, NK in random order) = 6 cues = 42 s.
# Every field is documented in protocols/README.md. Check it: mi-teleop protocol check demo-dayN
schema: 1
name: demo-dayN
description: "Demo later day: 1 calibration run, 1 validation run, fine-tuning, 2 robot runs (about 4 minutes)."
day_kind: later
cue_seconds: 7
sequences_per_class: 1
get_ready_seconds: 3

classes:
  R: {imagery: "right hand", command: yaw_left,  symbol: right}
  L: {imagery: "left hand",  command: yaw_right, symbol: left}
  K: {imagery: "kicking (feet)", command: forward, symbol: down}
  N: {imagery: "no movement", command: stand, symbol: none}

phases:
  - {kind: signal_check}
  - {kind: calibration, datasets: 1, runs_per_dataset: 1, rest_between_runs_s: 5}
  - {kind: validation, datasets: 1, runs_per_dataset: 1, rest_between_runs_s: 5}
  - {kind: training, mode: finetune}   # the paper's 15 epochs on the CV block and the final layer
  - {kind: robot, sessions: 1, runs_per_session: 2, rest_between_runs_s: 5, rest_between_sessions_s: 5}
