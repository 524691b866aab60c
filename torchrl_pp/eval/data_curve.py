"""What data buys: the paper's figures against training actions, from evaluation reports.

A training run with ``checkpoint.keep_models_at`` keeps its model file at those action counts
(``milestones/model_ACTIONS.pt``, the ``paper`` recipe at 2,500 ... 25,000). Each is evaluated with the
``paper`` profile (the paper's system: the nets alone, one action per try) by ``scripts/data_curve.py run``,
one folder of reports per milestone (``ACTIONS/PART.json``, the parts of ``scripts/make_results.py``).
:func:`curve_points` reads the figures of every folder, :func:`curve_table` writes them as a Markdown table
(mean ± standard error, n) beside the paper's real-robot values, and :func:`plot_data_curve` draws them against
actions with the paper's values as dashed lines. Nothing is typed by hand.

Examples:
    >>> report = {"placement": {"primitives": {
    ...     "default/isolation": {"translation_mm": {"n": 30, "mean": 4.0, "sem": 0.5}},
    ...     "separated/isolation": {"translation_mm": {"n": 30, "mean": 8.0, "sem": 1.0}}}}}
    >>> [f.key for f in FIGURES if f.read(report)][:2]
    ['isolation_mm', 'separated_ratio']
    >>> round(FIGURES[2].read(report).mean, 2), round(FIGURES[2].read(report).sem, 3)
    (2.0, 0.354)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from torchrl_pp.eval.report import PAPER_INSERTION, PAPER_PLACEMENT, PAPER_SELECTION
from torchrl_pp.eval.merge_gain import merge_gain
from torchrl_pp.eval.results import load_results, report_value

__all__ = ["Estimate", "Figure", "FIGURES", "PAPER_ACTIONS", "curve_points", "curve_table", "plot_data_curve"]

#: the paper's general model's training actions (§IV), where its figures were measured
PAPER_ACTIONS = 25_000


class Estimate(NamedTuple):
    """A figure's mean, its standard error and the number of tries behind it."""
    mean: float
    sem: float
    n: int


def _estimate(stat: dict | None, scale: float = 1.0) -> Estimate | None:
    if not stat or not stat.get("n"):
        return None
    return Estimate(scale * stat["mean"], scale * (stat.get("sem") or 0.0), int(stat["n"]))


def _placement(setting: str, measure: str) -> Callable[[dict], Estimate | None]:
    return lambda r: _estimate(report_value(r, "placement", "primitives", f"default/{setting}", measure))


def _ratio(report: dict) -> Estimate | None:
    """Separated ÷ default translation error, its standard error by the delta method (:func:`merge_gain`)."""
    gain = merge_gain(report)
    if gain is None:
        return None
    n = min(report_value(report, "placement", "primitives", f"{system}/isolation", "translation_mm")["n"]
            for system in ("default", "separated"))
    return Estimate(gain[0], gain[1], int(n))


def _selection(objects: str) -> Callable[[dict], Estimate | None]:
    return lambda r: _estimate(report_value(r, "selection", objects, "systems", "default", "success"), 100.0)


def _insertion(setting: str) -> Callable[[dict], Estimate | None]:
    return lambda r: _estimate(report_value(r, "insertion", f"default/{setting}", "success"), 100.0)


@dataclass(frozen=True)
class Figure:
    """One figure of the curve: how to read it from a report, and the paper's real-robot value."""
    key: str
    label: str
    unit: str
    paper: float
    read: Callable[[dict], Estimate | None]
    lower_is_better: bool = True


FIGURES = [
    Figure("isolation_mm", "trained isolation, translation", "mm",
           PAPER_PLACEMENT[("default", "isolation", "primitives")][0], _placement("isolation", "translation_mm")),
    Figure("isolation_deg", "trained isolation, rotation", "°",
           PAPER_PLACEMENT[("default", "isolation", "primitives")][1], _placement("isolation", "rotation_deg")),
    Figure("separated_ratio", "separated ÷ default, translation", "×", 12.9 / 2.7, _ratio, lower_is_better=False),
    Figure("selection_trained", "selection 1 of 5, trained", "%", PAPER_SELECTION[("default", "primitives")][0],
           _selection("primitives"), lower_is_better=False),
    Figure("selection_unknown", "selection 1 of 5, unknown", "%", PAPER_SELECTION[("default", "unknown")][0],
           _selection("unknown"), lower_is_better=False),
    Figure("clutter_mm", "trained clutter, translation", "mm",
           PAPER_PLACEMENT[("default", "clutter", "primitives")][0], _placement("clutter", "translation_mm")),
    Figure("clutter_deg", "trained clutter, rotation", "°",
           PAPER_PLACEMENT[("default", "clutter", "primitives")][1], _placement("clutter", "rotation_deg")),
    Figure("insertion_isolation", "insertion, isolation", "%", PAPER_INSERTION[("default", "isolation")],
           _insertion("isolation"), lower_is_better=False),
    Figure("insertion_clutter", "insertion, clutter", "%", PAPER_INSERTION[("default", "clutter")],
           _insertion("clutter"), lower_is_better=False),
]


