# A whole day in a few minutes, for demos and tests: the paper's phases with very few runs.
# Cues keep the paper's 7 s; a run is 3 sequences (NR, NL, NK in random order) = 6 cues = 42 s.
# Every field is documented in protocols/README.md. Check it: mi-teleop protocol check demo
schema: 1
name: demo
description: "Demo day: every phase of day 0 with 1-2 runs each, fine-tuning the shipped demo group model (about 5 minutes)."
day_kind: first
cue_seconds: 7
sequences_per_class: 1
get_ready_seconds: 3

# The paper's mapping (right hand -> left yaw, left hand -> right yaw, kicking -> forward,
# no movement -> stand), editable.
classes:
  R: {imagery: "right hand", command: yaw_left,  symbol: right}
  L: {imagery: "left hand",  command: yaw_right, symbol: left}
  K: {imagery: "kicking (feet)", command: forward, symbol: down}
  N: {imagery: "no movement", command: stand, symbol: none}

phases:
  - {kind: signal_check}
  - {kind: practice, runs: 1, rest_between_runs_s: 5, instructions: "Try the movements, then imagine them."}
  - {kind: calibration, datasets: 2, runs_per_dataset: 1, rest_between_runs_s: 5, rest_between_datasets_s: 5}
  - {kind: validation, datasets: 1, runs_per_dataset: 1, rest_between_runs_s: 5}
  # the day-N flow from a group model: fine-tunes resources/demo_group_model.pt (pre-trained on simulated
  # participants; tools/make_demo_group_model.py) for the paper's 15 epochs; when that file is missing
  # or corrupt it says so and pre-trains from scratch for 30 epochs instead
  - {kind: training, mode: finetune, base_model: demo}
  - {kind: robot, sessions: 1, runs_per_session: 2, rest_between_runs_s: 5, rest_between_sessions_s: 5}
