"""The study browser: participants, days and sessions on the left; the selected session's runs,
models and notes on the right. Read-only: there is nothing to edit, only to look at.

A thin view: :meth:`StudyBrowser.load` takes a catalog (``app.results.browser_model.StudyCatalog`` or
anything with its methods, returning plain dicts) and only reads from it."""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from .study_panel import BLOCK_NAMES, PHASE_NAMES, STATUS_COLORS

SESSION_COLORS = {
    "open": STATUS_COLORS["running"],
    "done": STATUS_COLORS["complete"],
    "ended": STATUS_COLORS["incomplete"],
}
RUN_COLUMNS = ["phase", "dataset/session", "run", "try", "status", "signal quality", "robot acc.", "recording", "note"]
MODEL_COLUMNS = ["model", "kind", "parent", "data", "validation acc.", "kappa", "this session", "created"]
HEADER_TIPS = {
    "validation acc.": "balanced accuracy (mean per-class recall) on the validation windows",
    "kappa": "Cohen's kappa on the validation windows",
    "robot acc.": "robot-control accuracy over the run's scored decisions",
    "try": "attempt: a run redone after a bad or aborted try has try 2, 3…",
}
NOTE_COLUMNS = ["time", "kind", "text"]
SESSION_ROLE = QtCore.Qt.ItemDataRole.UserRole


def _when(iso: str | None) -> str:
    """'2026-12-13T14:39:44.951+00:00' -> '2026-12-13 14:39:44'."""
    return (iso or "").replace("T", " ")[:19]


def _pct(x) -> str:
    return "" if x is None else f"{100 * x:.1f} %"


def _table(columns: list[str]) -> QtWidgets.QTableWidget:
    t = QtWidgets.QTableWidget(0, len(columns))
    t.setHorizontalHeaderLabels(columns)
    for j, name in enumerate(columns):
        if name in HEADER_TIPS:
            t.horizontalHeaderItem(j).setToolTip(HEADER_TIPS[name])
    t.verticalHeader().setVisible(False)
    t.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
    t.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
    t.setAlternatingRowColors(True)
    t.setWordWrap(False)
    t.setTextElideMode(QtCore.Qt.TextElideMode.ElideRight)
    t.horizontalHeader().setStretchLastSection(True)
    t.horizontalHeader().setDefaultAlignment(QtCore.Qt.AlignmentFlag.AlignLeft)
    t.verticalHeader().setDefaultSectionSize(t.fontMetrics().height() + 10)
    t.verticalHeader().setMinimumSectionSize(t.fontMetrics().height() + 8)
    return t


def _fill(table: QtWidgets.QTableWidget, rows: list[list], max_width: int = 320, right: tuple = ()) -> None:
    """``rows``: lists of cell values, each a str or (text, colour, tooltip, bold); the columns in
    ``right`` (numbers) are right-aligned."""
    table.setRowCount(len(rows))
    for i, row in enumerate(rows):
        for j, cell in enumerate(row):
            text, color, tip, bold = (cell, None, None, False) if isinstance(cell, str) else cell
            item = QtWidgets.QTableWidgetItem(text)
            item.setFlags(QtCore.Qt.ItemFlag.ItemIsSelectable | QtCore.Qt.ItemFlag.ItemIsEnabled)  # never editable
            item.setToolTip(tip or text)
            if j in right:
                item.setTextAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
            if color:
                item.setForeground(QtGui.QColor(color))
            if bold:
                f = item.font()
                f.setBold(True)
                item.setFont(f)
            table.setItem(i, j, item)
    for j in range(table.columnCount() - 1):  # the last column stretches
        table.resizeColumnToContents(j)
        if table.columnWidth(j) > max_width:
            table.setColumnWidth(j, max_width)


