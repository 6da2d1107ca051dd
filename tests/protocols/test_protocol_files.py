"""Protocol files (protocols/schema.py), day plans (protocols/schedule.py), `protocol check`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from collections import Counter

import pytest

from protocols import check, schedule
from protocols.commands import COMMANDS
from protocols.schedule import build_day, build_run, plan_to_dict, run_seed, summary_text
from protocols.schema import (
    ProtocolError,
    bundled_protocols,
    load_named,
    load_protocol,
    parse_protocol,
    resolve_protocol,
)
from tests import REPO

# A small valid protocol; the error tests below change one line of it and expect that line.
VALID = """\
schema: 1
name: tiny
day_kind: first
cue_seconds: 7
sequences_per_class: 1
get_ready_seconds: 2
classes:
  R: {imagery: right hand, command: yaw_left, symbol: right}
  L: {imagery: left hand, command: yaw_right, symbol: left}
  K: {imagery: kicking, command: forward, symbol: down}
  N: {imagery: no movement, command: stand, symbol: none}
phases:
  - {kind: signal_check}
  - {kind: calibration, datasets: 2, runs_per_dataset: 1}
  - {kind: training, mode: pretrain}
  - {kind: robot, sessions: 1, runs_per_session: 2}
"""
#: 1-based line of VALID by its key ("cue_seconds", "R") or, for phases, by its whole text
LINE = {
    **{t.split(":")[0].strip(): i + 1 for i, t in enumerate(VALID.splitlines()) if not t.lstrip().startswith("-")},
    **{t.strip(): i + 1 for i, t in enumerate(VALID.splitlines()) if t.lstrip().startswith("-")},
}


def with_line(n: int, new: str, text: str = VALID) -> str:
    """VALID with line n (1-based) replaced by new (which may hold several lines)."""
    lines = text.splitlines()
    lines[n - 1] = new
    return "\n".join(lines) + "\n"


def error_of(text: str, source: str = "demo.yaml") -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        parse_protocol(text, source)
    return info.value


def assert_error(text: str, line: int, field: str, *words: str) -> ProtocolError:
    e = error_of(text)
    assert (e.line, e.field) == (line, field), str(e)
    for w in words:
        assert w in e.problem, str(e)
    assert str(e) == f"demo.yaml:{line}: {field}: {e.problem}"
    return e


# ---- the shipped protocols ------------------------------------------------------------------
def test_bundled_files_are_found_and_valid():
    names = set(bundled_protocols())
    assert {"demo", "paper-day0", "paper-dayN", "paper-day0-group"} <= names
    for name in names:
        p = load_named(name)
        assert p.name == name and p.schema == 1 and len(p.sha256) == 64


@pytest.mark.parametrize("name", ["paper-day0", "paper-dayN"])
def test_paper_mapping_and_run_shape(name):
    p = load_named(name)
    # the paper's sentence: right hand, left hand, kicking, no movement -> left yaw, right yaw,
    # forward, stationary (SPEC.md)
    assert p.mapping == {"R": "yaw_left", "L": "yaw_right", "K": "forward", "N": "stand"}
    assert p.symbols == {"R": "right", "L": "left", "K": "down", "N": None}
    assert set(p.mapping.values()) <= set(COMMANDS)
    assert (p.cue_seconds, p.sequences_per_class, p.cues_per_run, p.run_seconds) == (7, 3, 18, 126)


def test_paper_day0_counts():
    p = load_named("paper-day0")
    assert p.day_kind == "first"
    assert [ph.kind for ph in p.phases] == [
        "signal_check",
        "practice",
        "calibration",
        "validation",
        "training",
        "robot",
    ]
    cal, val = p.phases_of("calibration")[0], p.phases_of("validation")[0]
    robot, train = p.phases_of("robot")[0], p.phases_of("training")[0]
    assert (cal.blocks, cal.runs_per_block, cal.rest_between_runs_s) == (10, 6, 30)
    assert (val.blocks, val.runs_per_block) == (1, 6)
    assert (robot.blocks, robot.runs_per_block) == (2, 6)
    assert train.mode == "pretrain" and not train.has_runs
    plan = build_day(p, 0)
    assert plan.counts() == {"practice": 2, "calibration": 60, "validation": 6, "robot": 12}
    assert p.runs_of("calibration") == 60 and p.runs_of("robot") == 12
    assert plan.n_cues == 80 * 18
    # practice: about 5 minutes (SPEC.md)
    practice = plan.runs_in_phase(1)
    secs = sum(p.get_ready_seconds + r.schedule.duration + r.rest_after_s for r in practice)
    assert 4 * 60 <= secs <= 6 * 60


def test_paper_dayN_counts():
    p = load_named("paper-dayN")
    assert p.day_kind == "later" and p.phases_of("training")[0].mode == "finetune"
    plan = build_day(p, 0)
    assert plan.counts() == {"calibration": 18, "validation": 6, "robot": 12}
    # "3 datasets ... (38 min of recording)": the 3 calibration datasets' cues
    assert p.runs_of("calibration") * p.run_seconds / 60 == pytest.approx(37.8)


def test_paper_day0_group_is_a_first_day_with_day_n_calibration_that_fine_tunes_a_group_model():
    p = load_named("paper-day0-group")
    (training,) = p.phases_of("training")
    assert p.day_kind == "first" and (training.mode, training.base_model) == ("finetune", "group")
    plan = build_day(p, 0)
    assert plan.counts() == {"practice": 2, "calibration": 18, "validation": 6, "robot": 12}
    day0 = load_named("paper-day0")
    # 3 calibration datasets instead of the paper's 10: 70 % less calibration on day 0
    assert p.runs_of("calibration") / day0.runs_of("calibration") == pytest.approx(0.3)


def test_demo_is_short_but_complete():
    p = load_named("demo")
    assert p.cue_seconds == 7 and p.cues_per_run == 6
    assert {ph.kind for ph in p.phases} == {
        "signal_check",
        "practice",
        "calibration",
        "validation",
        "training",
        "robot",
    }
    plan = build_day(p, 0)
    assert plan.counts() == {"practice": 1, "calibration": 2, "validation": 1, "robot": 2}
    print(f"demo total {plan.total_seconds / 60:.1f} min")
    assert plan.total_seconds < 8 * 60


def test_paper_day0_duration_is_plausible():
    plan = build_day(load_named("paper-day0"), 0)
    hours = plan.total_seconds / 3600
    print(
        f"paper-day0: recording {plan.recording_seconds / 3600:.2f} h, total {hours:.2f} h "
        f"({plan.total_seconds / 60:.1f} min)"
    )
    # Lower bound from the paper's own numbers alone: 80 runs x 126 s = 2.8 h of cues plus the
    # 30 s rests between consecutive runs of a block (1 + 50 + 5 + 10 = 66 rests, 0.55 h) = 3.35 h,
    # before any of the "longer" rests between datasets/sessions or the get-ready screens.
    assert plan.recording_seconds == 80 * 126
    assert hours >= 3.35
    # Upper bound: those plus 9 dataset rests and 1 session rest of at most 10 min each and a
    # get-ready screen of at most 10 s per run = 3.35 + 1.67 + 0.22 h; ours (3 min between
    # datasets, 10 min between the robot sessions, 5 s get-ready) gives about 4.1 h.
    assert hours <= 5.25
    assert plan.total_seconds == pytest.approx(80 * 131 + 66 * 30 + 9 * 180 + 600)


# ---- runs -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-day0", "demo"])
def test_run_structure(name):
    p = load_named(name)
    spc = p.sequences_per_class
    run = build_run(p, 12345)
    assert len(run.cues) == 6 * spc
    assert Counter(run.sequences) == {"NR": spc, "NL": spc, "NK": spc}
    assert Counter(run.classes) == {"N": 3 * spc, "R": spc, "L": spc, "K": spc}
    assert run.classes[0::2] == ("N",) * (3 * spc)  # every sequence starts with N
    for i, c in enumerate(run.cues):
        assert (c.index, c.onset, c.duration) == (i, i * p.cue_seconds, p.cue_seconds)
    assert run.duration == p.run_seconds == len(run.cues) * p.cue_seconds
    assert run.cue_at(0.0).cls == "N" and run.cue_at(run.duration) is None
    assert run.cue_at(p.cue_seconds + 0.5) == run.cues[1]


def test_seeds_reproduce_and_differ():
    p = load_named("paper-day0")
    assert build_run(p, 7) == build_run(p, 7)
    orders = {build_run(p, s).sequences for s in range(40)}
    assert len(orders) > 30  # 1680 possible orders: different seeds give different runs
    assert build_day(p, 3) == build_day(p, 3)
    assert plan_to_dict(build_day(p, 3)) == plan_to_dict(build_day(p, 3))
    assert build_day(p, 3).runs[10].schedule != build_day(p, 4).runs[10].schedule
    # every run of a day has its own seed
    seeds = [r.seed for r in build_day(p, 0).runs]
    assert len(set(seeds)) == len(seeds)
    assert run_seed(1, 2, 3, 4) == run_seed(1, 2, 3, 4) != run_seed(1, 2, 3, 4, attempt=1)
    with pytest.raises(ValueError):
        run_seed(-1, 0, 0, 0)


def test_same_order_in_a_fresh_interpreter():
    code = (
        "from protocols.schema import load_named; from protocols.schedule import build_day;"
        "print(''.join(''.join(r.schedule.sequences) for r in build_day(load_named('paper-dayN'), 99).runs))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    here = "".join("".join(r.schedule.sequences) for r in build_day(load_named("paper-dayN"), 99).runs)
    assert out.stdout.strip() == here


def test_shuffle_is_unbiased_enough():
    # each of 3 positions of a 3-item shuffle takes each item about 1/3 of the time
    firsts = Counter(schedule.shuffled("abc", s)[0] for s in range(3000))
    assert all(900 < n < 1100 for n in firsts.values()), firsts


def test_redo_gets_new_reproducible_order():
    plan = build_day(load_named("paper-day0"), 5)
    r = plan.find(2, 3, 4)
    assert (r.phase_kind, r.block, r.run, r.ordinal) == ("calibration", 3, 4, 22)
    a1, a1b, a2 = plan.redo(2, 3, 4, 1), plan.redo(2, 3, 4, 1), plan.redo(2, 3, 4, 2)
    assert a1 == a1b and a1.attempt == 1 and a1.seed != r.seed and a2.seed != a1.seed
    assert (a1.block, a1.run, a1.rest_after_s) == (r.block, r.run, r.rest_after_s)
    assert "attempt 2" in a1.label
    assert plan.find(2, 10, 0) is None


def test_rests_and_ordinals():
    plan = build_day(load_named("paper-day0"), 0)
    cal = plan.runs_in_phase(2)
    assert [r.ordinal for r in cal] == list(range(60))
    assert [r.rest_after_s for r in cal[:6]] == [30] * 5 + [180]
    assert cal[-1].rest_after_s == 0
    robot = plan.runs_in_phase(5)
    assert [r.rest_after_s for r in robot] == [30] * 5 + [600] + [30] * 5 + [0]
    assert [(r.block, r.run) for r in robot][5:7] == [(0, 5), (1, 0)]
    assert plan.runs_in_phase(1)[-1].rest_after_s == 0  # no rest counted between phases


def test_plan_to_dict_and_summary():
    plan = build_day(load_named("paper-day0"), 11)
    d = json.loads(json.dumps(plan_to_dict(plan)))
    assert d["protocol"]["name"] == "paper-day0" and d["seed"] == 11
    assert d["protocol"]["sha256"] == plan.protocol.sha256
    assert [ph["kind"] for ph in d["phases"]][4:] == ["training", "robot"]
    assert d["phases"][4]["mode"] == "pretrain" and d["phases"][2]["blocks"] == 10
    assert len(d["runs"]) == 80 and d["totals"]["cues"] == 1440
    for run, planned in zip(d["runs"], plan.runs):
        assert [(c["class"], c["onset"], c["duration"]) for c in run["cues"]] == [
            (c.cls, c.onset, c.duration) for c in planned.schedule.cues
        ]
        assert run["rest_after_s"] == planned.rest_after_s and run["get_ready_s"] == 5
    assert d["runs"][1]["start_s"] == 5 + 126 + 30
    text = summary_text(plan)
    for words in ("10 datasets x 6 runs = 60 runs", "80 runs", "1440 cues", "244.7 min", "pretrain"):
        assert words in text, text


# ---- validation: one test per kind of problem ------------------------------------------------
def test_valid_template_parses():
    p = parse_protocol(VALID)
    assert p.source == "<string>" and p.text == VALID
    assert [ph.n_runs for ph in p.phases] == [0, 2, 0, 2]


def test_bad_yaml_syntax_has_a_line():
    e = error_of(with_line(LINE["name"], "name: [tiny"))
    assert e.line is not None and e.line >= LINE["name"] and "invalid YAML" in e.problem
    e = error_of("schema: 1\n\tname: x\n")
    assert e.line == 2


def test_top_level_must_be_a_mapping():
    e = error_of("- a\n- b\n")
    assert e.line == 1 and "must be a mapping" in e.problem and str(e).startswith("demo.yaml:1: ")
    assert "empty" in error_of("").problem
    assert "mapping" in error_of("just text\n").problem


def test_schema_version():
    assert_error(with_line(1, "schema: 2"), 1, "schema", "unsupported schema version 2", "schema 1")
    assert_error(with_line(1, "schema: one"), 1, "schema", "integer")
    assert_error(with_line(1, "# no schema"), 2, "schema", "missing")


def test_unknown_key_suggests_nearest():
    e = assert_error(
        with_line(LINE["cue_seconds"], "cue_second: 7"),
        LINE["cue_seconds"],
        "cue_second",
        "unknown key",
        "'cue_seconds'",
    )
    assert "did you mean" in e.problem
    line = LINE["- {kind: calibration, datasets: 2, runs_per_dataset: 1}"]
    assert_error(
        with_line(line, "  - {kind: calibration, datasets: 2, runs_per_datset: 1}"),
        line,
        "phases[1].runs_per_datset",
        "did you mean 'runs_per_dataset'",
    )
    # a key of another phase kind
    assert_error(
        with_line(line, "  - {kind: calibration, datasets: 2, runs_per_dataset: 1, sessions: 2}"),
        line,
        "phases[1].sessions",
        "not a key of a calibration phase",
        "robot",
    )


def test_missing_required_keys():
    assert_error(with_line(LINE["name"], "# none"), 1, "name", "missing required key")
    line = LINE["- {kind: calibration, datasets: 2, runs_per_dataset: 1}"]
    assert_error(with_line(line, "  - {kind: calibration, runs_per_dataset: 1}"), line, "phases[1].datasets", "missing")
    assert_error(with_line(line, "  - {datasets: 2, runs_per_dataset: 1}"), line, "phases[1].kind", "missing")
    assert_error(
        with_line(LINE["R"], "  R: {imagery: right hand, symbol: right}"), LINE["R"], "classes.R.command", "missing"
    )


def test_wrong_types():
    line = LINE["sequences_per_class"]
    assert_error(
        with_line(line, "sequences_per_class: true"), line, "sequences_per_class", "integer from 1 to 20", "boolean"
    )  # a bool is not an int
    assert_error(with_line(line, "sequences_per_class: 2.5"), line, "sequences_per_class", "integer")
    assert_error(with_line(line, "sequences_per_class: three"), line, "sequences_per_class", "'three'")
    assert_error(with_line(LINE["cue_seconds"], "cue_seconds: '7'"), LINE["cue_seconds"], "cue_seconds", "number")
    assert_error(with_line(LINE["name"], "name: [a, b]"), LINE["name"], "name", "a list")
    head, tail = VALID.split("classes:\n")
    no_classes = head + "classes: 4\n" + tail[tail.index("phases:") :]
    assert_error(no_classes, LINE["classes"], "classes", "mapping", "got 4")
    assert_error(VALID.split("phases:")[0] + "phases: {kind: robot}\n", LINE["phases"], "phases", "list")
    line = LINE["- {kind: signal_check}"]
    assert_error(with_line(line, "  - signal_check"), line, "phases[0]", "mapping")


def test_negative_and_zero_durations_and_counts():
    # the example of the brief: runs_per_dataset: -3
    line = LINE["- {kind: calibration, datasets: 2, runs_per_dataset: 1}"]
    e = assert_error(
        with_line(line, "  - {kind: calibration, datasets: 2, runs_per_dataset: -3}"),
        line,
        "phases[1].runs_per_dataset",
    )
    assert str(e) == f"demo.yaml:{line}: phases[1].runs_per_dataset: must be an integer from 1 to 50, got -3"
    assert_error(
        with_line(line, "  - {kind: calibration, datasets: 0, runs_per_dataset: 1}"),
        line,
        "phases[1].datasets",
        "from 1 to 50, got 0",
    )
    assert_error(
        with_line(LINE["cue_seconds"], "cue_seconds: 0"), LINE["cue_seconds"], "cue_seconds", "from 0.5 to 30", "got 0"
    )
    assert_error(
        with_line(LINE["cue_seconds"], "cue_seconds: -7"),
        LINE["cue_seconds"],
        "cue_seconds",
        "from 0.5 to 30",
        "got -7",
    )
    assert_error(with_line(LINE["cue_seconds"], "cue_seconds: .inf"), LINE["cue_seconds"], "cue_seconds")
    assert_error(
        with_line(LINE["get_ready_seconds"], "get_ready_seconds: -1"),
        LINE["get_ready_seconds"],
        "get_ready_seconds",
        "from 0 to 600",
        "got -1",
    )
    parse_protocol(with_line(LINE["get_ready_seconds"], "get_ready_seconds: 0"))  # zero is fine here
    line = LINE["- {kind: robot, sessions: 1, runs_per_session: 2}"]
    assert_error(
        with_line(line, "  - {kind: robot, sessions: 1, runs_per_session: 2, rest_between_runs_s: -30}"),
        line,
        "phases[3].rest_between_runs_s",
        "seconds from 0 to 3600",
        "got -30",
    )


def test_classes():
    e = error_of(with_line(LINE["K"], "  Q: {imagery: kicking, command: forward, symbol: down}"))
    # both problems are reported, in file order: K is missing (line of `classes:`), Q is unknown
    assert [(x.line, x.field) for x in e.errors] == [(LINE["classes"], "classes.K"), (LINE["K"], "classes.Q")]
    assert "unknown class 'Q'; the classes are R, L, K, N" in str(e.errors[1])
    e = error_of(with_line(LINE["K"], "  # K is gone"))
    assert (e.line, e.field) == (LINE["classes"], "classes.K") and "missing class K" in e.problem
    assert_error(
        with_line(LINE["K"], "  K: {imagery: kicking, command: fly, symbol: down}"),
        LINE["K"],
        "classes.K.command",
        "unknown command 'fly'",
        "yaw_left",
    )
    assert_error(
        with_line(LINE["K"], "  K: {imagery: kicking, command: forwrd, symbol: down}"),
        LINE["K"],
        "classes.K.command",
        "did you mean 'forward'",
    )
    assert_error(
        with_line(LINE["K"], "  K: {imagery: kicking, command: forward, symbol: feet}"),
        LINE["K"],
        "classes.K.symbol",
        "unknown symbol 'feet'",
    )
    # two cues with the same symbol cannot be told apart
    assert_error(
        with_line(LINE["K"], "  K: {imagery: kicking, command: forward, symbol: left}"),
        LINE["K"],
        "classes.K.symbol",
        "already the cue of class L",
    )
    # the mapping is editable: any command for any class
    p = parse_protocol(with_line(LINE["K"], "  K: {imagery: kicking, command: stand, symbol: up}"))
    assert p.mapping["K"] == "stand" and p.symbols["K"] == "up"


def test_enums():
    assert_error(
        with_line(LINE["day_kind"], "day_kind: second"),
        LINE["day_kind"],
        "day_kind",
        "unknown day kind",
        "first, later",
    )
    line = LINE["- {kind: signal_check}"]
    assert_error(with_line(line, "  - {kind: signalcheck}"), line, "phases[0].kind", "did you mean 'signal_check'")
    line = LINE["- {kind: training, mode: pretrain}"]
    assert_error(
        with_line(line, "  - {kind: training, mode: retrain}"), line, "phases[2].mode", "unknown training mode"
    )


def test_run_seconds():
    text = with_line(LINE["get_ready_seconds"], "get_ready_seconds: 2\nrun_seconds: 50")
    assert parse_protocol(text).run_seconds == 50
    assert build_run(parse_protocol(text), 0).duration == 50  # cues 0..42 s, then idle to 50 s
    assert_error(
        with_line(LINE["get_ready_seconds"], "get_ready_seconds: 2\nrun_seconds: 40"),
        LINE["get_ready_seconds"] + 1,
        "run_seconds",
        "run shorter than its cues",
        "42",
    )
    assert_error(
        with_line(LINE["get_ready_seconds"], "get_ready_seconds: 2\nrun_seconds: 5"),
        LINE["cue_seconds"],
        "cue_seconds",
        "cue longer than its run",
    )


def test_phase_sense():
    train = LINE["- {kind: training, mode: pretrain}"]
    assert_error(with_line(train, "  - {kind: training, mode: finetune}"), train, "phases[2].mode", "first day")
    later = with_line(LINE["day_kind"], "day_kind: later")
    assert_error(later, train, "phases[2].mode", "later day")
    parse_protocol(with_line(train, "  - {kind: training, mode: finetune}", later))
    # a first day may fine-tune a group model (chosen with --base-model) or the shipped demo one
    for base in ("group", "demo"):
        p = parse_protocol(with_line(train, f"  - {{kind: training, mode: finetune, base_model: {base}}}"))
        assert next(ph for ph in p.phases if ph.kind == "training").base_model == base
    assert_error(
        with_line(train, "  - {kind: training, mode: pretrain, base_model: group}"),
        train,
        "phases[2].base_model",
        "a pre-training starts from scratch",
    )
    assert_error(
        with_line(train, "  - {kind: training, mode: finetune, base_model: grup}"),
        train,
        "phases[2].base_model",
        "did you mean 'group'",
    )
    robot = LINE["- {kind: robot, sessions: 1, runs_per_session: 2}"]
    swapped = with_line(train, "  - {kind: robot, sessions: 1, runs_per_session: 2}")
    swapped = with_line(robot, "  - {kind: training, mode: pretrain}", swapped)
    assert_error(swapped, train, "phases[2]", "robot phase before any training phase")
    cal = LINE["- {kind: calibration, datasets: 2, runs_per_dataset: 1}"]
    assert_error(with_line(cal, "  - {kind: practice, runs: 1}"), train, "phases[2]", "before any calibration phase")
    only = VALID.split("phases:")[0] + "phases:\n  - {kind: signal_check}\n  - {kind: signal_check}\n"
    assert_error(only, LINE["phases"] + 1, "phases", "no phase records runs")
    # duplicate signal checks are fine
    p = parse_protocol(
        with_line(cal, "  - {kind: signal_check}\n  - {kind: calibration, datasets: 2, runs_per_dataset: 1}")
    )
    assert [ph.kind for ph in p.phases].count("signal_check") == 2


def test_duplicate_keys_and_several_errors():
    assert_error(with_line(LINE["name"], "name: tiny\nname: tinier"), LINE["name"] + 1, "name", "duplicate")
    text = with_line(LINE["cue_seconds"], "cue_seconds: -1")
    text = with_line(LINE["K"], "  K: {imagery: kicking, command: fly, symbol: down}", text)
    e = error_of(text)
    assert [(x.line, x.field) for x in e.errors] == [
        (LINE["cue_seconds"], "cue_seconds"),
        (LINE["K"], "classes.K.command"),
    ]


def test_load_protocol_reports_the_path(tmp_path):
    f = tmp_path / "demo.yaml"
    f.write_text(with_line(LINE["cue_seconds"], "cue_seconds: -1"))
    e = pytest.raises(ProtocolError, load_protocol, f).value
    assert str(e).startswith(f"{f}:{LINE['cue_seconds']}: cue_seconds: ")
    assert "no such file" in str(pytest.raises(ProtocolError, load_protocol, tmp_path / "nope.yaml").value)
    f.write_bytes(b"schema: 1\nname: \xff\n")
    assert pytest.raises(ProtocolError, load_protocol, f).value.line == 2


def test_protocol_objects_are_frozen():
    p = load_named("demo")
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.name = "x"
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.phases[0].blocks = 3


# ---- the CLI --------------------------------------------------------------------------------
def run_check(argv, capsys):
    parser = argparse.ArgumentParser()
    check.add_arguments(parser)
    rc = check.run(parser.parse_args(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_resolve_protocol(tmp_path):
    assert resolve_protocol("demo") == bundled_protocols()["demo"]
    assert resolve_protocol("paper-day0.yaml").name == "paper-day0.yaml"
    f = tmp_path / "mine.yaml"
    f.write_text(VALID)
    assert resolve_protocol(str(f)) == f
    with pytest.raises(FileNotFoundError, match="paper-dayN"):
        resolve_protocol("no-such-protocol")


def test_cli_summary_exit_0(capsys):
    rc, out, err = run_check(["paper-day0"], capsys)
    assert rc == 0 and err == ""
    for words in ("valid", "calibration", "10 datasets", "80 runs", "1440 cues", "min"):
        assert words in out


def test_cli_json_has_every_cue(capsys):
    rc, out, err = run_check(["demo", "--json", "--seed", "4"], capsys)
    assert rc == 0 and err == ""
    d = json.loads(out)
    assert d["seed"] == 4 and d["protocol"]["name"] == "demo"
    plan = build_day(load_named("demo"), 4)
    assert [[c["class"] for c in r["cues"]] for r in d["runs"]] == [list(r.schedule.classes) for r in plan.runs]
    assert sum(len(r["cues"]) for r in d["runs"]) == d["totals"]["cues"] == 36


def test_cli_invalid_and_missing_exit_2(capsys, tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text(with_line(LINE["day_kind"], "day_kind: someday"))
    rc, out, err = run_check([str(f)], capsys)
    assert rc == 2 and out == ""
    assert err.startswith(f"{f}:{LINE['day_kind']}: day_kind: unknown day kind")
    rc, out, err = run_check([str(tmp_path / "nope.yaml")], capsys)
    assert rc == 2 and "no such file" in err and out == ""


def test_cli_as_a_module():
    res = subprocess.run([sys.executable, "-m", "protocols.check", "demo"], cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 0 and "demo" in res.stdout
    res = subprocess.run([sys.executable, "-m", "protocols.check", "nope"], cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 2 and "no such file" in res.stderr


def test_unsafe_or_custom_tags_are_errors_not_crashes():
    assert_error(with_line(LINE["name"], "name: !!python/name:os.system"), LINE["name"], "name", "not readable safely")
    assert_error(
        with_line(LINE["cue_seconds"], "cue_seconds: !!float abc"), LINE["cue_seconds"], "cue_seconds", "number"
    )


# ---- bounds: every count and duration has a range, checked before anything is built ---------
PRACTICE = VALID.replace("  - {kind: signal_check}\n", "  - {kind: signal_check}\n  - {kind: practice, runs: 1}\n")
#: key -> (text with KEY_VALUE where the value goes, the field path it is reported under)
WHERE = {
    "cue_seconds": (VALID.replace("cue_seconds: 7", "cue_seconds: V"), "cue_seconds"),
    "sequences_per_class": (VALID.replace("sequences_per_class: 1", "sequences_per_class: V"), "sequences_per_class"),
    "get_ready_seconds": (VALID.replace("get_ready_seconds: 2", "get_ready_seconds: V"), "get_ready_seconds"),
    "run_seconds": (
        VALID.replace("cue_seconds: 7", "cue_seconds: 0.5").replace(  # 6 cues of 0.5 s: a 3 s run fits
            "get_ready_seconds: 2", "get_ready_seconds: 2\nrun_seconds: V"
        ),
        "run_seconds",
    ),
    "runs": (PRACTICE.replace("runs: 1}", "runs: V}"), "phases[1].runs"),
    "datasets": (VALID.replace("datasets: 2", "datasets: V"), "phases[1].datasets"),
    "runs_per_dataset": (VALID.replace("runs_per_dataset: 1", "runs_per_dataset: V"), "phases[1].runs_per_dataset"),
    "sessions": (VALID.replace("sessions: 1", "sessions: V"), "phases[3].sessions"),
    "runs_per_session": (VALID.replace("runs_per_session: 2", "runs_per_session: V"), "phases[3].runs_per_session"),
    "rest_between_runs_s": (
        VALID.replace("runs_per_session: 2", "runs_per_session: 2, rest_between_runs_s: V"),
        "phases[3].rest_between_runs_s",
    ),
    "rest_between_datasets_s": (
        VALID.replace("runs_per_dataset: 1", "runs_per_dataset: 1, rest_between_datasets_s: V"),
        "phases[1].rest_between_datasets_s",
    ),
    "rest_between_sessions_s": (
        VALID.replace("runs_per_session: 2", "runs_per_session: 2, rest_between_sessions_s: V"),
        "phases[3].rest_between_sessions_s",
    ),
    "epochs": (VALID.replace("mode: pretrain", "mode: pretrain, epochs: V"), "phases[2].epochs"),
}


def test_every_bound_is_checked_at_both_ends_and_documented():
    from protocols.schema import LIMITS

    assert set(WHERE) == set(LIMITS)
    readme = (REPO / "protocols" / "README.md").read_text().split("## Bounds")[1].split("\n## ")[0]
    for key, (lo, hi) in LIMITS.items():
        text, field = WHERE[key]
        for ok in (lo, hi):
            parse_protocol(text.replace(": V", f": {ok:g}" if isinstance(ok, float) else f": {ok}"))
        integer = isinstance(lo, int)
        step = 1 if integer else 0.001 * max(hi, 1)
        for bad in (lo - step, hi + step):
            shown = f"{bad}" if integer else f"{bad:g}"
            e = error_of(text.replace(": V", f": {shown}"))
            assert e.field == field, str(e)
            assert f"from {lo:g} to {hi:g}" in e.problem and f"got {shown}" in e.problem, str(e)
        # the README's table of bounds names the key and its range
        row = next((r for r in readme.splitlines() if r.startswith(f"| `{key}` |")), None)
        assert row is not None and f"{lo:g}" in row and f"{hi:g}" in row, (key, row)


def test_a_million_practice_runs_is_refused_at_once():
    import time

    t0 = time.monotonic()
    e = error_of(PRACTICE.replace("runs: 1}", "runs: 1000000}"))
    assert time.monotonic() - t0 < 5.0  # before: > 60 s and 900 MB building the schedule
    assert (e.field, e.problem) == ("phases[1].runs", "must be an integer from 1 to 50, got 1000000")


@pytest.mark.parametrize(
    "value,shown", [("1.0e-300", "1e-300"), (".nan", "nan"), (".inf", "inf"), ("-.inf", "-inf"), ("1.0e+400", "inf")]
)
def test_tiny_and_non_finite_durations_are_refused(value, shown):
    line = LINE["cue_seconds"]
    assert_error(with_line(line, f"cue_seconds: {value}"), line, "cue_seconds", "from 0.5 to 30", f"got {shown}")
    if value == "1.0e-300":
        return  # a rest of 1e-300 s is a rest of 0 s
    line = LINE["- {kind: robot, sessions: 1, runs_per_session: 2}"]
    assert_error(
        with_line(line, f"  - {{kind: robot, sessions: 1, runs_per_session: 2, rest_between_sessions_s: {value}}}"),
        line,
        "phases[3].rest_between_sessions_s",
        f"got {shown}",
    )


def test_a_huge_integer_is_refused_not_a_crash():
    e = error_of(VALID.replace("cue_seconds: 7", "cue_seconds: " + "9" * 4000))  # int -> float overflows
    assert e.field == "cue_seconds" and "4000 characters" in e.problem and len(str(e)) < 300
    e = error_of(VALID.replace("datasets: 2", "datasets: " + "9" * 5000))  # more digits than int() takes
    assert e.field == "phases[1].datasets" and len(str(e)) < 300


def test_whole_day_totals_are_bounded():
    e = error_of(VALID.replace("datasets: 2, runs_per_dataset: 1", "datasets: 50, runs_per_dataset: 50"))
    assert e.field == "phases" and "2502 runs in the day; at most 500" in e.problem
    # every count within its range, but 30 s x 120 cues = 1 h runs, 14 of them
    text = (
        VALID.replace("cue_seconds: 7", "cue_seconds: 30")
        .replace("sequences_per_class: 1", "sequences_per_class: 20")
        .replace("datasets: 2, runs_per_dataset: 1", "datasets: 3, runs_per_dataset: 4")
    )
    e = error_of(text)
    assert e.field == "phases" and "14.0 h of runs in the day (14 runs x 3600 s); at most 12 h" in e.problem
    text = VALID.replace(
        "datasets: 2, runs_per_dataset: 1", "datasets: 50, runs_per_dataset: 1, rest_between_datasets_s: 3600"
    )
    e = error_of(text)
    assert e.field == "phases" and "h in the day (runs, get-ready screens and rests); at most 24 h" in e.problem
    many = VALID.replace("  - {kind: signal_check}\n", "  - {kind: signal_check}\n" * 50)
    e = error_of(many)
    assert e.field == "phases" and "53 phases; at most 50" in e.problem


def test_names_are_one_line_and_not_endless():
    line = LINE["name"]
    assert_error(with_line(line, "name: " + "n" * 201), line, "name", "at most 200 characters", "201 characters")
    parse_protocol(with_line(line, "name: " + "n" * 200))


@pytest.mark.parametrize(
    "extra",
    [
        "deep: " + "[" * 20000 + "]" * 20000,  # flow lists
        "deep: " + "{a: " * 5000 + "1" + "}" * 5000,  # flow mappings
        "\n".join(" " * i + f"k{i}:" for i in range(200)) + " 1",  # block mappings
    ],
)
def test_deeply_nested_yaml_is_a_protocol_error_not_a_recursion_error(extra):
    e = error_of(VALID + extra + "\n")
    assert "nested more than 20 levels deep" in e.problem and e.line > len(VALID.splitlines())


def test_alias_bomb_is_refused_before_it_expands():
    bomb = ['lol: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    bomb += [f"l{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]  # 9**10 values
    e = error_of("\n".join(bomb) + "\n" + VALID)
    assert "more than 10000 values once its aliases are expanded" in e.problem and e.line <= 10
    # an alias that repeats a phase is fine
    ok = VALID.replace("  - {kind: calibration", "  - &cal {kind: calibration").replace(
        "  - {kind: training", "  - *cal\n  - {kind: training"
    )
    assert parse_protocol(ok).runs_of("calibration") == 4


def test_a_huge_file_is_refused_unread(tmp_path, capsys):
    big = tmp_path / "big.yaml"
    big.write_text(VALID + "description: '" + "x" * 5_000_000 + "'\n")
    with pytest.raises(ProtocolError) as info:
        load_protocol(big)
    assert (
        str(info.value) == f"{big}: too large for a protocol file (more than 64 KiB; the bundled ones are under 3 KB)"
    )
    with pytest.raises(ProtocolError, match="too large"):
        parse_protocol(big.read_text())
    rc, out, err = run_check([str(big)], capsys)
    assert rc == 2 and "too large" in err and "Traceback" not in err