def curve_points(folders: dict[str, tuple[int, Path]]) -> dict[str, dict[str, tuple[int, Estimate]]]:
    """``{series: (actions, reports folder)}`` -> ``{figure key: {series: (actions, estimate)}}``.

    A series is a milestone model (``"2500"``) or a model set beside the curve (``"general.pt"``); a figure a
    folder's reports do not hold is left out for it.
    """
    points: dict[str, dict[str, tuple[int, Estimate]]] = {f.key: {} for f in FIGURES}
    for name, (actions, folder) in folders.items():
        report = load_results(folder)
        for f in FIGURES:
            est = f.read(report)
            if est is not None:
                points[f.key][name] = (actions, est)
    return points


def _cell(est: Estimate | None, unit: str) -> str:
    if est is None:
        return "–"
    digits = 2 if unit == "×" else (0 if unit == "%" else 1)
    return f"{est.mean:.{digits}f} ± {est.sem:.{digits}f} ({est.n})"


def curve_table(points: dict[str, dict[str, tuple[int, Estimate]]]) -> str:
    """Markdown: one row per figure, one column per series in order of actions, and the paper's value."""
    series = sorted({(a, name) for per in points.values() for name, (a, _) in per.items()})
    head = ["figure", *(f"{name} ({a:,} actions)" if name != str(a) else f"{a:,} actions" for a, name in series),
            "paper (real robot)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for f in FIGURES:
        per = points.get(f.key, {})
        cells = [_cell(per[name][1] if name in per else None, f.unit) for _, name in series]
        lines.append(f"| {f.label} [{f.unit}] | " + " | ".join(cells) + f" | {f.paper:.{2 if f.unit == '×' else 1}f} |")
    return "\n".join(lines) + "\n"


def plot_data_curve(points: dict[str, dict[str, tuple[int, Estimate]]], path: str | Path, *,
                    title: str = "the paper's system against training actions", milestones: str = "") -> str:
    """One panel per figure: each series' mean with a ±1 standard error bar against actions, the milestones
    (series whose name is their action count) joined by a line, the paper's value dashed. Returns the path."""
    import cv2

    shown = [f for f in FIGURES if points.get(f.key)]
    cols, W, H, pad = 3, 330, 230, 44
    rows = max(1, math.ceil(len(shown) / cols))
    img = np.full((rows * H + 54, cols * W, 3), 255, np.uint8)
    cv2.putText(img, title, (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    # the axis runs to the paper's 25,000 actions (or further), so every panel reads against the same span
    x_max = 1.05 * max([PAPER_ACTIONS] + [a for per in points.values() for a, _ in per.values()])
    for i, f in enumerate(shown):
        ox, oy = (i % cols) * W, 34 + (i // cols) * H
        per = points[f.key]
        top = 1.15 * max([f.paper] + [e.mean + e.sem for _, e in per.values()])
        box = (ox + pad, oy + 22, ox + W - 10, oy + H - 30)

        def xy(a, v):
            return (int(box[0] + a / x_max * (box[2] - box[0])), int(box[3] - min(max(v / top, 0), 1) * (box[3] - box[1])))

        cv2.rectangle(img, box[:2], box[2:], (0, 0, 0), 1)
        cv2.putText(img, f"{f.label} [{f.unit}]", (ox + 8, oy + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
        for frac in (0.0, 0.5, 1.0):
            cv2.putText(img, f"{frac * top:.3g}", (ox + 4, xy(0, frac * top)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                        (0, 0, 0), 1)
        y_paper = xy(0, f.paper)[1]
        for x in range(box[0], box[2], 10):  # the paper's value, dashed
            cv2.line(img, (x, y_paper), (min(x + 5, box[2]), y_paper), (40, 40, 200), 1)
        cv2.putText(img, "paper", (box[2] - 44, y_paper - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (40, 40, 200), 1)
        line = sorted((a, e) for name, (a, e) in per.items() if name == str(a))
        if len(line) > 1:
            cv2.polylines(img, [np.array([xy(a, e.mean) for a, e in line], np.int32)], False, (200, 90, 20), 2,
                          cv2.LINE_AA)
        for name, (a, e) in per.items():
            colour = (200, 90, 20) if name == str(a) else (30, 150, 30)
            cv2.line(img, xy(a, e.mean - e.sem), xy(a, e.mean + e.sem), colour, 1)
            cv2.circle(img, xy(a, e.mean), 4, colour, -1, cv2.LINE_AA)
        for tick in (0, PAPER_ACTIONS // 2, PAPER_ACTIONS):
            x = xy(tick, 0)[0]
            cv2.line(img, (x, box[3]), (x, box[3] + 4), (0, 0, 0), 1)
            cv2.putText(img, f"{tick:,}", (x - 14, box[3] + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1)
        cv2.putText(img, "actions", (box[2] - 48, oy + H - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1)
    legend = "blue: milestone models" + (f" ({milestones})" if milestones else "") + "; green: shipped models; red dashed: paper"
    cv2.putText(img, legend, (10, img.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)
    return str(path)
