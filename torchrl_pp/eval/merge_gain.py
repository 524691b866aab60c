"""The Merge NN's gain, model beside model: the default system against the separated one (paper §IV-B, Fig. 5).

The paper's headline comparison is the default system (N proposals merged by the Merge NN) against the
separated one (N = 1: the best grasp and the best place, chosen apart). A small run's model does not show
that gain yet (the data curve, ``docs/results/data-curve``, has the figures against actions), so a recipe
may measure a reference model in the same profile and cell beside it (``eval.reference_model``):
:func:`merge_gain_table` puts both evaluations' isolation figures in one table, read from their reports.

Examples:
    >>> stat = lambda mean, n=30: {"mean": mean, "sem": 1.0, "n": n}
    >>> def report(d, s):
    ...     cells = {f"{name}/isolation": {"translation_mm": stat(t), "rotation_deg": stat(20.0), "grasp_rate": stat(0.9)}
    ...              for name, t in (("default", d), ("separated", s))}
    ...     return {"profile": {"name": "paper"}, "placement": {"primitives": cells}}
    >>> print(merge_gain_table([("run", 600, report(8.0, 6.0)), ("models/general.pt", 4500, report(4.0, 7.6))]))
    ... # doctest: +NORMALIZE_WHITESPACE
    | model | actions | default (N merged) | separated (N = 1) | separated ÷ default | default better |
    |---|---|---|---|---|---|
    | run | 600 | 8.0 ± 1.0 mm / 20.0 ± 1.0° (30) | 6.0 ± 1.0 mm / 20.0 ± 1.0° (30) | 0.75 ± 0.16× | no |
    | models/general.pt | 4,500 | 4.0 ± 1.0 mm / 20.0 ± 1.0° (30) | 7.6 ± 1.0 mm / 20.0 ± 1.0° (30) | 1.90 ± 0.54× | yes |
"""
from __future__ import annotations

import math
from collections.abc import Sequence

from torchrl_pp.eval.results import report_value

__all__ = ["merge_gain_table", "merge_gain"]

HEADER = ("| model | actions | default (N merged) | separated (N = 1) | separated ÷ default | default better |\n"
          "|---|---|---|---|---|---|")


def merge_gain(report: dict, objects: str = "primitives") -> tuple[float, float] | None:
    """Separated ÷ default translation error in isolation and its standard error (delta method), or ``None``
    where the report lacks either system."""
    d = report_value(report, "placement", objects, "default/isolation", "translation_mm")
    s = report_value(report, "placement", objects, "separated/isolation", "translation_mm")
    if not d or not s or not d.get("n") or not s.get("n") or not d["mean"] or not s["mean"]:
        return None
    ratio = s["mean"] / d["mean"]
    rel = math.hypot((s.get("sem") or 0.0) / s["mean"], (d.get("sem") or 0.0) / d["mean"])
    return ratio, ratio * rel


def _cell(report: dict, system: str, objects: str) -> str:
    r = report_value(report, "placement", objects, f"{system}/isolation") or {}
    t, rot = r.get("translation_mm") or {}, r.get("rotation_deg") or {}
    if not t.get("n"):
        return "not measured"
    return (f"{t['mean']:.1f} ± {t.get('sem') or 0:.1f} mm / {rot.get('mean', math.nan):.1f} ± "
            f"{rot.get('sem') or 0:.1f}° ({t['n']})")


def merge_gain_table(rows: Sequence[tuple[str, int | None, dict]], *, objects: str = "primitives") -> str:
    """A markdown table of the default against the separated system, one line per ``(name, actions, report)``.

    Args:
        rows: each model's name, the actions it trained on (``None``: unknown) and its ``report.json`` content.
        objects: the object set whose isolation cells are read.
    """
    lines = [HEADER]
    for name, actions, report in rows:
        gain = merge_gain(report, objects)
        ratio = f"{gain[0]:.2f} ± {gain[1]:.2f}×" if gain else "not measured"
        better = ("yes" if gain[0] > 1 else "no") if gain else "–"
        count = f"{actions:,}" if actions else "–"
        lines.append(f"| {name} | {count} | {_cell(report, 'default', objects)} | {_cell(report, 'separated', objects)} "
                     f"| {ratio} | {better} |")
    return "\n".join(lines)
