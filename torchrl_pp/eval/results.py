"""The results at a glance, generated from evaluation reports (``docs/results/``).

``docs/results/`` holds one folder per shipped model and profile, ``MODEL-PROFILE/`` (for example
``general-paper/``), made by ``scripts/make_results.py run``. A folder holds one or more evaluation reports
(``<part>.json`` with its ``<part>.md``, as ``torchrl-pp eval`` writes them), one per part of the suite that was
run on its own (an experiment, an object set); :func:`load_results` merges them. :func:`results_table` turns the
folders into the README's table beside the paper's real-robot figures, and :func:`replace_block` writes it
between the README's markers: nothing in that table is typed by hand, and ``tests/test_results_table.py`` fails
when the README and the reports disagree.

Examples:
    >>> report = {"placement": {"primitives": {"default/isolation": {
    ...     "translation_mm": {"n": 30, "mean": 2.5, "sem": 0.3, "median": 2.1},
    ...     "rotation_deg": {"n": 30, "mean": 4.0, "sem": 0.9, "median": 2.0}}}}}
    >>> ROWS[0].cell(report)
    '2.5 ± 0.3 mm / 4.0 ± 0.9° (30)'
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from torchrl_pp.eval.report import PAPER_INSERTION, PAPER_PLACEMENT, PAPER_SELECTION

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["Column", "Row", "ROWS", "SCREWS_ROWS", "COLUMNS", "load_results", "results_table", "replace_block",
           "fill_manifest", "report_value", "BEGIN", "END"]

BEGIN = "<!-- results-table: made by scripts/make_results.py table from docs/results/*; do not edit -->"
END = "<!-- results-table end -->"
MISSING = "not measured"


def report_value(report: dict, *path: str) -> object:
    """The value of ``report`` at the key ``path``, or ``None`` where any key is missing."""
    node = report
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _stat(s: dict | None, unit: str, digits: int = 1) -> str | None:
    if not s or not s.get("n"):
        return None
    sem = f" ± {s['sem']:.{digits}f}" if s.get("sem") is not None else ""
    return f"{s['mean']:.{digits}f}{sem}{unit}"


def _placement(system: str, setting: str, objects: str) -> Callable[[dict], str | None]:
    def cell(report: dict) -> str | None:
        r = report_value(report, "placement", objects, f"{system}/{setting}")
        if r is None:
            return None
        t, rot = _stat(r.get("translation_mm"), " mm"), _stat(r.get("rotation_deg"), "°")
        return f"{t} / {rot} ({r['translation_mm']['n']})" if t and rot else None
    return cell


def _ratio(report: dict) -> str | None:
    d = report_value(report, "placement", "primitives", "default/isolation", "translation_mm")
    s = report_value(report, "placement", "primitives", "separated/isolation", "translation_mm")
    if not d or not s or not d.get("n") or not s.get("n") or not d["mean"]:
        return None
    return f"{s['mean'] / d['mean']:.1f}×"


def _rate(s: dict | None) -> str | None:
    if not s or not s.get("n"):
        return None
    return f"{100 * s['mean']:.0f} ± {100 * (s.get('sem') or 0):.0f} % ({s['n']})"


def _pair(first: str | None, second: str | None) -> str | None:
    if first is None and second is None:
        return None
    return f"{first or MISSING} / {second or MISSING}"


def _selection(report: dict) -> str | None:
    return _pair(*(_rate(report_value(report, "selection", o, "systems", "default", "success")) for o in ("primitives", "unknown")))


def _template(report: dict) -> str | None:
    return _rate(report_value(report, "selection", "primitives", "template", "success"))


def _insertion(report: dict) -> str | None:
    return _pair(*(_rate(report_value(report, "insertion", f"default/{s}", "success")) for s in ("isolation", "clutter")))


def _grasp_clutter(report: dict, objects: str = "primitives") -> str | None:
    return _rate(report_value(report, "placement", objects, "default/clutter", "grasp_rate"))


@dataclass(frozen=True)
class Row:
    """One line of the table: the paper's figure and how to read ours from a report."""
    name: str
    paper: str
    cell: Callable[[dict], str | None]


def _pp(key) -> str:
    p = PAPER_PLACEMENT[key]
    return f"{p[0]} mm / {p[1]}°"


