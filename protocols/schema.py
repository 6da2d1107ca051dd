"""Study-day protocol files: the YAML schema, its loader and validator.

A protocol file describes one study day (day 0 or a later day): the cue length, how many
sequences make a run, which imagery class drives which robot command and which symbol cues it,
and the ordered phases of the day (signal check, practice, calibration datasets, validation,
training, robot runs). ``protocols/README.md`` documents every field.

Every problem is reported as a :class:`ProtocolError` that names the file, the 1-based line of
the offending YAML node and the dotted field path (``phases[2].datasets``,
``classes.R.command``)::

    demo.yaml:14: phases[2].runs_per_dataset: must be an integer from 1 to 50, got -3

Every count and duration has a range (:data:`LIMITS`, plus the whole-day totals
:data:`MAX_PHASES`, :data:`MAX_DAY_RUNS`, :data:`MAX_DAY_RUN_SECONDS`,
:data:`MAX_DAY_SECONDS`; ``protocols/README.md`` says why each), checked here before any
schedule is built, so an absurd file is refused in milliseconds. The YAML itself is checked
before it is composed: at most :data:`MAX_PROTOCOL_BYTES`, :data:`MAX_DEPTH` levels of
nesting and :data:`MAX_NODES` values with every alias expanded (a "billion laughs" file), so
no file can exhaust the recursion limit, the memory or the CPU.

Only stdlib, PyYAML and numpy: no Qt, no LSL.
"""

from __future__ import annotations

import difflib
import hashlib
import math
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Any

import yaml

from .commands import COMMANDS
from .markers import CLASSES

SCHEMA_VERSION = 1

DAY_KINDS = ("first", "later")
SYMBOLS = ("right", "left", "up", "down", "none")
PHASE_KINDS = ("signal_check", "practice", "calibration", "validation", "training", "robot")
TRAINING_MODES = ("pretrain", "finetune")
#: the decoder a training phase trains (app/training/decoders.py): the network, the Riemannian
#: pipeline, their probability ensemble, or the one of them the participant's own calibration
#: folds choose
DECODERS = ("atcnet", "riemann", "ensemble", "auto")
#: where a fine-tuning starts: the participant's own pre-trained model (the paper's), a group model
#: named when the day starts (``--base-model ID``), or the shipped demo group model
BASE_MODELS = ("participant", "group", "demo")
#: Phase kinds that record runs (the others are researcher steps without cues).
RUN_KINDS = ("practice", "calibration", "validation", "robot")
#: What a run of each kind sends to the robot (protocols.commands): the cued class during
#: practice/collection/validation (the robot moves as cued, as in the paper), the decoded one in
#: robot runs, a standing robot otherwise.
COMMAND_SOURCE = {
    "practice": "cue",
    "calibration": "cue",
    "validation": "cue",
    "robot": "decoder",
    "signal_check": "idle",
    "training": "idle",
}
#: The two-letter sequences of a run: N followed by one of R, L, K.
SEQUENCES = ("NR", "NL", "NK")

DEFAULT_CUE_SECONDS = 7.0
DEFAULT_SEQUENCES_PER_CLASS = 3
DEFAULT_GET_READY_SECONDS = 5.0
DEFAULT_REST_BETWEEN_RUNS_S = 30.0
DEFAULT_REST_BETWEEN_DATASETS_S = 180.0
DEFAULT_REST_BETWEEN_SESSIONS_S = 600.0

BUNDLED_DIR = Path(__file__).resolve().parent

