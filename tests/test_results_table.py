"""The README's results table is made from docs/results/'s reports, never typed: a test fails when they disagree."""
import importlib.util
import json
from pathlib import Path

import pytest

from torchrl_pp.eval.results import BEGIN, END, MISSING, Column, load_results, replace_block, results_table

pytestmark = pytest.mark.fast
ROOT = Path(__file__).resolve().parents[1]


def make_results_script():
    spec = importlib.util.spec_from_file_location("make_results", ROOT / "scripts" / "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def stat(mean, sem, n):
    return {"n": n, "mean": mean, "sem": sem, "median": mean}


def test_readme_table_and_index_agree_with_the_reports():
    assert make_results_script().table(check=True) == 0, "run `python scripts/make_results.py table`"


def test_table_reads_the_reports_and_merges_the_parts(tmp_path):
    folder = tmp_path / "general-paper"
    folder.mkdir()
    (folder / "placement-primitives.json").write_text(json.dumps({"placement": {"primitives": {
        "default/isolation": {"translation_mm": stat(2.0, 0.25, 30), "rotation_deg": stat(3.0, 0.5, 30)},
        "separated/isolation": {"translation_mm": stat(9.0, 1.0, 30), "rotation_deg": stat(12.0, 2.0, 30)}}}}))
    (folder / "selection-unknown.json").write_text(json.dumps({"selection": {"unknown": {"systems": {
        "default": {"success": stat(0.6, 0.07, 50)}}}}}))
    merged = load_results(folder)
    assert set(merged) == {"placement", "selection"}
    table = results_table(tmp_path, columns=[Column("general-paper", "here"), Column("absent", "there")])
    rows = {line.split(" | ")[0].lstrip("| "): line for line in table.splitlines()[2:]}
    assert "2.0 ± 0.2 mm / 3.0 ± 0.5° (30)" in rows["placement, trained, isolation"]
    assert "4.5×" in rows["separated ÷ default, translation"]
    assert f"{MISSING} / 60 ± 7 % (50)" in rows["selection 1 of 5, trained / unknown"]
    assert rows["placement, trained, clutter"].endswith(f"| {MISSING} | {MISSING} |")


def test_replace_block_needs_the_markers():
    text = f"head\n{BEGIN}\nold\n{END}\ntail"
    assert replace_block(text, "new") == f"head\n{BEGIN}\nnew\n{END}\ntail"
    with pytest.raises(ValueError, match="markers"):
        replace_block("no markers", "new")


def test_manifest_figures_are_filled_from_the_results_folders(tmp_path):
    from torchrl_pp.eval.results import fill_manifest

    folder = tmp_path / "general-paper"
    folder.mkdir()
    (folder / "placement-primitives.json").write_text(json.dumps({"placement": {"primitives": {
        "default/isolation": {"translation_mm": stat(2.0, 0.25, 30), "rotation_deg": stat(3.0, 0.5, 30)}}}}))
    text = ("models:\n  - file: general.pt\n    figures:\n"
            "      - what: placement, trained, isolation\n        results: general-paper\n        value: typed\n"
            "        report: docs/results/general-paper/placement-primitives.md\n"
            "      - what: placement, trained, clutter\n        results: general-paper\n        value: 1.0 mm\n")
    filled = fill_manifest(text, tmp_path).splitlines()
    assert filled[5] == "        value: 2.0 ± 0.2 mm / 3.0 ± 0.5° (30)"
    assert filled[9] == f"        value: {MISSING}"  # a typed value the reports do not hold is not kept
    with pytest.raises(ValueError, match="no results row"):
        fill_manifest(text.replace("placement, trained, clutter", "a made-up figure"), tmp_path)
