"""The evaluation report: Markdown tables with the paper's real-robot figures beside ours, and charts.

The paper's figures are its real robot's (Berscheid et al. 2020, §IV: Fig. 5, Fig. 7, Table I).

Examples:
    >>> pic = bar_panel("demo", [("a", "", [(1.0, (200, 120, 40), 2.0, "1.0")])], ymax=3.0)
    >>> pic.ndim, pic.dtype
    (3, dtype('uint8'))
"""
from __future__ import annotations

from typing import TYPE_CHECKING


import numpy as np

from .common import fmt, fmt_rate
from .insertion import OUTCOMES

if TYPE_CHECKING:
    from collections.abc import Sequence
    from pathlib import Path

__all__ = ["PAPER_PLACEMENT", "PAPER_SELECTION", "PAPER_INSERTION", "PAPER_GRASP_CLUTTER", "report_markdown",
           "placement_chart", "selection_chart", "bar_panel"]

# Paper's real-robot results (Berscheid et al. 2020, §IV): (mm, deg).
PAPER_PLACEMENT = {
    ("default", "isolation", "primitives"): (2.7, 2.6), ("default", "isolation", "screws"): (6.5, 2.6),
    ("default", "isolation", "unknown"): (5.9, 4.1), ("default", "clutter", "primitives"): (3.6, 5.1),
    ("default", "clutter", "screws"): (9.1, 4.5), ("default", "clutter", "unknown"): (9.2, 6.0),
    ("separated", "isolation", "primitives"): (12.9, 14.9), ("separated", "isolation", "screws"): (18.2, 11.0),
    ("separated", "isolation", "unknown"): (25.8, 31.7), ("separated", "clutter", "primitives"): (15.6, 18.6),
    ("separated", "clutter", "screws"): (15.8, 9.8), ("separated", "clutter", "unknown"): (24.3, 27.8),
}
# 1-of-5 selection (%, sem): model on trained / unknown objects, template matching (trained), random
PAPER_SELECTION = {("default", "primitives"): (86, 5), ("default", "unknown"): (60, 7),
                   ("template", "primitives"): (74, 6), ("random", "primitives"): (20, None),
                   ("random", "unknown"): (20, None), ("template", "unknown"): None}
PAPER_INSERTION = {("default", "isolation"): 72, ("default", "clutter"): 52,
                   ("separated", "isolation"): 20, ("separated", "clutter"): 2}
PAPER_GRASP_CLUTTER = {"primitives": 95, "unknown": 85}


def _paper_pm(p):
    return f"{p[0]} mm / {p[1]}°" if p else "–"


def _median(r: dict) -> str:
    t, a = r["translation_mm"], r["rotation_deg"]
    if not t.get("n") or "median" not in t:
        return "–"
    return f"{t['median']:.1f} mm / {a['median']:.1f}°"


