"""The curve of the paper's figures against training actions is read from evaluation reports, never typed."""
import json

import cv2
import pytest

from torchrl_pp.eval.data_curve import FIGURES, curve_points, curve_table, plot_data_curve

pytestmark = pytest.mark.fast


def stat(mean, sem, n):
    return {"n": n, "mean": mean, "sem": sem, "median": mean}


def write_reports(folder, isolation_mm, separated_mm, selection):
    folder.mkdir(parents=True)
    (folder / "placement-primitives.json").write_text(json.dumps({"placement": {"primitives": {
        "default/isolation": {"translation_mm": stat(isolation_mm, 0.5, 30), "rotation_deg": stat(20.0, 4.0, 30)},
        "separated/isolation": {"translation_mm": stat(separated_mm, 1.0, 30)},
        "default/clutter": {"translation_mm": stat(6.0, 1.5, 12)}}}}))
    (folder / "selection-primitives.json").write_text(json.dumps({"selection": {"primitives": {"systems": {
        "default": {"success": stat(selection, 0.07, 50)}}}}}))


def test_points_table_and_picture_come_from_the_reports(tmp_path):
    write_reports(tmp_path / "2500", 6.0, 9.0, 0.30)
    write_reports(tmp_path / "5000", 4.0, 10.0, 0.52)
    write_reports(tmp_path / "shipped", 3.9, 7.5, 0.40)
    points = curve_points({"2500": (2500, tmp_path / "2500"), "5000": (5000, tmp_path / "5000"),
                           "general.pt": (4500, tmp_path / "shipped")})
    assert points["isolation_mm"]["5000"][1].mean == 4.0
    ratio = points["separated_ratio"]["5000"][1]
    assert ratio.mean == pytest.approx(2.5) and ratio.n == 30
    assert ratio.sem == pytest.approx(2.5 * ((1.0 / 10.0) ** 2 + (0.5 / 4.0) ** 2) ** 0.5)
    assert points["selection_trained"]["2500"][1].mean == pytest.approx(30.0)
    assert "2500" not in points["insertion_isolation"]  # no insertion report: left out, not zero

    table = curve_table(points)
    header, _, *rows = table.strip().splitlines()
    # columns in order of actions, the shipped model between the milestones, the paper's value last
    assert header == "| figure | 2,500 actions | general.pt (4,500 actions) | 5,000 actions | paper (real robot) |"
    by_label = {r.split(" | ")[0].lstrip("| "): r for r in rows}
    assert len(by_label) == len(FIGURES)
    assert by_label["trained isolation, translation [mm]"].endswith("| 6.0 ± 0.5 (30) | 3.9 ± 0.5 (30) | 4.0 ± 0.5 (30) | 2.7 |")
    assert "| 30 ± 7 (50) |" in by_label["selection 1 of 5, trained [%]"]
    assert by_label["insertion, isolation [%]"].count("–") == 3

    png = plot_data_curve(points, tmp_path / "curve.png")
    img = cv2.imread(png)
    assert img is not None and img.shape[1] == 3 * 330 and img.shape[0] > 230
    assert (img < 250).any(axis=2).mean() > 0.02  # something is drawn, not a blank canvas