#: the range (lowest, highest; both allowed) of every count and duration of a protocol, by key;
#: protocols/README.md gives the reason for each. The paper: 7 s cues, 3 sequences per class
#: (126 s runs), 6 runs per dataset, 10 datasets on day 0, 2 robot sessions of 6 runs.
LIMITS: dict[str, tuple[float, float]] = {
    "cue_seconds": (0.5, 30.0),
    "sequences_per_class": (1, 20),
    "get_ready_seconds": (0.0, 600.0),
    "run_seconds": (3.0, 3600.0),  # >= the run's cues (6 x 0.5 s at the least)
    "runs": (1, 50),  # practice
    "datasets": (1, 50),
    "runs_per_dataset": (1, 50),
    "sessions": (1, 50),
    "runs_per_session": (1, 50),
    "rest_between_runs_s": (0.0, 3600.0),
    "rest_between_datasets_s": (0.0, 3600.0),
    "rest_between_sessions_s": (0.0, 3600.0),
    "epochs": (0, 10_000),  # 0 = the paper's (500 / 15)
}
MAX_PHASES = 50  #: phases in a day (the paper's day 0 has 6)
MAX_DAY_RUNS = 500  #: runs in a day (the paper's day 0 has 80)
MAX_DAY_RUN_SECONDS = 12 * 3600.0  #: seconds of runs (cues) in a day (the paper's day 0: 2.8 h)
MAX_DAY_SECONDS = 24 * 3600.0  #: get-ready screens + runs + rests in a day (paper day 0: 4.1 h)
MAX_NAME_CHARS = 200  #: a protocol's name and a class's imagery text
MAX_PROTOCOL_BYTES = 64 * 1024  #: the file (the bundled ones are under 3 KB)
MAX_DEPTH = 20  #: nesting of YAML mappings/lists (a protocol needs 4)
MAX_NODES = 10_000  #: YAML values, every alias expanded (paper-day0 has ~120)


class ProtocolError(ValueError):
    """A protocol file that cannot be used. ``str()`` is ``FILE:LINE: FIELD: problem``.

    ``errors`` lists every problem found (this one first); the validator reports all field
    problems of a file at once, then (once those are fixed) the cross-field ones."""

    def __init__(self, problem: str, file: str = "<string>", line: int | None = None, field: str = ""):
        self.problem = problem
        self.file = file
        self.line = line
        self.field = field
        self.errors: list[ProtocolError] = [self]
        super().__init__(self._text())

    def _text(self) -> str:
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{where}: {self.field}: {self.problem}" if self.field else f"{where}: {self.problem}"

    def __str__(self) -> str:
        return self._text()


# ---- the parsed protocol --------------------------------------------------------------------
@dataclass(frozen=True)
class ClassSpec:
    name: str  # R, L, K or N
    imagery: str  # what the participant imagines, shown to the researcher
    command: str  # a protocols.commands.COMMANDS value
    symbol: str  # right | left | up | down | none (plain crosshair)


@dataclass(frozen=True)
class Phase:
    """One step of the day, one shape for every kind.

    practice: blocks=1, runs_per_block=runs; calibration/validation: blocks=datasets;
    robot: blocks=sessions; signal_check/training: blocks=0, runs_per_block=0.
    ``mode`` is "pretrain"/"finetune" for training phases, else None; ``epochs`` (training
    phases, optional) overrides the paper's epoch count."""

    index: int
    kind: str
    blocks: int
    runs_per_block: int
    rest_between_runs_s: float
    rest_between_blocks_s: float
    mode: str | None
    instructions: str
    epochs: int = 0  #: training phases: epochs to train; 0 = the paper's (pre-train 500, fine-tune 15)
    decoder: str = "atcnet"  #: training phases: which decoder (:data:`DECODERS`)
    base_model: str = "participant"  #: fine-tuning phases: what they start from (BASE_MODELS)

    @property
    def n_runs(self) -> int:
        return self.blocks * self.runs_per_block

    @property
    def has_runs(self) -> bool:
        return self.n_runs > 0

    @property
    def block_label(self) -> str:
        """What a block is called: "dataset", "session", "block" (practice) or ""."""
        return {"calibration": "dataset", "validation": "dataset", "robot": "session", "practice": "block"}.get(
            self.kind, ""
        )

    @property
    def command_source(self) -> str:
        """``cue``, ``decoder`` or ``idle``: what drives the robot during this phase."""
        return COMMAND_SOURCE[self.kind]