def _placement_md(res: dict, noise: bool) -> list:
    lines = ["## Placement error (§IV-B, Fig. 5)", "",
             f"One action towards a demonstrated goal (one object at a random pose); noise {'on' if noise else 'off'}. "
             "Clutter is the grasp bin's: the place bin is emptied into it before every action, so each object "
             "is placed in an empty bin. Truth: the simulator's poses (symmetry-aware). "
             "Image: the 2D transform aligning goal and result "
             "(OpenCV ECC), as the paper measured by hand. Mean ± standard error (n placements); beside it the "
             "median (truth), since a few gross misses pull the mean.", "",
             "| objects | system | setting | translation (truth) | rotation (truth) | median (truth) | translation (image) "
             "| rotation (image) | grasp rate | paper (real robot) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for obj, rows in res.items():
        for key, r in rows.items():
            system, setting = key.split("/")
            lines.append(f"| {obj} | {system} | {setting} | {fmt(r['translation_mm'], ' mm')} | {fmt(r['rotation_deg'], '°')} | "
                         f"{_median(r)} | {fmt(r['image_translation_mm'], ' mm')} | {fmt(r['image_rotation_deg'], '°')} | "
                         f"{fmt_rate(r['grasp_rate'])} | {_paper_pm(PAPER_PLACEMENT.get((system, setting, obj)))} |")
    lines += ["", "**Image vs. truth** (placements both measured): median |image − truth|, Pearson r.", "",
              "| objects | system | setting | n | translation: median abs diff | r | rotation: median abs diff | r |",
              "|---|---|---|---|---|---|---|---|"]
    for obj, rows in res.items():
        for key, r in rows.items():
            a, b = r["agreement_mm"], r["agreement_deg"]
            if a["n"]:
                lines.append(f"| {obj} | {key.split('/')[0]} | {key.split('/')[1]} | {a['n']} | {a['median_abs']:.1f} mm | "
                             f"{a['corr']:.2f} | {b['median_abs']:.1f}° | {b['corr']:.2f} |")
    lines += ["", "**Where the error comes from** (ground truth). *Plan*: where the chosen grasp and place put the "
              "object if it were released rigidly from its in-hand pose, measured after the lift (the grasp's own "
              "shift of the object included). *Release*: how far it moved from there on release. *Toppled*: "
              "placed objects whose axis tilts beyond 25° after the place; in brackets, placed objects that already "
              "lay on a side (beyond 25°) before their grasp, which cannot land on the goal's pose; *upright*: the "
              "placements that did not topple.", "",
              "| objects | system | setting | total | plan | plan rotation | release | toppled | upright |",
              "|---|---|---|---|---|---|---|---|---|"]
    for obj, rows in res.items():
        for key, r in rows.items():
            if r.get("plan_translation_mm", {}).get("n"):
                lines.append(f"| {obj} | {key.split('/')[0]} | {key.split('/')[1]} | {fmt(r['translation_mm'], ' mm')} | "
                             f"{fmt(r['plan_translation_mm'], ' mm')} | {fmt(r['plan_rotation_deg'], '°')} | "
                             f"{fmt(r['release_mm'], ' mm')} | {r['toppled']} ({r['grasped_on_side']}) of "
                             f"{r['translation_mm']['n']} | {fmt(r['upright_translation_mm'], ' mm')} |")
    per = [(obj, key, r["per_type_mm"], r.get("per_type_deg", {}), r.get("per_type_chance_deg", {}))
           for obj, rows in res.items() for key, r in rows.items()
           if key.endswith("/isolation") and len(r.get("per_type_mm", {})) > 1]
    if per:
        lines += ["", "**Placement error per object type** (truth, isolation; translation, rotation, and in brackets "
                  "the rotation error of a random orientation given the type's symmetry):", ""]
        for obj, key, pt, pd, pc in per:
            lines.append(f"- {obj}, {key.split('/')[0]}: " + "; ".join(
                f"{k} {fmt(v, ' mm')}" + (f", {pd[k]['mean']:.0f}°" if pd.get(k, {}).get("n") else "")
                + (f" ({pc[k]:.0f}°)" if k in pc else "") for k, v in pt.items()))
    return lines


def _selection_md(sel: dict) -> list:
    lines = ["", "## Selection: 1 of 5 (§IV-D, Fig. 7)", "",
             "Five distinct objects in the grasp bin, the goal shows one; success = grasping that one. "
             "Template matching: the goal-minus-place template matched over 36 rotations in the grasp image "
             "(selection only: its grasp is assumed to succeed).", "",
             "| objects | system | success | grasp rate | correct among grasps | paper (real robot) |", "|---|---|---|---|---|---|"]
    for obj, r in sel.items():
        for name, s in r["systems"].items():
            p = PAPER_SELECTION.get((name, obj))
            lines.append(f"| {obj} | {name} | {fmt_rate(s['success'])} | {fmt_rate(s['grasp_rate'])} | "
                         f"{fmt_rate(s['correct_given_grasp'])} | {f'{p[0]} %' + (f' ± {p[1]}' if p[1] else '') if p else '–'} |")
        p = PAPER_SELECTION.get(("template", obj))
        lines.append(f"| {obj} | template matching | {fmt_rate(r['template']['success'])} | – | – | "
                     f"{f'{p[0]} ± {p[1]} %' if p else '–'} |")
        lines.append(f"| {obj} | chance | {100 * r['chance']:.0f} % | – | – | 20 % |")
    return lines


def _insertion_md(ins: dict) -> list:
    shapes = ins.get("shapes", [])
    lines = ["", "## Peg insertion (§IV-C, Table I)", "",
             f"A peg board in the place bin, holes at {ins.get('clearance_mm', 1):.1f} mm clearance per side; "
             "success = the object rests inside its hole after the try's action (where retries are on, the last "
             "one's, after grasps that closed on nothing or were set back); grasp rate per action.", "",
             "| system | setting | success | " + " | ".join(shapes) + " | grasp rate | actions per try | paper |",
             "|---|---|---|" + "---|" * len(shapes) + "---|---|---|"]
    for key, r in ins.items():
        if not isinstance(r, dict) or "success" not in r:
            continue
        system, setting = key.split("/")
        per = " | ".join(f"{100 * r['per_shape'][s]['mean']:.0f} %" if r["per_shape"][s]["n"] else "–" for s in shapes)
        p = PAPER_INSERTION.get((system, setting))
        acts = r.get("actions") or {}
        acts = f"{acts['mean']:.2f}" if acts.get("n") else "1"
        if r.get("rejected"):
            acts += f" ({r['rejected']} set back)"
        lines.append(f"| {system} | {setting} | {fmt_rate(r['success'])} | {per} | {fmt_rate(r['grasp_rate'])} | "
                     f"{acts} | {f'{p} %' if p is not None else '–'} |")
    cells = [(key, r) for key, r in ins.items() if isinstance(r, dict) and r.get("outcomes")]
    if cells:
        lines += ["", "What the actions did (of all the tries' actions): the grasp closed on nothing, or took the "
                  "goal's type or another object, which the cell then set back (the look's check) or placed. "
                  "Last column: the tries inserted without grasping another object on the way (the paper "
                  "classifies a wrong object grasped in clutter as a failure).", "",
                  "| system | setting | actions | empty | other set back | other placed | goal's set back | goal's placed "
                  "| success, no other object grasped |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for key, r in cells:
            system, setting = key.split("/")
            o = r["outcomes"]
            lines.append(f"| {system} | {setting} | {sum(o.values())} | " + " | ".join(str(o[k]) for k in OUTCOMES)
                         + f" | {fmt_rate(r['success_no_other']) if 'success_no_other' in r else '–'} |")
    return lines


def _tolerance_md(tol: dict) -> list:
    shapes = tol.get("shapes", [])
    lines = ["", "## The cell's insertion tolerance", "",
             f"The oracle's exact place (from the simulator) moved by a distance in a random direction, or turned about "
             f"the TCP, on the insertion's isolation scenes: what the holes' {tol.get('clearance_mm', 1):.1f} mm clearance "
             "asks of a system's precision.", "",
             "| the oracle's place | success | " + " | ".join(shapes) + " |", "|---|---|" + "---|" * len(shapes)]
    for name, _, _ in tol.get("perturbations", []):
        r = tol.get(f"{name}/isolation")
        if r:
            per = " | ".join(f"{100 * r['per_shape'][s]['mean']:.0f} %" if r["per_shape"][s]["n"] else "–" for s in shapes)
            lines.append(f"| {name.removeprefix('oracle ')} | {fmt_rate(r['success'])} | {per} |")
    return lines


def _multi_md(multi: dict, seq: dict) -> list:
    lines = ["", "## Multiple steps (§IV-E, Fig. 8)", "",
             "Per goal object: error of the nearest placed object of its type; completion = within 10 mm.", "",
             "| experiment | system | completion | full completion | translation | rotation | actions |",
             "|---|---|---|---|---|---|---|"]
    for name, res in (("one goal, {} objects".format(multi.get("n_objects", "")), multi),
                      (f"sequence of {len(seq.get('structure', []))} goals", seq)):
        for sys_name, r in res.items():
            if not isinstance(r, dict) or "completion" not in r:
                continue
            lines.append(f"| {name} | {sys_name} | {fmt_rate(r['completion'])} | {fmt_rate(r['full_completion'])} | "
                         f"{fmt(r['translation_mm'], ' mm')} | {fmt(r['rotation_deg'], '°')} | {fmt(r['actions'])} |")
    lines += ["", "The paper shows these qualitatively (Fig. 8: six objects; a small structure from a list of goals)."]
    return lines


def _grasp_md(res: dict) -> list:
    lines = ["", "## Grasp rate in clutter", "", "| objects | system | grasp rate | paper |", "|---|---|---|---|"]
    for obj, rows in res.items():
        for key, r in rows.items():
            system, setting = key.split("/")
            if setting == "clutter":
                p = PAPER_GRASP_CLUTTER.get(obj) if system == "default" else None
                lines.append(f"| {obj} | {system} | {fmt_rate(r['grasp_rate'])} | {f'≈ {p} %' if p else '–'} |")
    return lines


def _cap_note(results: dict) -> str:
    cap = (results.get("options") or {}).get("clutter_cap")
    return f", clutter capped at {cap} objects" if cap else ""


def _draws_note(results: dict) -> str:
    if results.get("proposal_seed", "run") == "scene":
        return ", proposal draws seeded per scene"
    return ", one stream of proposal draws through the run"


def _avoid_note(results: dict) -> str:
    mm = results.get("avoid_failed_grasp_mm") or 0
    n = results.get("avoid_memory") or 1
    if not mm:
        return ""
    return (f", a failed grasp's next grasp kept {mm:g} mm away (ours)" if n == 1 else
            f", the next grasp kept {mm:g} mm away from each of the last {n} failed ones since a success (ours)")


def _prior_note(results: dict) -> str:
    mm = results.get("goal_prior_mm") or 0
    return f", the models' grasps kept within {mm:g} mm of the goal's object's best match in the grasp image (ours)" if mm else ""


def _retry_note(results: dict) -> str:
    n = results.get("grasp_retries") or 0
    return f", an insertion try whose grasp closed on nothing or was set back acted again, up to {n} more times (ours)" if n else ""


def _reject_note(results: dict) -> str:
    share, mm = results.get("reject_mismatch") or 0, results.get("reject_height_mm") or 0
    tells = ([f"silhouette differs from the goal's on more than {100 * share:g} % of its pixels"] if share else []) + \
            ([f"height differs from the goal's by more than {mm:g} mm"] if mm else [])
    return f", a held object whose {' or whose '.join(tells)} set back (ours)" if tells else ""


def _look_note(results: dict) -> str:
    if not results.get("in_hand_look"):
        return ""
    fine = results.get("in_hand_fine") or 1
    return f", every place refined by a look at the held object from under the hand (ours; {fine}x finer pictures)"


def _search_note(results: dict) -> str:
    mm = results.get("place_search_mm") or 0
    return f", a guarded place searching out to {mm:g} mm where it stops above the expected height (ours)" if mm else ""


def _align_note(results: dict) -> str:
    if not results.get("align_place"):
        return ""
    fine, tries = results.get("align_fine") or 1, results.get("align_candidates") or 1
    where = f"on {fine}x finer pictures" if fine > 1 else "on the nets' images"
    if tries > 1:
        where += f", up to {tries} grasps tried until one fits"
    return f", place alignment on (ours; {where})"


def report_markdown(results: dict) -> str:
    """The whole report (``results`` as :func:`torchrl_pp.eval.suite.evaluate_model` returns them)."""
    lines = [f"# Evaluation of `{results['model']}`", "",
             f"Simulation (SAPIEN), {results['rotations']} rotations, N = {results['proposals']}, seed {results['seed']}, "
             f"depth noise {'on' if results['noise'] else 'off'}{', quick' if results.get('quick') else ''}"
             f"{_cap_note(results)}{_draws_note(results)}{_align_note(results)}{_prior_note(results)}{_avoid_note(results)}"
             f"{_look_note(results)}{_search_note(results)}{_reject_note(results)}{_retry_note(results)}; "
             f"wall time {results.get('wall_time_s', 0):.0f} s. Paper: real robot (Berscheid et al. 2020, §IV).", ""]
    if results.get("profile"):
        lines += [_profile_line(results["profile"]), ""]
    if results.get("placement"):
        lines += _placement_md(results["placement"], results["noise"])
        lines += _grasp_md(results["placement"])
    if results.get("noise_off"):
        lines += ["", "## Depth noise off (effect of the noise model)", "", "| objects | system | setting | noise | translation | rotation |",
                  "|---|---|---|---|---|---|"]
        for obj, rows in results["noise_off"].items():
            for key, r in rows.items():
                on = (results.get("placement") or {}).get(obj, {}).get(key)
                if on:
                    lines.append(f"| {obj} | {key.split('/')[0]} | {key.split('/')[1]} | on | {fmt(on['translation_mm'], ' mm')} | "
                                 f"{fmt(on['rotation_deg'], '°')} |")
                lines.append(f"| {obj} | {key.split('/')[0]} | {key.split('/')[1]} | off | {fmt(r['translation_mm'], ' mm')} | "
                             f"{fmt(r['rotation_deg'], '°')} |")
    if results.get("selection"):
        lines += _selection_md(results["selection"])
    if results.get("insertion"):
        lines += _insertion_md(results["insertion"])
    if results.get("tolerance"):
        lines += _tolerance_md(results["tolerance"])
    if results.get("multistep") or results.get("sequence"):
        lines += _multi_md(results.get("multistep", {}), results.get("sequence", {}))
    if results.get("timing_s"):
        lines += ["", "Wall time per experiment: " + ", ".join(f"{k} {v:.0f} s" for k, v in results["timing_s"].items()) + "."]
    if results.get("next"):
        lines += ["", results["next"]]
    return "\n".join(lines) + "\n"


def _profile_line(profile: dict) -> str:
    """The report's line naming the resolved profile (:mod:`torchrl_pp.config.profile`) and what differs from the paper's cell.

    Examples:
        >>> _profile_line({"name": "aligned", "align_place": True, "align_candidates": 8, "rerank_top": 0})
        "Profile `aligned`: align_place=true, align_candidates=8; the paper's cell otherwise (`torchrl-pp eval --help` lists the fields)."
        >>> _profile_line({"name": "paper", "rerank_top": 200})
        "Profile `paper`: the paper's cell, re-ranking with the model's Window Match NN: rerank_top=200, rerank_merge_weight=0 (`torchrl-pp eval --help` lists the fields)."
    """
    from torchrl_pp.config.profile import Profile

    def show(v):
        return "true" if v is True else "false" if v is False else f"{v:g}" if isinstance(v, float) else str(v)

    base = Profile()
    model_fields = ("proposals", "place_rotations", "rerank_top", "rerank_merge_weight")  # the model's recipe's
    changed = [f"{k}={show(v)}" for k, v in profile.items()
               if k != "name" and k not in model_fields and hasattr(base, k) and v != getattr(base, k)]
    text = f"Profile `{profile.get('name', 'custom')}`: "
    text += ", ".join(changed) + "; the paper's cell otherwise" if changed else "the paper's cell"
    if profile.get("rerank_top"):
        text += (f", re-ranking with the model's Window Match NN: rerank_top={profile['rerank_top']}, "
                 f"rerank_merge_weight={show(profile.get('rerank_merge_weight') or 0.0)}")
    if profile.get("place_rotations"):
        text += f", place_rotations={profile['place_rotations']}"
    return text + " (`torchrl-pp eval --help` lists the fields)."


# --------------------------------------------------------------------------------------------- charts
BLUE, ORANGE, GREEN, GREY, RED = (200, 120, 40), (40, 140, 230), (60, 170, 60), (150, 150, 150), (60, 60, 200)


def bar_panel(title: str,
              groups: Sequence[tuple[str, str, Sequence[tuple[float, tuple[int, int, int], float | None, str]]]], *,
              ymax: float | None = None, unit: str = "") -> np.ndarray:
    """A BGR bar chart: ``groups`` = ``[(label, sublabel, [(value, colour, paper or None, text), ...]), ...]``;
    the paper's value is a black mark over its bar."""
    import cv2

    nb = max([len(b) for _, _, b in groups] + [1])
    gw = 40 * nb + 30
    W, H, pad = max(60 + gw * max(1, len(groups)), 20 + 7 * len(title)), 330, 50
    img = np.full((H, W, 3), 255, np.uint8)
    vals = [x for _, _, bars in groups for b in bars for x in (b[0], b[2]) if x is not None and np.isfinite(x)]
    top = ymax or max([1.0] + vals) * 1.15
    y0 = H - pad
    cv2.line(img, (pad, y0), (W - 10, y0), (0, 0, 0), 1)
    for t in np.linspace(0, top, 6):
        y = int(y0 - (H - 2 * pad) * t / top)
        cv2.line(img, (pad - 4, y), (W - 10, y), (225, 225, 225), 1)
        cv2.putText(img, f"{t:.0f}{unit}", (2, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    for i, (label, sub, bars) in enumerate(groups):
        x = pad + 15 + gw * i
        for j, (v, colour, paper, text) in enumerate(bars):
            bx = x + 40 * j
            if v is not None and np.isfinite(v):
                h = int((H - 2 * pad) * min(v, top) / top)
                cv2.rectangle(img, (bx, y0 - h), (bx + 34, y0), colour, -1)
                cv2.putText(img, text, (bx, y0 - h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1)
            if paper is not None:
                py = int(y0 - (H - 2 * pad) * min(paper, top) / top)
                cv2.line(img, (bx - 2, py), (bx + 36, py), (0, 0, 0), 2)
        cv2.putText(img, label, (x, y0 + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1)
        cv2.putText(img, sub, (x, y0 + 32), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (80, 80, 80), 1)
    cv2.putText(img, title, (pad, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    return img


def _stack(panels) -> np.ndarray:
    W = max(p.shape[1] for p in panels)
    return np.concatenate([np.pad(p, ((0, 0), (0, W - p.shape[1]), (0, 0)), constant_values=255) for p in panels], 0)


def placement_chart(placement: dict, path: Path | str) -> str:
    """Fig. 5: translation (mm) and rotation (deg) bars per system and setting, one panel per object set."""
    import cv2

    panels = []
    for obj, rows in placement.items():
        groups = []
        for key, r in rows.items():
            system, setting = key.split("/")
            paper = PAPER_PLACEMENT.get((system, setting, obj))
            bars = [(r[m]["mean"], c, paper[j] if paper else None, f"{r[m]['mean']:.1f}")
                    for j, (m, c) in enumerate((("translation_mm", BLUE), ("rotation_deg", ORANGE)))]
            groups.append((system, setting, bars))
        panels.append(bar_panel(f"placement error, {obj}: blue = translation [mm], orange = rotation [deg], "
                                "black = paper (real robot)", groups))
    cv2.imwrite(str(path), _stack(panels) if panels else bar_panel("no placements", []))
    return str(path)


def selection_chart(selection: dict, path: Path | str) -> str:
    """Fig. 7: selection success (%) per object set: the systems, template matching and chance."""
    import cv2

    groups = []
    for obj, r in selection.items():
        bars = []
        for name, s in r["systems"].items():
            p = PAPER_SELECTION.get((name, obj))
            colour = {"default": BLUE, "separated": ORANGE, "random": GREY, "oracle": GREEN}.get(name, RED)
            bars.append((100 * s["success"]["mean"], colour, p[0] if p else None, f"{100 * s['success']['mean']:.0f}"))
        p = PAPER_SELECTION.get(("template", obj))
        bars.append((100 * r["template"]["success"]["mean"], RED, p[0] if p else None,
                     f"{100 * r['template']['success']['mean']:.0f}"))
        groups.append((obj, " ".join(n[:4] for n in r["systems"]) + " tmpl", bars))
    pic = bar_panel("1-of-5 selection success [%]: blue default, orange separated, grey random, green oracle, "
                    "red template; black = paper", groups, ymax=100.0)
    cv2.imwrite(str(path), pic)
    return str(path)
