"""BestModelSelector: keeps the best-scoring nets, logs every score, and remembers its best on resume."""
import json

from torchrl_pp.config.recipe import load_recipe
from torchrl_pp.nets import NetConfig, PickPlaceNets
from torchrl_pp.nets.model_io import load_model
from torchrl_pp.training.model_selection import BestModelSelector


class Scripted(BestModelSelector):
    """The selector with its placement scores given (no simulator)."""

    def __init__(self, *args, scores, **kw):
        super().__init__(*args, **kw)
        self.scores = list(scores)

    def score(self, nets):
        mm = self.scores.pop(0)  # the image-based error; the simulator's truth reads 10 mm minus it
        stat = {"n": 0 if mm is None else 2, "mean": float("nan") if mm is None else mm}
        truth = {"n": stat["n"], "mean": float("nan") if mm is None else 10.0 - mm}
        return {"image_translation_mm": stat, "image_rotation_deg": stat, "translation_mm": truth, "rotation_deg": truth}


def test_selection_scores_the_image_based_error_by_default_and_logs_both(tmp_path):
    """A real cell measures the image-based error: it selects by default; truth is the simulator's option."""
    cfg = load_recipe("quickstart", ["policy.width=0.25"])
    nets = PickPlaceNets(NetConfig(width=0.25))
    sel = Scripted(cfg, tmp_path / "image", placements=2, scores=[6.0, 4.0])
    (tmp_path / "image").mkdir()
    assert [sel(nets, step=a) for a in (100, 200)] == [6.0, 4.0]
    line = json.loads((tmp_path / "image" / "selection.jsonl").read_text().splitlines()[-1])
    assert line["measure"] == "image" and line["image_translation_mm"] == 4.0 and line["translation_mm"] == 6.0
    assert load_model(tmp_path / "image" / "best_model.pt").info["actions"] == 200
    (tmp_path / "truth").mkdir()
    truth = Scripted(load_recipe("quickstart", ["policy.width=0.25", "checkpoint.select_measure=truth"]),
                     tmp_path / "truth", placements=2, scores=[6.0, 4.0])
    assert [truth(nets, step=a) for a in (100, 200)] == [4.0, 6.0]
    assert load_model(tmp_path / "truth" / "best_model.pt").info["actions"] == 100


def test_keeps_the_best_and_resumes_with_it(tmp_path):
    cfg = load_recipe("quickstart", ["policy.width=0.25"])
    nets = PickPlaceNets(NetConfig(width=0.25))
    sel = Scripted(cfg, tmp_path, placements=2, scores=[9.0, None, 4.0, 6.0])
    assert [sel(nets, step=a) for a in (100, 200, 300, 400)] == [9.0, float("inf"), 4.0, 6.0]
    lines = [json.loads(x) for x in (tmp_path / "selection.jsonl").read_text().splitlines()]
    assert [x["best"] for x in lines] == [True, False, True, False]
    info = load_model(tmp_path / "best_model.pt").info
    assert info["actions"] == 300 and info["selection_translation_mm"] == 4.0
    again = Scripted(cfg, tmp_path, placements=2, scores=[5.0])  # a resumed run: 5 mm does not beat 4 mm
    again(nets, step=500)
    assert load_model(tmp_path / "best_model.pt").info["actions"] == 300


def test_a_resumed_selector_knows_what_it_scored(tmp_path):
    cfg = load_recipe("quickstart", ["policy.width=0.25"])
    nets = PickPlaceNets(NetConfig(width=0.25))
    sel = Scripted(cfg, tmp_path, placements=2, scores=[None, None])
    sel(nets, step=100), sel(nets, step=200)
    assert sel.scored == {100, 200}
    again = Scripted(cfg, tmp_path, placements=2, scores=[])  # nothing ever scored a placement: no best file
    assert again.scored == {100, 200} and again.best == float("inf")