@dataclass(frozen=True)
class Protocol:
    schema: int
    name: str
    description: str
    day_kind: str  # "first" (day 0) | "later" (day N)
    cue_seconds: float
    sequences_per_class: int
    get_ready_seconds: float
    classes: dict[str, ClassSpec]  # in the order R, L, K, N
    phases: tuple[Phase, ...]
    source: str  # the file it came from, or "<string>"
    text: str  # the YAML text as read
    sha256: str  # hex sha256 of text (UTF-8): identifies the protocol in records
    explicit_run_seconds: float | None = dc_field(default=None)  # the optional top-level run_seconds

    @property
    def mapping(self) -> dict[str, str]:
        """class -> robot command value."""
        return {k: c.command for k, c in self.classes.items()}

    @property
    def symbols(self) -> dict[str, str | None]:
        """class -> cue symbol, None for a plain crosshair ("none")."""
        return {k: (None if c.symbol == "none" else c.symbol) for k, c in self.classes.items()}

    @property
    def cues_per_run(self) -> int:
        return 2 * len(SEQUENCES) * self.sequences_per_class

    @property
    def cue_time_per_run(self) -> float:
        return self.cues_per_run * self.cue_seconds

    @property
    def run_seconds(self) -> float:
        """The file's ``run_seconds`` if given, else cues_per_run * cue_seconds."""
        return self.cue_time_per_run if self.explicit_run_seconds is None else self.explicit_run_seconds

    def phases_of(self, kind: str) -> tuple[Phase, ...]:
        return tuple(p for p in self.phases if p.kind == kind)

    def runs_of(self, kind: str) -> int:
        """Total number of runs in the phases of that kind."""
        return sum(p.n_runs for p in self.phases_of(kind))

    @property
    def n_runs(self) -> int:
        return sum(p.n_runs for p in self.phases)


# ---- loading --------------------------------------------------------------------------------
def load_protocol(path: str | Path) -> Protocol:
    """Read and validate a protocol file. Raises ProtocolError (also for an unreadable file)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_PROTOCOL_BYTES + 1)  # never more: a huge file is refused unread
    except FileNotFoundError:
        raise ProtocolError("no such file", str(path)) from None
    except IsADirectoryError:
        raise ProtocolError("is a directory, not a protocol file", str(path)) from None
    except OSError as e:
        raise ProtocolError(f"cannot read: {e.strerror or e}", str(path)) from None
    if len(data) > MAX_PROTOCOL_BYTES:
        raise ProtocolError(_too_big(), str(path))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise ProtocolError("not UTF-8 text", str(path), line) from None
    return parse_protocol(text, source=str(path))


def parse_protocol(text: str, source: str = "<string>") -> Protocol:
    """Validate YAML text as a protocol. Raises ProtocolError."""
    if not isinstance(text, str):
        raise ProtocolError(f"expected the protocol's text, got a {type(text).__name__}", source)
    if len(text) > MAX_PROTOCOL_BYTES or len(text.encode("utf-8", "surrogatepass")) > MAX_PROTOCOL_BYTES:
        raise ProtocolError(_too_big(), source)
    return _Parser(text, source).parse()


def _too_big() -> str:
    return (
        f"too large for a protocol file (more than {MAX_PROTOCOL_BYTES // 1024} KiB; the bundled ones are under 3 KB)"
    )


def bundled_protocols() -> dict[str, Path]:
    """The protocol files shipped beside this module, by name (file stem)."""
    return {p.stem: p for p in sorted(BUNDLED_DIR.glob("*.yaml"))}


def resolve_protocol(name_or_path: str | Path) -> Path:
    """A path to an existing file, or a bundled protocol's name (``demo``, ``paper-day0``,
    ``paper-dayN``, with or without ``.yaml``). Raises FileNotFoundError with the bundled names."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    bundled = bundled_protocols()
    key = str(name_or_path)
    key = key[:-5] if key.endswith(".yaml") else key
    if key in bundled and len(p.parts) == 1:
        return bundled[key]
    if p.is_dir():
        raise FileNotFoundError(f"{name_or_path}: is a directory, not a protocol file")
    raise FileNotFoundError(f"{name_or_path}: no such file or bundled protocol (bundled: {', '.join(bundled)})")


def load_named(name_or_path: str | Path) -> Protocol:
    """resolve_protocol then load_protocol."""
    return load_protocol(resolve_protocol(name_or_path))


# ---- the validator --------------------------------------------------------------------------
_REQUIRED = object()

