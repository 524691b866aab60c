"""BestModelSelector: keeps the best-scoring nets, logs every score, and remembers its best on resume."""
import json

from torchrl_pp.config import load_recipe
from torchrl_pp.model_io import load_model
from torchrl_pp.model_selection import BestModelSelector
from torchrl_pp.nets import NetConfig, PickPlaceNets


class Scripted(BestModelSelector):
    """The selector with its placement scores given (no simulator)."""

    def __init__(self, *args, scores, **kw):
        super().__init__(*args, **kw)
        self.scores = list(scores)

    def score(self, nets):
        mm = self.scores.pop(0)
        stat = {"n": 0 if mm is None else 2, "mean": float("nan") if mm is None else mm}
        return {"translation_mm": stat, "rotation_deg": stat}


def test_keeps_the_best_and_resumes_with_it(tmp_path):
    cfg = load_recipe("quickstart", ["policy.width=0.25"])
    nets = PickPlaceNets(NetConfig(width=0.25))
    sel = Scripted(cfg, tmp_path, placements=2, scores=[9.0, None, 4.0, 6.0])
    assert [sel(nets, actions=a) for a in (100, 200, 300, 400)] == [9.0, float("inf"), 4.0, 6.0]
    lines = [json.loads(x) for x in (tmp_path / "selection.jsonl").read_text().splitlines()]
    assert [x["best"] for x in lines] == [True, False, True, False]
    info = load_model(tmp_path / "best_model.pt").info
    assert info["actions"] == 300 and info["selection_translation_mm"] == 4.0
    again = Scripted(cfg, tmp_path, placements=2, scores=[5.0])  # a resumed run: 5 mm does not beat 4 mm
    again(nets, actions=500)
    assert load_model(tmp_path / "best_model.pt").info["actions"] == 300


def test_a_resumed_selector_knows_what_it_scored(tmp_path):
    cfg = load_recipe("quickstart", ["policy.width=0.25"])
    nets = PickPlaceNets(NetConfig(width=0.25))
    sel = Scripted(cfg, tmp_path, placements=2, scores=[None, None])
    sel(nets, actions=100), sel(nets, actions=200)
    assert sel.scored == {100, 200}
    again = Scripted(cfg, tmp_path, placements=2, scores=[])  # nothing ever scored a placement: no best file
    assert again.scored == {100, 200} and again.best == float("inf")