def test_the_offline_phase_trains_the_selected_model_and_is_the_run_model(tmp_path):
    import torch

    from torchrl_pp.nets.model_io import MODEL_FILE, save_model
    from torchrl_pp.training.model_selection import BEST_MODEL_FILE
    from torchrl_pp.training.trainer import final_model_path, start_offline_from_selected

    cfg = load_recipe("quickstart", ["policy.width=0.25", "checkpoint.select_placements=2"])
    torch.manual_seed(0)
    best, last = PickPlaceNets(NetConfig(width=0.25)), PickPlaceNets(NetConfig(width=0.25))
    save_model(tmp_path / BEST_MODEL_FILE, best, recipe={})
    optim = torch.optim.Adam(last.parameters())
    loss = sum(p.sum() for p in last.parameters())
    loss.backward()
    optim.step()
    assert optim.state and not torch.equal(last.merge.mlp[0].weight, best.merge.mlp[0].weight)
    assert final_model_path(cfg, tmp_path) == tmp_path / BEST_MODEL_FILE
    assert start_offline_from_selected(cfg, tmp_path, nets=last, optim=optim)
    assert all(torch.equal(a, b) for a, b in zip(last.state_dict().values(), best.state_dict().values()))
    assert not optim.state  # a fresh Adam for the selected weights
    offline = load_recipe("quickstart", ["policy.width=0.25", "checkpoint.select_placements=2", "train.offline_updates=5"])
    assert final_model_path(offline, tmp_path) == tmp_path / MODEL_FILE
    no_selection = load_recipe("quickstart", ["policy.width=0.25"])
    assert not start_offline_from_selected(no_selection, tmp_path, nets=last, optim=optim)


def test_the_offline_phase_selects_among_its_own_checkpoints(tmp_path):
    from torchrl_pp.nets.model_io import MODEL_FILE
    from torchrl_pp.training.model_selection import BEST_MODEL_FILE, BEST_OFFLINE_MODEL_FILE
    from torchrl_pp.training.trainer import final_model_path

    cfg = load_recipe("quickstart", ["policy.width=0.25", "checkpoint.select_placements=2", "train.offline_updates=300",
                                     "checkpoint.offline_select_every=100"])
    nets = PickPlaceNets(NetConfig(width=0.25))
    collection = Scripted(cfg, tmp_path, placements=2, scores=[2.0])
    collection(nets, step=4500)  # the collection's best is better than any offline score below: it does not compete
    assert final_model_path(cfg, tmp_path) == tmp_path / MODEL_FILE  # nothing scored offline yet: the last step
    offline = Scripted(cfg, tmp_path, placements=2, scores=[5.0, 3.0, 4.0], model_file=BEST_OFFLINE_MODEL_FILE,
                       log_file="offline_selection.jsonl", step_key="offline_updates")
    assert [offline(nets, step=k, info={"actions": 4500}) for k in (100, 200, 300)] == [5.0, 3.0, 4.0]
    info = load_model(tmp_path / BEST_OFFLINE_MODEL_FILE).info
    assert (info["offline_updates"], info["actions"], info["selection_translation_mm"]) == (200, 4500, 3.0)
    assert load_model(tmp_path / BEST_MODEL_FILE).info["actions"] == 4500  # the collection's file is untouched
    assert [json.loads(x)["actions"] for x in (tmp_path / "selection.jsonl").read_text().splitlines()] == [4500]
    assert final_model_path(cfg, tmp_path) == tmp_path / BEST_OFFLINE_MODEL_FILE
    resumed = Scripted(cfg, tmp_path, placements=2, scores=[], model_file=BEST_OFFLINE_MODEL_FILE,
                       log_file="offline_selection.jsonl", step_key="offline_updates")
    assert resumed.scored == {100, 200, 300} and resumed.best == 3.0
    off = load_recipe("quickstart", ["policy.width=0.25", "checkpoint.select_placements=2", "train.offline_updates=300"])
    assert final_model_path(off, tmp_path) == tmp_path / MODEL_FILE  # selection off: the phase's last step
