# Day 0 of the paper's study (An et al., "Motor Imagery Teleoperation of a Mobile Robot Using a
# Low-Cost Brain-Computer Interface for Multi-Day Validation"; ../shared/SPEC.md).
# Every field is documented in protocols/README.md. Check it: mi-teleop protocol check paper-day0
schema: 1
name: paper-day0
description: >-
  Day 0: signal check, ~5 min practice, 10 calibration datasets (60 runs), 1 validation
  dataset (6 runs), pre-training, 12 robot runs in 2 sessions of 6.
day_kind: first              # day 0: the models are pre-trained on today's data
cue_seconds: 7               # paper: each cue (task) lasts 7 s
sequences_per_class: 3       # paper: a run is 9 sequences, 3 each of NR, NL, NK = 18 cues, 126 s
get_ready_seconds: 5         # our choice: a short "get ready" screen before each run

# Which imagery drives which robot command, and the cue symbol on the crosshair.
# The paper's sentence maps right hand, left hand, kicking, no movement to left yaw, right yaw,
# forward, stationary, in that order; that is shipped exactly here. It is a protocol setting:
# edit the commands (stand, forward, yaw_left, yaw_right) if your study wants another mapping.
classes:
  R: {imagery: "right hand (fingers or arm)", command: yaw_left,  symbol: right}
  L: {imagery: "left hand (fingers or arm)",  command: yaw_right, symbol: left}
  K: {imagery: "kicking (feet)",              command: forward,   symbol: down}
  N: {imagery: "no movement (relax)",         command: stand,     symbol: none}

phases:
  - kind: signal_check
    instructions: "Apply gel until every electrode stays within +/-50 uV."
  - kind: practice             # paper: about 5 minutes of real and imagined movements
    runs: 2                    # 2 x (5 + 126) s + 30 s rest = 4.9 min
    rest_between_runs_s: 30
    instructions: >-
      First run: perform the movements for real (right hand, left hand, kick, stay still).
      Second run: imagine them without moving.
  - kind: calibration          # paper: 10 datasets of 6 runs, 30 s between runs
    datasets: 10
    runs_per_dataset: 6
    rest_between_runs_s: 30
    rest_between_datasets_s: 180   # paper: "additional rest periods" between datasets; 3 min is our choice
  - kind: validation           # paper: 1 validation dataset of 6 runs
    datasets: 1
    runs_per_dataset: 6
    rest_between_runs_s: 30
  - kind: training
    mode: pretrain             # the pair's model from today's calibration data
  - kind: robot                # paper: 12 runs, two sessions of 6, a significant rest between
    sessions: 2
    runs_per_session: 6
    rest_between_runs_s: 30
    rest_between_sessions_s: 600   # "a significant rest"; 10 min is our choice