class StudyBrowser(QtWidgets.QWidget):
    session_selected = QtCore.Signal(int)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.catalog = None
        self.session_id: int | None = None
        self._items: dict[int, QtWidgets.QTreeWidgetItem] = {}

        self.tree = QtWidgets.QTreeWidget()
        self.tree.setHeaderLabels(["participant / day / session"])
        self.tree.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.tree.setMinimumWidth(220)
        self.tree.setIndentation(14)
        self.tree.currentItemChanged.connect(self._current_changed)

        self.header = QtWidgets.QLabel("no study loaded")
        self.header.setStyleSheet("font-size: 15px; font-weight: bold;")
        self.header.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.where = QtWidgets.QLabel("")
        self.where.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.summary = QtWidgets.QLabel("")
        self.summary.setWordWrap(True)
        self.summary.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)

        self.runs_table = _table(RUN_COLUMNS)
        self.models_table = _table(MODEL_COLUMNS)
        self.notes_table = _table(NOTE_COLUMNS)
        for t in (self.runs_table, self.notes_table):  # notes are sentences: show them whole
            t.setWordWrap(True)
            t.verticalHeader().setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.ResizeToContents)
        self.tabs = QtWidgets.QTabWidget()
        self.tabs.addTab(self.runs_table, "Runs")
        self.tabs.addTab(self.models_table, "Models")
        self.tabs.addTab(self.notes_table, "Notes")

        right = QtWidgets.QWidget()
        rl = QtWidgets.QVBoxLayout(right)
        rl.setContentsMargins(6, 0, 0, 0)
        rl.addWidget(self.header)
        rl.addWidget(self.where)
        rl.addWidget(self.summary)
        rl.addWidget(self.tabs, 1)
        self.splitter = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        self.splitter.addWidget(self.tree)
        self.splitter.addWidget(right)
        self.splitter.setStretchFactor(1, 1)
        self.splitter.setSizes([265, 935])
        self.splitter.setChildrenCollapsible(False)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.addWidget(self.splitter)

    # ---- loading ------------------------------------------------------------------------
    def load(self, catalog) -> None:
        """Show ``catalog``'s study; keeps the selected session if it is still there, else selects the
        first one."""
        keep = self.session_id
        self.catalog = catalog
        self.session_id = None
        self._items = {}
        self.tree.blockSignals(True)
        self.tree.clear()
        for p in catalog.participants():
            p_item = QtWidgets.QTreeWidgetItem([p["code"] + ("  (in progress)" if p["in_progress"] else "")])
            p_item.setToolTip(0, f"{p['code']}: {p['n_days']} day(s), {p['n_sessions']} session(s)")
            self.tree.addTopLevelItem(p_item)
            for day, sessions in catalog.days(p["code"]).items():
                d_item = QtWidgets.QTreeWidgetItem([f"day {day}"])
                p_item.addChild(d_item)
                for s in sessions:
                    s_item = QtWidgets.QTreeWidgetItem([self._session_label(s)])
                    s_item.setData(0, SESSION_ROLE, s["id"])
                    s_item.setForeground(0, QtGui.QBrush(QtGui.QColor(SESSION_COLORS.get(s["status"], "#888888"))))
                    s_item.setToolTip(
                        0,
                        f"session {s['id']}: protocol {s['protocol']}, started {_when(s['started_at'])}"
                        + (f", ended {_when(s['ended_at'])}" if s["ended_at"] else ""),
                    )
                    d_item.addChild(s_item)
                    self._items[s["id"]] = s_item
        self.tree.expandAll()
        self.tree.blockSignals(False)
        if not self._items:
            self._clear("this study has no sessions yet")
            return
        self.select_session(keep if keep in self._items else next(iter(self._items)))

    @staticmethod
    def _session_label(s: dict) -> str:
        state = {"open": " · in progress", "done": ""}.get(s["status"], f" · {s['status']}")  # done: green
        return f"session {s['id']} · {s['protocol'] or '—'}{state}"

    def session_ids(self) -> list[int]:
        """The sessions in the tree, in tree order."""
        return list(self._items)

    # ---- selection ----------------------------------------------------------------------
    def select_session(self, session_id: int) -> None:
        item = self._items.get(session_id)
        if item is None:
            raise KeyError(f"no session {session_id} in the browser")
        if self.tree.currentItem() is item:
            self._show(session_id)
        else:
            self.tree.setCurrentItem(item)  # -> _current_changed -> _show

    def _current_changed(self, current, _previous) -> None:
        sid = current.data(0, SESSION_ROLE) if current is not None else None
        if sid is not None:
            self._show(int(sid))

    def _clear(self, message: str) -> None:
        self.header.setText(message)
        self.header.setStyleSheet("font-size: 15px; font-weight: bold;")
        self.where.setText("")
        self.summary.setText("")
        for t in (self.runs_table, self.models_table, self.notes_table):
            t.setRowCount(0)

    def _show(self, session_id: int) -> None:
        c = self.catalog
        try:
            summary = c.summary(session_id)
            runs = c.runs(session_id)
            models = c.models(summary["session"]["participant"])
            # and the models they were fine-tuned from (a group model holds other participants' data)
            bases = {m["parent_id"] for m in models} - {m["id"] for m in models} - {None}
            if bases:
                models = sorted(models + [m for m in c.models() if m["id"] in bases], key=lambda m: m["id"])
            notes = c.notes(session_id)
        except (RuntimeError, KeyError) as e:  # the database went away or became unreadable
            self._clear(str(e))
            self.header.setStyleSheet(f"font-size: 15px; font-weight: bold; color: {STATUS_COLORS['bad']};")
            return
        self.session_id = session_id
        self._show_header(summary)
        self._show_runs(runs)
        self._show_models(models, summary)
        self._show_notes(notes)
        self.tabs.setTabText(0, f"Runs ({len(runs)})")
        self.tabs.setTabText(1, f"Models ({len(models)})")
        self.tabs.setTabText(2, f"Notes ({len(notes)})")
        self.session_selected.emit(session_id)

    # ---- views --------------------------------------------------------------------------
    def _show_header(self, summary: dict) -> None:
        s = summary["session"]
        if summary["in_progress"]:
            text, color = f"session in progress ({s['status']})", SESSION_COLORS["open"]
        else:
            text, color = f"read-only: finished session ({s['status']})", "palette(text)"
        self.header.setText(text)
        self.header.setStyleSheet(f"font-size: 15px; font-weight: bold; color: {color};")
        seed = f", seed {s['seed']}" if s.get("seed") is not None else ""
        ended = f", ended {_when(s['ended_at'])}" if s.get("ended_at") else ""
        self.where.setText(
            f"{s['participant']} · day {s['day_index']} · session {s['id']} · protocol "
            f"{s['protocol'] or '—'}{seed} · started {_when(s['started_at'])}{ended}"
            + (f" · state {s['state']}" if s.get("state") and s["state"] != s["status"] else "")
        )
        parts = []
        for kind, counts in summary["runs"].items():
            parts.append(f"{PHASE_NAMES.get(kind, kind)} " + ", ".join(f"{n} {st}" for st, n in counts.items()))
        line = f"{summary['n_runs']} run(s): " + " · ".join(parts) if parts else "no runs yet"
        if summary["robot_accuracy_mean"] is not None:
            line += f" — robot accuracy mean {_pct(summary['robot_accuracy_mean'])}"
        self.summary.setText(line)

    def _show_runs(self, runs: list[dict]) -> None:
        rows = []
        for r in runs:
            kind = r["phase_kind"]
            status = r["status"] or ""
            if r["recording_path"] is None:
                rec = ("—", None, "no recording", False)
            elif r["recording_exists"]:
                rec = ("on disk", None, r["recording_path"], False)
            else:
                rec = ("missing", STATUS_COLORS["bad"], f"file not found: {r['recording_path']}", False)
            rows.append(
                [
                    PHASE_NAMES.get(kind, kind),
                    f"{BLOCK_NAMES.get(kind, 'block')} {r['block'] + 1}",
                    str(r["run"] + 1),
                    str(r["attempt"] + 1),
                    (status, STATUS_COLORS.get(status), None, False),
                    r["quality"],
                    _pct(r["robot_accuracy"]),
                    rec,
                    r["note"],
                ]
            )
        _fill(self.runs_table, rows, max_width=320, right=(2, 3, 6))

    def _show_models(self, models: list[dict], summary: dict) -> None:
        kinds = {m["id"]: m["kind"] for m in models}
        used, trained = set(summary["models_used"]), set(summary["models_trained"])
        rows = []
        for m in models:
            parent = (
                "—"
                if m["parent_id"] is None
                else f"model {m['parent_id']}" + (f" ({kinds[m['parent_id']]})" if m["parent_id"] in kinds else "")
            )
            days = ", ".join(str(d) for d in m["days"])
            data = (
                f"{'+'.join(m['participants'])} · day {days} · {m['n_runs']} run(s) · "
                f"{m['n_windows'] if m['n_windows'] is not None else '?'} windows"
            )
            here = {(True, False): "trained here", (False, True): "used here", (True, True): "trained + used here"}.get(
                (m["id"] in trained, m["id"] in used), ""
            )
            bold = bool(here)
            tip = f"{m['arch'] or ''} {m['path'] or ''}".strip()
            rows.append(
                [
                    (f"model {m['id']}", None, tip, bold),
                    (m["kind"] or "", None, None, bold),
                    parent,
                    data,
                    _pct(m["validation_accuracy"]) or "—",
                    "—" if m["kappa"] is None else f"{m['kappa']:.2f}",
                    here,
                    _when(m["created_at"]),
                ]
            )
        _fill(self.models_table, rows, right=(4, 5))

    def _show_notes(self, notes: list[dict]) -> None:
        _fill(self.notes_table, [[_when(n["time"]), n["kind"].replace("_", " "), n["text"]] for n in notes])