#: top-level keys: key -> (checker, default); "int" and "seconds" values must lie in LIMITS[key]
_TOP_KEYS = {
    "schema": ("schema", _REQUIRED),
    "name": ("name", _REQUIRED),
    "description": ("text", ""),
    "day_kind": ("day_kind", _REQUIRED),
    "cue_seconds": ("seconds", DEFAULT_CUE_SECONDS),
    "sequences_per_class": ("int", DEFAULT_SEQUENCES_PER_CLASS),
    "get_ready_seconds": ("seconds", DEFAULT_GET_READY_SECONDS),
    "run_seconds": ("seconds", None),
    "classes": ("classes", _REQUIRED),
    "phases": ("phases", _REQUIRED),
}
_CLASS_KEYS = {
    "imagery": ("name", _REQUIRED),
    "command": ("command", _REQUIRED),
    "symbol": ("symbol", _REQUIRED),
}
_PHASE_COMMON = {"kind": ("kind", _REQUIRED), "instructions": ("text", "")}
_PHASE_KEYS = {
    "signal_check": {},
    "practice": {"runs": ("int", _REQUIRED), "rest_between_runs_s": ("seconds", DEFAULT_REST_BETWEEN_RUNS_S)},
    "calibration": {
        "datasets": ("int", _REQUIRED),
        "runs_per_dataset": ("int", _REQUIRED),
        "rest_between_runs_s": ("seconds", DEFAULT_REST_BETWEEN_RUNS_S),
        "rest_between_datasets_s": ("seconds", DEFAULT_REST_BETWEEN_DATASETS_S),
    },
    "validation": {
        "datasets": ("int", _REQUIRED),
        "runs_per_dataset": ("int", _REQUIRED),
        "rest_between_runs_s": ("seconds", DEFAULT_REST_BETWEEN_RUNS_S),
        "rest_between_datasets_s": ("seconds", DEFAULT_REST_BETWEEN_DATASETS_S),
    },
    "training": {
        "mode": ("mode", _REQUIRED),
        "epochs": ("int", 0),
        "decoder": ("decoder", "atcnet"),
        "base_model": ("base_model", "participant"),
    },
    "robot": {
        "sessions": ("int", _REQUIRED),
        "runs_per_session": ("int", _REQUIRED),
        "rest_between_runs_s": ("seconds", DEFAULT_REST_BETWEEN_RUNS_S),
        "rest_between_sessions_s": ("seconds", DEFAULT_REST_BETWEEN_SESSIONS_S),
    },
}
_ENUMS = {
    "day_kind": ("day kind", DAY_KINDS),
    "command": ("command", COMMANDS),
    "symbol": ("symbol", SYMBOLS),
    "kind": ("phase kind", PHASE_KINDS),
    "mode": ("training mode", TRAINING_MODES),
    "decoder": ("decoder", DECODERS),
    "base_model": ("base model", BASE_MODELS),
}


def _line(node) -> int:
    return node.start_mark.line + 1


def _suggest(word: str, options) -> str:
    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class _Unreadable:
    """A scalar PyYAML's safe loader cannot construct; fails every check."""

    def __init__(self, tag: str, text: str):
        self.tag, self.text = tag, text

    def __str__(self) -> str:
        return self.text


def _describe(node, value=None) -> str:
    if isinstance(value, _Unreadable):
        return f"{_short(value.text)!r} tagged {_short(value.tag)} (not readable safely)"
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"{'true' if value else 'false'} (a boolean)"
    if isinstance(value, str):
        return f"{_short(value)!r} (a string)"
    if isinstance(value, (int, float)):
        return f"{value:g}" if isinstance(value, float) else _short(str(value))
    return f"{_short(repr(value))} (a {type(value).__name__})"


