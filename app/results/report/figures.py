"""The report's figures: matplotlib PNGs drawn from the collected data (:mod:`.collect`; no SQL here).

Drawn with the Agg canvas directly (no pyplot, no GUI backend), at fixed pixel sizes
(:data:`PNG_SIZES`): Fig. 2/3 (robot-control accuracy per run and day), Fig. 4 (decoded vs cued class
of the best, median and worst robot run) and the confusion matrices per day. :func:`report_figures`
makes every PNG the report shows, with its caption.
"""

from __future__ import annotations

import io
import math

from app.results.report.collect import NONE_LABEL, CalibrationDay, DayResult, RunResult, StudyResults
from protocols.markers import CLASSES

#: PNG sizes in pixels (width, height); every figure is drawn at DPI with figsize = size / DPI
#: (``decoded`` with all three of best, median and worst; with n < 3 distinct runs it is
#: :func:`decoded_png_size` (n): 1200 x (100 + 300 n))
PNG_SIZES = {"accuracy": (1000, 560), "decoded": (1200, 1000), "confusion": (1200, 520), "calibration": (1000, 560)}
DPI = 100
CHANCE = 0.25
DEFAULT_IMAGERY = {"R": "right hand", "L": "left hand", "K": "kicking", "N": "no movement"}


def decoded_png_size(n_runs: int) -> tuple[int, int]:
    """Size of the Fig. 4 PNG with ``n_runs`` (1-3) panels."""
    return PNG_SIZES["decoded"][0], 100 + 300 * max(1, min(3, n_runs))


def _figure(kind: str, size: tuple[int, int] | None = None):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = size or PNG_SIZES[kind]
    fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.canvas.print_png(buf)
    return buf.getvalue()


def _labels(classes=CLASSES) -> list[str]:
    return [f"{c} ({DEFAULT_IMAGERY.get(c, c)})" for c in classes]


def accuracy_figure(code: str, days: list[DayResult]) -> bytes:
    """Fig. 2/3: robot-control accuracy per run, one line per day (broken where a run is missing)."""
    fig = _figure("accuracy")
    ax = fig.add_subplot()
    n_max = max([d.n_slots for d in days] + [max((r.run_number for r in d.included_runs), default=1) for d in days])
    colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]
    markers = ["o", "s", "^", "D", "v", "P", "X", "*"]
    for i, d in enumerate(days):
        runs = d.included_runs
        if not runs:
            continue
        y = [math.nan] * n_max
        for r in runs:
            y[r.run_number - 1] = r.accuracy * 100
        label = f"day {d.day_index}: mean {d.robot_mean * 100:.1f} % ({len(runs)} run{'s' * (len(runs) != 1)})"
        if d.in_progress:
            label += ", in progress"
        ax.plot(
            range(1, n_max + 1),
            y,
            marker=markers[i % len(markers)],
            color=colors[i % len(colors)],
            linewidth=2,
            markersize=7,
            label=label,
        )
    ax.axhline(CHANCE * 100, color="0.35", linestyle=":", linewidth=1.5, label="chance (25 %)")
    rests = sorted({x for d in days for x in d.rests})
    for j, x in enumerate(rests):
        ax.axvline(x, color="0.45", linestyle="--", linewidth=1.2, label="rest between sessions" if j == 0 else None)
    if rests:
        edges = [0.5] + rests + [n_max + 0.5]
        for k, (a, b) in enumerate(zip(edges, edges[1:])):
            ax.text((a + b) / 2, 97, f"session {k + 1}", color="0.3", fontsize=11, ha="center", va="top")
    ax.set_xlim(0.5, n_max + 0.5)
    ax.set_xticks(range(1, n_max + 1))
    ax.set_ylim(0, 100)
    ax.set_yticks(range(0, 101, 10))
    ax.grid(True, axis="y", color="0.9")
    ax.set_xlabel("robot run (numbered across the day's robot sessions)", fontsize=12)
    ax.set_ylabel("robot-control accuracy (%)", fontsize=12)
    ax.set_title(
        f"{code}: robot-control accuracy per run (mean per-class recall, first window of each cue not scored)",
        fontsize=12,
    )
    ax.tick_params(labelsize=11)
    n_items = sum(1 for d in days if d.included_runs) + 1 + bool(rests)
    fig.legend(loc="outside lower center", ncol=min(n_items, 3), fontsize=10, frameon=False)
    return _png(fig)


