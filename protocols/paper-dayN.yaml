# A later day (day N >= 1) of the paper's study (../shared/SPEC.md): 3 calibration datasets and
# 1 validation dataset to fine-tune the pre-trained model, then 12 robot runs.
# Every field is documented in protocols/README.md. Check it: mi-teleop protocol check paper-dayN
schema: 1
name: paper-dayN
description: >-
  Day N: signal check, 3 calibration datasets (18 runs, 38 min of cues), 1 validation
  dataset (6 runs), fine-tuning, 12 robot runs in 2 sessions of 6.
day_kind: later              # fine-tunes the pair's pre-trained model
cue_seconds: 7
sequences_per_class: 3
get_ready_seconds: 5

# The paper's sentence maps right hand, left hand, kicking, no movement to left yaw, right yaw,
# forward, stationary, in that order; shipped exactly here, and editable.
classes:
  R: {imagery: "right hand (fingers or arm)", command: yaw_left,  symbol: right}
  L: {imagery: "left hand (fingers or arm)",  command: yaw_right, symbol: left}
  K: {imagery: "kicking (feet)",              command: forward,   symbol: down}
  N: {imagery: "no movement (relax)",         command: stand,     symbol: none}

phases:
  - kind: signal_check
    instructions: "Apply gel until every electrode stays within +/-50 uV."
  - kind: calibration          # paper: 3 datasets (70 % less than day 0)
    datasets: 3
    runs_per_dataset: 6
    rest_between_runs_s: 30
    rest_between_datasets_s: 180
  - kind: validation           # the 4th dataset of the day validates the fine-tuned model
    datasets: 1
    runs_per_dataset: 6
    rest_between_runs_s: 30
  - kind: training
    mode: finetune             # paper: CV block + final layer, 15 epochs
  - kind: robot
    sessions: 2
    runs_per_session: 6
    rest_between_runs_s: 30
    rest_between_sessions_s: 600