def _short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class _Parser:
    def __init__(self, text: str, source: str):
        self.text = text
        self.source = source
        self.errors: list[ProtocolError] = []
        self._constructor = yaml.SafeLoader("")

    # -- errors
    def err(self, node, field: str, problem: str) -> None:
        self.errors.append(ProtocolError(problem, self.source, _line(node) if node is not None else 1, field))

    def raise_if_errors(self) -> None:
        if self.errors:
            errors = sorted(self.errors, key=lambda e: e.line or 0)  # stable: in file order
            first = errors[0]
            first.errors = errors
            raise first

    # -- scalars
    def scalar(self, node):
        if not isinstance(node, yaml.ScalarNode):
            return node
        try:
            return self._constructor.construct_object(node, deep=True)
        except (yaml.YAMLError, ValueError, TypeError):
            # an unknown or unsafe tag (!!python/..., !custom) or a value its tag cannot hold
            return _Unreadable(node.tag, node.value)

    def mapping(
        self, node, field: str, known: dict, what: str, unknown: str | None = None
    ) -> dict[str, tuple[Any, Any]] | None:
        """{key: (key_node, value_node)} of a mapping node, reporting unknown/duplicate keys."""
        if not isinstance(node, yaml.MappingNode):
            self.err(node, field, f"must be a mapping of {what}, got {_describe(node, self.scalar(node))}")
            return None
        out: dict[str, tuple[Any, Any]] = {}
        for knode, vnode in node.value:
            key = self.scalar(knode)
            path = f"{field}.{key}" if field else str(key)
            if not isinstance(key, str):
                self.err(knode, path, f"keys must be text, got {_describe(knode, key)}")
                continue
            if key in out:
                self.err(knode, path, f"duplicate key (first given on line {_line(out[key][0])})")
                continue
            out[key] = (knode, vnode)
            if key not in known:
                if unknown:
                    self.err(
                        knode,
                        path,
                        f"unknown {unknown} {key!r}{_suggest(key, known)}; the {unknown}es are {', '.join(known)}",
                    )
                else:
                    self.unknown_key(knode, path, key, known)
        return out

    def unknown_key(self, knode, path: str, key: str, known) -> None:
        self.err(knode, path, f"unknown key{_suggest(key, known)}; the keys here are {', '.join(known)}")

    def check(self, kind: str, node, field: str, key: str = ""):
        """Checks one value (``key``: its key, for the LIMITS of "int" and "seconds"); returns it
        converted, or None after reporting an error."""
        v = self.scalar(node)
        isnum = isinstance(v, (int, float)) and not isinstance(v, bool)
        if kind == "int":
            lo, hi = LIMITS[key]
            if isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi:
                return v
            return self.err(node, field, f"must be an integer from {lo} to {hi}, got {_describe(node, v)}")
        if kind == "seconds":
            lo, hi = LIMITS[key]
            if isnum and (isinstance(v, int) or math.isfinite(v)) and lo <= v <= hi:  # int: no overflow
                return float(v)
            return self.err(node, field, f"must be a number of seconds from {lo:g} to {hi:g}, got {_describe(node, v)}")
        if kind == "text":
            if isinstance(v, str):
                return v
            return self.err(node, field, f"must be text, got {_describe(node, v)}")
        if kind == "name":
            if isinstance(v, str) and v.strip() and "\n" not in v.strip() and len(v.strip()) <= MAX_NAME_CHARS:
                return v.strip()
            return self.err(
                node,
                field,
                f"must be a non-empty one-line text of at most {MAX_NAME_CHARS} characters, got {_describe(node, v)}",
            )
        if kind in _ENUMS:
            label, options = _ENUMS[kind]
            if isinstance(v, str) and v in options:
                return v
            hint = _suggest(v, options) if isinstance(v, str) else ""
            shown = repr(v) if isinstance(v, str) else _describe(node, v)
            return self.err(node, field, f"unknown {label} {shown}{hint}; one of {', '.join(options)}")
        raise AssertionError(kind)

    def fields(self, entries: dict, spec: dict, field: str, node) -> dict[str, Any]:
        """Checks the entries named in spec; fills defaults; reports missing required keys."""
        out: dict[str, Any] = {}
        for key, (kind, default) in spec.items():
            path = f"{field}.{key}" if field else key
            if key in entries:
                out[key] = self.check(kind, entries[key][1], path, key)
            elif default is _REQUIRED:
                self.err(node, path, "missing required key")
                out[key] = None
            else:
                out[key] = default
        return out

    # -- the document
    def check_shape(self) -> None:
        """Walks the YAML events (PyYAML's parser is not recursive, its composer is) and stops
        at the first sign of a file no protocol needs: more than MAX_DEPTH levels of nesting,
        or more than MAX_NODES values once every alias is expanded (a "billion laughs" file)."""
        depth = nodes = 0
        sizes: dict[str, int] = {}  # anchor -> values in its node, aliases expanded
        open_: list[tuple[str | None, int]] = []
        for event in yaml.parse(self.text, Loader=yaml.SafeLoader):
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > MAX_DEPTH:
                    raise ProtocolError(
                        f"nested more than {MAX_DEPTH} levels deep (a protocol needs 4)",
                        self.source,
                        event.start_mark.line + 1,
                    )
                open_.append((event.anchor, nodes))
                nodes += 1
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
                anchor, start = open_.pop()
                if anchor is not None:
                    sizes[anchor] = nodes - start
            elif isinstance(event, yaml.ScalarEvent):
                nodes += 1
                if event.anchor is not None:
                    sizes[event.anchor] = 1
            elif isinstance(event, yaml.AliasEvent):
                nodes += sizes.get(event.anchor, 1)  # an undefined alias: compose names it
            if nodes > MAX_NODES:
                raise ProtocolError(
                    f"more than {MAX_NODES} values{' once its aliases are expanded' if sizes else ''}"
                    " (a protocol has about a hundred)",
                    self.source,
                    event.start_mark.line + 1,
                )

    def parse(self) -> Protocol:
        try:
            self.check_shape()
            root = yaml.compose(self.text, Loader=yaml.SafeLoader)
        except yaml.MarkedYAMLError as e:
            mark = e.problem_mark or e.context_mark
            line = mark.line + 1 if mark is not None else None
            problem = str(e.problem or e.context or e)
            if e.context and e.problem:
                where = f" at line {e.context_mark.line + 1}" if e.context_mark is not None else ""
                problem += f" ({e.context}{where})"
            raise ProtocolError(f"invalid YAML: {problem}", self.source, line) from None
        except yaml.YAMLError as e:
            raise ProtocolError(f"invalid YAML: {e}", self.source, 1) from None
        if root is None:
            raise ProtocolError(
                "empty file: expected a mapping with schema, name, day_kind, classes and phases", self.source, 1
            )
        if not isinstance(root, yaml.MappingNode):
            raise ProtocolError(
                f"the top level must be a mapping (key: value), got {_describe(root, self.scalar(root))}",
                self.source,
                _line(root),
            )
        entries = self.mapping(root, "", _TOP_KEYS, "settings")
        # the schema version first: a file of another version is not validated further
        if "schema" not in entries:
            raise ProtocolError(
                f"missing required key (this mi-teleop reads schema: {SCHEMA_VERSION})",
                self.source,
                _line(root),
                "schema",
            )
        snode = entries["schema"][1]
        sv = self.scalar(snode)
        if not (isinstance(sv, int) and not isinstance(sv, bool)):
            raise ProtocolError(
                f"must be an integer (the schema version, {SCHEMA_VERSION}), got {_describe(snode, sv)}",
                self.source,
                _line(snode),
                "schema",
            )
        if sv != SCHEMA_VERSION:
            raise ProtocolError(
                f"unsupported schema version {sv}; this mi-teleop reads schema {SCHEMA_VERSION}",
                self.source,
                _line(snode),
                "schema",
            )

        spec = {k: v for k, v in _TOP_KEYS.items() if k not in ("schema", "classes", "phases")}
        top = self.fields(entries, spec, "", root)
        classes = self.parse_classes(entries.get("classes"), root)
        phases, phase_nodes = self.parse_phases(entries.get("phases"), root)
        self.raise_if_errors()

        # cross-field checks
        cues_per_run = 2 * len(SEQUENCES) * top["sequences_per_class"]
        cue_time = cues_per_run * top["cue_seconds"]
        run_seconds = top["run_seconds"]
        if run_seconds is not None:
            if top["cue_seconds"] > run_seconds:
                self.err(
                    entries.get("cue_seconds", entries["run_seconds"])[1],
                    "cue_seconds",
                    f"cue longer than its run ({top['cue_seconds']:g} s > run_seconds {run_seconds:g} s)",
                )
            elif cue_time > run_seconds + 1e-9:
                self.err(
                    entries["run_seconds"][1],
                    "run_seconds",
                    f"run shorter than its cues ({cues_per_run} cues x {top['cue_seconds']:g} s = "
                    f"{cue_time:g} s > {run_seconds:g} s)",
                )
        self.check_symbols(classes, entries["classes"][1])
        self.check_phase_order(phases, phase_nodes, top["day_kind"], entries["phases"][1])
        self.check_day_totals(
            phases, entries["phases"][1], cue_time if run_seconds is None else run_seconds, top["get_ready_seconds"]
        )
        self.raise_if_errors()

        return Protocol(
            schema=sv,
            name=top["name"],
            description=top["description"],
            day_kind=top["day_kind"],
            cue_seconds=top["cue_seconds"],
            sequences_per_class=top["sequences_per_class"],
            get_ready_seconds=top["get_ready_seconds"],
            classes={k: classes[k] for k in CLASSES},
            phases=tuple(phases),
            source=self.source,
            text=self.text,
            sha256=hashlib.sha256(self.text.encode("utf-8")).hexdigest(),
            explicit_run_seconds=run_seconds,
        )

    def parse_classes(self, kv, root) -> dict[str, ClassSpec]:
        if kv is None:
            self.err(root, "classes", f"missing required key (all four classes {', '.join(CLASSES)})")
            return {}
        node = kv[1]
        entries = self.mapping(node, "classes", {c: None for c in CLASSES}, "classes (R, L, K, N)", unknown="class")
        if entries is None:
            return {}
        out = {}
        for cls in CLASSES:
            if cls not in entries:
                self.err(
                    kv[0], f"classes.{cls}", f"missing class {cls} (all four of {', '.join(CLASSES)} are required)"
                )
                continue
            cnode = entries[cls][1]
            c = self.mapping(cnode, f"classes.{cls}", _CLASS_KEYS, "imagery, command, symbol")
            if c is None:
                continue
            f = self.fields(c, _CLASS_KEYS, f"classes.{cls}", cnode)
            if None not in f.values():
                out[cls] = ClassSpec(cls, f["imagery"], f["command"], f["symbol"])
        return out

    def parse_phases(self, kv, root) -> tuple[list[Phase], list]:
        if kv is None:
            self.err(root, "phases", "missing required key (the ordered list of the day's phases)")
            return [], []
        node = kv[1]
        if not isinstance(node, yaml.SequenceNode) or not node.value:
            self.err(
                node,
                "phases",
                f"must be a non-empty list of phases, got "
                f"{'an empty list' if isinstance(node, yaml.SequenceNode) else _describe(node, self.scalar(node))}",
            )
            return [], []
        if len(node.value) > MAX_PHASES:
            self.err(node, "phases", f"{len(node.value)} phases; at most {MAX_PHASES} (the paper's day 0 has 6)")
            return [], []
        phases, nodes = [], []
        for i, pnode in enumerate(node.value):
            path = f"phases[{i}]"
            if not isinstance(pnode, yaml.MappingNode):
                self.err(pnode, path, f"must be a mapping with a kind, got {_describe(pnode, self.scalar(pnode))}")
                continue
            # find the kind first, to know which keys are allowed
            kind = None
            for knode, vnode in pnode.value:
                if self.scalar(knode) == "kind":
                    kind = self.check("kind", vnode, f"{path}.kind")
                    break
            else:
                self.err(pnode, f"{path}.kind", f"missing required key; one of {', '.join(PHASE_KINDS)}")
            if kind is None:
                continue
            spec = dict(_PHASE_COMMON, **_PHASE_KEYS[kind])
            entries = self.mapping_for_phase(pnode, path, kind, spec)
            entries.pop("kind", None)
            f = self.fields(entries, {k: v for k, v in spec.items() if k != "kind"}, path, pnode)
            if any(v is None for v in f.values()):
                continue
            if kind == "practice":
                blocks, rpb, rb, rbb = 1, f["runs"], f["rest_between_runs_s"], 0.0
            elif kind in ("calibration", "validation"):
                blocks, rpb = f["datasets"], f["runs_per_dataset"]
                rb, rbb = f["rest_between_runs_s"], f["rest_between_datasets_s"]
            elif kind == "robot":
                blocks, rpb = f["sessions"], f["runs_per_session"]
                rb, rbb = f["rest_between_runs_s"], f["rest_between_sessions_s"]
            else:
                blocks, rpb, rb, rbb = 0, 0, 0.0, 0.0
            phases.append(
                Phase(
                    i,
                    kind,
                    blocks,
                    rpb,
                    rb,
                    rbb,
                    f.get("mode"),
                    f["instructions"],
                    int(f.get("epochs", 0)),
                    f.get("decoder") or "atcnet",
                    f.get("base_model", "participant"),
                )
            )
            nodes.append(pnode)
        return phases, nodes

    def mapping_for_phase(self, pnode, path: str, kind: str, spec: dict) -> dict:
        out: dict[str, tuple[Any, Any]] = {}
        for knode, vnode in pnode.value:
            key = self.scalar(knode)
            kpath = f"{path}.{key}"
            if not isinstance(key, str):
                self.err(knode, kpath, f"keys must be text, got {_describe(knode, key)}")
                continue
            if key in out:
                self.err(knode, kpath, f"duplicate key (first given on line {_line(out[key][0])})")
                continue
            out[key] = (knode, vnode)
            if key not in spec:
                owners = [k for k, s in _PHASE_KEYS.items() if key in s]
                if owners:
                    self.err(
                        knode,
                        kpath,
                        f"not a key of a {kind} phase (it belongs to "
                        f"{'/'.join(owners)}); the keys here are {', '.join(spec)}",
                    )
                else:
                    self.unknown_key(knode, kpath, key, spec)
        return out

    def check_day_totals(self, phases: list[Phase], list_node, run_s: float, get_ready_s: float) -> None:
        """The day's runs, seconds of runs and seconds in all, computed from the counts (the
        schedule is built only from a valid protocol)."""
        n_runs = sum(p.n_runs for p in phases)
        if n_runs > MAX_DAY_RUNS:
            self.err(
                list_node, "phases", f"{n_runs} runs in the day; at most {MAX_DAY_RUNS} (the paper's day 0 has 80)"
            )
            return
        run_total = n_runs * run_s
        if run_total > MAX_DAY_RUN_SECONDS:
            self.err(
                list_node,
                "phases",
                f"{run_total / 3600:.1f} h of runs in the day ({n_runs} runs x "
                f"{run_s:g} s); at most {MAX_DAY_RUN_SECONDS / 3600:g} h (the paper's "
                "day 0 has 2.8 h)",
            )
            return
        rests = sum(
            p.blocks * (p.runs_per_block - 1) * p.rest_between_runs_s + max(p.blocks - 1, 0) * p.rest_between_blocks_s
            for p in phases
            if p.has_runs
        )
        total = run_total + n_runs * get_ready_s + rests
        if total > MAX_DAY_SECONDS:
            self.err(
                list_node,
                "phases",
                f"{total / 3600:.1f} h in the day (runs, get-ready screens and "
                f"rests); at most {MAX_DAY_SECONDS / 3600:g} h (the paper's day 0 "
                "takes about 4.1 h)",
            )

    def check_symbols(self, classes: dict[str, ClassSpec], node) -> None:
        seen: dict[str, str] = {}
        entries = {self.scalar(k): v for k, v in node.value}
        for cls, spec in classes.items():
            if spec.symbol in seen:
                snode = next(v for k, v in entries[cls].value if self.scalar(k) == "symbol")
                self.err(
                    snode,
                    f"classes.{cls}.symbol",
                    f"symbol {spec.symbol!r} is already the cue of class {seen[spec.symbol]}; "
                    "the participant could not tell the two cues apart",
                )
            else:
                seen[spec.symbol] = cls

    def check_phase_order(self, phases: list[Phase], nodes: list, day_kind: str, list_node) -> None:
        if not any(p.has_runs for p in phases):
            self.err(
                list_node, "phases", "no phase records runs; add a practice, calibration, validation or robot phase"
            )
        seen_training = seen_calibration = False
        for p, node in zip(phases, nodes):
            path = f"phases[{p.index}]"
            if p.kind == "training":
                mode_node = next(v for k, v in node.value if self.scalar(k) == "mode")
                if p.mode == "finetune" and day_kind == "first" and p.base_model == "participant":
                    self.err(
                        mode_node,
                        f"{path}.mode",
                        "finetune on a first day (day_kind: first): there "
                        "is no pre-trained model of the participant yet; use mode: pretrain, day_kind: later, "
                        "or base_model: group (a group model chosen with --base-model)",
                    )
                elif p.mode == "pretrain" and p.base_model != "participant":
                    base_node = next(v for k, v in node.value if self.scalar(k) == "base_model")
                    self.err(
                        base_node,
                        f"{path}.base_model",
                        f"base_model: {p.base_model} with mode: pretrain; a pre-training starts from scratch "
                        "(base_model is for mode: finetune)",
                    )
                elif p.mode == "pretrain" and day_kind == "later":
                    self.err(
                        mode_node,
                        f"{path}.mode",
                        "pretrain on a later day (day_kind: later): a later "
                        "day fine-tunes the pre-trained model; use mode: finetune, or day_kind: first",
                    )
                if not seen_calibration:
                    self.err(node, path, "training phase before any calibration phase: there is no data to train on")
                seen_training = True
            elif p.kind == "calibration":
                seen_calibration = True
            elif p.kind == "robot" and not seen_training:
                self.err(node, path, "robot phase before any training phase: there is no model to decode with")
