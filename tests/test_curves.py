"""`torchrl-pp curves`: the collection's metrics, the checkpoint-selection scores and the offline phase."""
import json

import cv2
import pytest

from torchrl_pp.cli.commands import main
from torchrl_pp.record.curves import read_history, read_offline_history


def _jsonl(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _run_folder(tmp_path, *, offline: bool):
    run = tmp_path / "run"
    run.mkdir(parents=True)
    _jsonl(run / "metrics.jsonl", [{"actions": a, "grasp_success": a / 400, "loss_merge": 2.0 - a / 400}
                                   for a in (50, 100, 150, 200)])
    _jsonl(run / "selection.jsonl", [{"actions": 100, "translation_mm": 7.5, "n": 18, "best": True},
                                     {"actions": 200, "translation_mm": 9.0, "n": 18, "best": False}])
    if offline:
        _jsonl(run / "offline_metrics.jsonl", [{"offline_updates": s, "loss_merge": 1.9 - s / 1000, "loss_place": 0.5,
                                                "bce_merge_other_grasp": 0.6 - s / 1000} for s in (100, 200, 300)])
        _jsonl(run / "offline_selection.jsonl", [{"offline_updates": 200, "translation_mm": 6.5, "n": 18, "best": True}])
    return run


def test_curves_read_the_selection_scores_and_the_offline_phase(tmp_path):
    run = _run_folder(tmp_path, offline=True)
    h = read_history(run)
    assert h["grasp_success"][-1] == (200, 0.5)
    assert h["selection_mm"] == [(100, 7.5), (200, 9.0)]
    off = read_offline_history(run)
    assert [s for s, _ in off["loss_merge"]] == [100, 200, 300]
    assert off["bce_merge_other_grasp"][0] == (100, pytest.approx(0.5))
    assert off["selection_mm"] == [(200, 6.5)]
    assert read_offline_history(_run_folder(tmp_path / "b", offline=False)) == {}


@pytest.mark.parametrize("offline", [False, True])
def test_curves_cli_draws_one_panel_per_present_metric(tmp_path, offline, capsys):
    run = _run_folder(tmp_path, offline=offline)
    assert main(["curves", str(run)]) in (0, None)
    assert "curves.png" in capsys.readouterr().out
    img = cv2.imread(str(run / "curves.png"))
    # grasp success, merge loss, selection score; and the offline phase's three losses and its selection score
    panels = 3 + (4 if offline else 0)
    assert img.shape[0] == panels * 200 + 30