def pick_runs(runs: list[RunResult]) -> list[tuple[str, RunResult]]:
    """(label, run) for the best, median and worst included run (fewer when there are fewer runs)."""
    ranked = sorted((r for r in runs if r.included), key=lambda r: (-r.accuracy, r.day_index, r.run_number))
    if not ranked:
        return []
    if len(ranked) == 1:
        return [("only", ranked[0])]
    picks = [("best", ranked[0]), ("median", ranked[(len(ranked) - 1) // 2]), ("worst", ranked[-1])]
    out, seen = [], set()
    for label, r in picks:
        if r.run_id not in seen:
            seen.add(r.run_id)
            out.append((label, r))
    return out


def decoded_figure(code: str, picks: list[tuple[str, RunResult]]) -> bytes:
    """Fig. 4: decoded vs cued class over the run, best / median / worst run."""
    fig = _figure("decoded", decoded_png_size(len(picks)))
    axes = fig.subplots(len(picks), 1, sharex=True, squeeze=False)[:, 0]
    level = {c: i for i, c in enumerate(reversed(CLASSES))}  # N bottom ... R top
    none_y = -1
    t_max = max(
        [t for _l, r in picks for t, *_ in r.decisions] + [e[0] + e[1] for _l, r in picks for e in r.schedule] + [1.0]
    )
    for ax, (label, r) in zip(axes, picks):
        if r.schedule:
            xs, ys = [], []
            for onset, dur, cls in r.schedule:
                if cls in level:
                    xs += [onset, onset + dur]
                    ys += [level[cls], level[cls]]
            ax.plot(xs, ys, color="#1f77b4", linewidth=4, alpha=0.55, solid_capstyle="butt", label="cued")
        else:
            ax.step(
                [d[0] for d in r.decisions],
                [level.get(d[1], none_y) for d in r.decisions],
                where="pre",
                color="#1f77b4",
                linewidth=4,
                alpha=0.55,
                label="cued",
            )
        dec = [(t, level.get(dc, none_y), cu, dc, sc) for t, cu, dc, sc in r.decisions if cu is not None]
        # the decoded command holds from its decision until the next one
        ax.step([d[0] for d in dec], [d[1] for d in dec], where="post", color="#ff7f0e", linewidth=1, alpha=0.6)
        ok = [d for d in dec if d[4] and d[2] == d[3]]
        bad = [d for d in dec if d[4] and d[2] != d[3]]
        skip = [d for d in dec if not d[4]]
        ax.plot([d[0] for d in ok], [d[1] for d in ok], "o", color="#ff7f0e", markersize=7, label="decoded, correct")
        ax.plot(
            [d[0] for d in bad],
            [d[1] for d in bad],
            "x",
            color="#c00000",
            markersize=8,
            markeredgewidth=2,
            label="decoded, wrong",
        )
        ax.plot(
            [d[0] for d in skip],
            [d[1] for d in skip],
            "o",
            markerfacecolor="none",
            markeredgecolor="0.45",
            markersize=7,
            label="first window of a cue (not scored)",
        )
        yt = list(range(len(CLASSES)))
        labels = _labels(tuple(reversed(CLASSES)))
        if any(d[1] == none_y for d in dec):
            yt, labels = [none_y] + yt, ["no decision"] + labels
        ax.set_yticks(yt)
        ax.set_yticklabels(labels, fontsize=11)
        ax.set_ylim(min(yt) - 0.6, len(CLASSES) - 0.4)
        ax.grid(True, axis="x", color="0.92")
        none = f", {r.n_none} without a decision" if r.n_none else ""
        ax.set_title(
            f"{label} run: day {r.day_index}, run {r.run_number} – accuracy {r.accuracy * 100:.1f} % "
            f"({r.n_correct} of {r.n_scored} scored decisions correct{none})",
            fontsize=12,
            loc="left",
        )
        ax.tick_params(axis="x", labelsize=11)
    axes[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.13), ncol=4, fontsize=10, frameon=False)
    axes[-1].set_xlabel(
        "time after the run's first cue (s); a decision every second, at the end of its 7 s window", fontsize=11
    )
    axes[0].set_xlim(0, t_max + 0.5)
    what = {3: "best, median and worst robot run", 2: "best and worst robot run", 1: "its only robot run"}[len(picks)]
    fig.suptitle(f"{code}: decoded vs cued class, {what}", fontsize=13)
    return _png(fig)


def _heatmap(ax, counts, rows, cols, title):
    import numpy as np
    from matplotlib.patches import Rectangle

    cm = np.asarray(counts, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(cm.sum(1, keepdims=True) > 0, cm / np.maximum(cm.sum(1, keepdims=True), 1), 0.0)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(
                j,
                i,
                f"{int(cm[i, j])}\n{frac[i, j] * 100:.0f} %",
                ha="center",
                va="center",
                fontsize=11,
                color="white" if frac[i, j] > 0.55 else "black",
            )
    for i in range(min(cm.shape)):  # the correct decisions
        ax.add_patch(Rectangle((i - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="#b22222", linewidth=1.5))
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels(cols, fontsize=11)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels(rows, fontsize=11)
    ax.set_xlabel("decoded", fontsize=11)
    ax.set_ylabel("cued / true", fontsize=11)
    ax.set_title(title, fontsize=11)


def confusion_figure(d: DayResult) -> bytes:
    fig = _figure("confusion")
    a1, a2 = fig.subplots(1, 2, width_ratios=[5, 4])
    n = sum(map(sum, d.robot_confusion))
    acc = f"accuracy {d.robot_mean * 100:.1f} % (mean of runs)" if d.robot_mean is not None else "no robot runs"
    if n:
        _heatmap(
            a1,
            d.robot_confusion,
            _labels(),
            list(CLASSES) + [NONE_LABEL],
            f"Robot control, day {d.day_index}: {n} scored decisions\n{acc}",
        )
    else:
        a1.set_axis_off()
        a1.text(
            0.5,
            0.5,
            f"no complete robot runs with scored decisions\non day {d.day_index}",
            ha="center",
            va="center",
            fontsize=12,
            color="0.3",
            transform=a1.transAxes,
        )
    if d.validation_confusion:
        cls = d.validation_classes or list(CLASSES)
        _heatmap(
            a2,
            d.validation_confusion,
            _labels(cls),
            list(cls),
            f"Validation of model {d.validation_model_id} ({d.validation_model_kind}): "
            f"{d.validation_windows} windows\naccuracy {d.validation_accuracy * 100:.1f} %",
        )
    else:
        a2.set_axis_off()
        a2.text(
            0.5,
            0.5,
            "no validation confusion stored\nfor this day's model",
            ha="center",
            va="center",
            fontsize=12,
            color="0.3",
            transform=a2.transAxes,
        )
    fig.suptitle(
        f"{d.participant} day {d.day_index}: confusion matrices (counts; colour and % of the row)"
        + (" – in progress" if d.in_progress else ""),
        fontsize=13,
    )
    return _png(fig)


def calibration_figure(days: list[DayResult], calibration: list[CalibrationDay]) -> bytes:
    """Accuracy against calibration minutes: one point per participant and day (robot-control mean,
    filled; validation, hollow), labelled with the day and its calibration time saved against that
    participant's day 0."""
    fig = _figure("calibration")
    ax = fig.add_subplot()
    colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]
    acc = {(d.participant, d.day_index): d for d in days}
    codes = sorted({c.participant for c in calibration})
    for i, code in enumerate(codes):
        color = colors[i % len(colors)]
        pts = sorted((c for c in calibration if c.participant == code), key=lambda c: c.day_index)
        robot = [(c.calibration_min, acc[(code, c.day_index)].robot_mean, c) for c in pts if (code, c.day_index) in acc]
        xs = [x for x, y, _c in robot if y is not None]
        ys = [y * 100 for _x, y, _c in robot if y is not None]
        if xs:
            ax.plot(xs, ys, "o-", color=color, markersize=8, linewidth=1.2, label=f"{code}: robot control")
        val = [(x, acc[(code, c.day_index)].validation_accuracy) for x, _y, c in robot]
        vx = [x for x, v in val if v is not None]
        if vx:
            ax.plot(vx, [v * 100 for _x, v in val if v is not None], "o", mfc="none", color=color, markersize=9,
                    label=f"{code}: validation")  # fmt: skip
        seen: dict[int, int] = {}  # days with the same calibration minutes: their labels stacked
        for x, y, c in robot:
            yy = y if y is not None else acc[(code, c.day_index)].validation_accuracy
            if yy is None:
                continue
            red = "" if c.calibration_reduction_pct is None else f" ({-c.calibration_reduction_pct:+.0f} %)"
            k = seen[round(x)] = seen.get(round(x), -1) + 1
            where = (x, yy * 100)
            label = f"day {c.day_index}{red}"
            ax.annotate(label, where, textcoords="offset points", xytext=(6, 6 + 13 * k), fontsize=10)
    ax.axhline(CHANCE * 100, color="0.35", linestyle=":", linewidth=1.5, label="chance (25 %)")
    ax.set_ylim(0, 100)
    ax.set_xlim(left=0)
    ax.grid(True, color="0.9")
    ax.set_xlabel("calibration recorded that day (min)", fontsize=12)
    ax.set_ylabel("accuracy (%)", fontsize=12)
    ax.set_title("Accuracy against calibration time per participant and day (in brackets: against day 0)", fontsize=12)
    fig.legend(loc="outside lower center", ncol=min(2 * len(codes) + 1, 4), fontsize=10, frameon=False)
    return _png(fig)


def report_figures(results: StudyResults) -> dict[str, tuple[bytes, str]]:
    """file name -> (PNG bytes, caption) of every figure the report shows: per participant with
    robot runs Fig. 2/3 and Fig. 4, and per day with robot runs or a validation confusion its
    confusion matrices."""
    images: dict[str, tuple[bytes, str]] = {}
    for code in results.participants:
        mine = [d for d in results.days if d.participant == code]
        if any(d.n_robot_runs for d in mine):
            images[f"accuracy_runs_{code}.png"] = (
                accuracy_figure(code, mine),
                (
                    f"{code}: robot-control accuracy per run and day (Figs. 2/3); "
                    "dashed: rests between robot sessions; dotted: chance 25 %"
                ),
            )
            picks = pick_runs([r for d in mine for r in d.runs])
            images[f"decoded_{code}.png"] = (
                decoded_figure(code, picks),
                (
                    f"{code}: decoded (orange) vs cued (blue) class over the run for the "
                    + ", ".join(
                        f"{lbl} (day {r.day_index} run {r.run_number}, {r.accuracy * 100:.1f} %)" for lbl, r in picks
                    )
                    + " robot run (Fig. 4)"
                ),
            )
        for d in mine:
            if d.n_robot_runs or d.validation_confusion:
                images[f"confusion_{code}_day{d.day_index}.png"] = (
                    confusion_figure(d),
                    (
                        f"{code} day {d.day_index}: confusion of the robot-control decisions (scored windows) and of "
                        f"the validation of model {d.validation_model_id if d.validation_model_id is not None else '—'}"
                    ),
                )
    with_acc = {(d.participant, d.day_index) for d in results.days if d.robot_mean is not None}
    with_acc |= {(d.participant, d.day_index) for d in results.days if d.validation_accuracy is not None}
    cal = [c for c in results.calibration if (c.participant, c.day_index) in with_acc and c.calibration_min > 0]
    if cal:
        images["calibration_accuracy.png"] = (
            calibration_figure(results.days, cal),
            "Accuracy against calibration minutes per participant and day: robot-control mean (filled) and "
            "validation (hollow); in brackets the calibration time against the participant's day 0",
        )
    return images