ROWS = [
    Row("placement, trained, isolation", _pp(("default", "isolation", "primitives")),
        _placement("default", "isolation", "primitives")),
    Row("separated system (N = 1), trained, isolation", _pp(("separated", "isolation", "primitives")),
        _placement("separated", "isolation", "primitives")),
    Row("separated ÷ default, translation", f"{12.9 / 2.7:.1f}×", _ratio),
    Row("placement, trained, clutter", _pp(("default", "clutter", "primitives")),
        _placement("default", "clutter", "primitives")),
    Row("placement, unknown, isolation", _pp(("default", "isolation", "unknown")),
        _placement("default", "isolation", "unknown")),
    Row("placement, unknown, clutter", _pp(("default", "clutter", "unknown")),
        _placement("default", "clutter", "unknown")),
    Row("selection 1 of 5, trained / unknown",
        f"{PAPER_SELECTION[('default', 'primitives')][0]} / {PAPER_SELECTION[('default', 'unknown')][0]} %", _selection),
    Row("template matching, trained", f"{PAPER_SELECTION[('template', 'primitives')][0]} %", _template),
    Row("insertion, isolation / clutter",
        f"{PAPER_INSERTION[('default', 'isolation')]} / {PAPER_INSERTION[('default', 'clutter')]} %", _insertion),
    Row("grasp rate in clutter, trained", "≈ 95 %", _grasp_clutter),
]

#: the screws model's figures (the paper's screws experiment gives no real-robot figure to set beside them)
SCREWS_ROWS = [
    Row("placement, screws, isolation", "–", _placement("default", "isolation", "screws")),
    Row("placement, screws, pile", "–", _placement("default", "clutter", "screws")),
    Row("grasp rate in the screw pile", "–", lambda report: _grasp_clutter(report, "screws")),
]


@dataclass(frozen=True)
class Column:
    """One column: a results folder under ``docs/results/`` and its heading."""
    folder: str
    heading: str


COLUMNS = [
    Column("general-paper", "the paper's system here: `general.pt`, profile `paper`"),
    Column("general-full", "ours: `general.pt`, profile `full`"),
]


def _merge(into: dict, new: dict) -> dict:
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value
    return into


def load_results(folder: str | Path) -> dict:
    """The merged reports of one results folder (``{}`` when it holds none)."""
    merged: dict = {}
    for path in sorted(Path(folder).glob("*.json")):
        _merge(merged, json.loads(path.read_text()))
    return merged


def results_table(root: str | Path, *, columns: Sequence[Column] = COLUMNS, rows: Sequence[Row] = ROWS) -> str:
    """The Markdown table of ``rows`` for the ``columns``' folders under ``root`` (``docs/results``)."""
    reports = [load_results(Path(root) / c.folder) for c in columns]
    lines = ["| experiment (the paper's) | paper (real robot) | " + " | ".join(c.heading for c in columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    for row in rows:
        cells = [(row.cell(r) if r else None) or MISSING for r in reports]
        lines.append(f"| {row.name} | {row.paper} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def replace_block(text: str, block: str) -> str:
    """``text`` with what lies between :data:`BEGIN` and :data:`END` replaced by ``block``."""
    if BEGIN not in text or END not in text:
        raise ValueError(f"the markers are missing: put {BEGIN!r} and {END!r} around the table")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{block}\n{END}{tail}"


# a manifest figure that names a results folder: ``- what: ROW`` then ``results: FOLDER`` then ``value: ...``
_FIGURE = re.compile(r"^(?P<head>(?P<indent>[ ]*)- what: (?P<what>[^\n]+)\n(?P=indent)  results: (?P<folder>\S+)\n"
                     r"(?P=indent)  value: )[^\n]*$", re.MULTILINE)


def fill_manifest(text: str, root: str | Path) -> str:
    """``models/manifest.yaml``'s text with each figure that names a results folder given its value from there.

    A figure ``- what: ROW`` (a row of :data:`ROWS` or :data:`SCREWS_ROWS`) with ``results: FOLDER`` gets the
    ``value`` that row reads from ``root/FOLDER``'s reports, so the manifest's headline figures are made, not typed.

    Examples:
        >>> text = "  - what: placement, trained, isolation\\n    results: none-paper\\n    value: typed\\n"
        >>> fill_manifest(text, "no-such-folder").splitlines()[-1]
        '    value: not measured'
    """
    cells = {row.name: row.cell for row in (*ROWS, *SCREWS_ROWS)}

    def value(m: re.Match) -> str:
        what = m["what"].strip()
        if what not in cells:
            raise ValueError(f"manifest figure {what!r} is no results row; use one of: {', '.join(cells)}")
        report = load_results(Path(root) / m["folder"])
        return m["head"] + ((cells[what](report) if report else None) or MISSING)

    return _FIGURE.sub(value, text)
