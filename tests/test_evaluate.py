"""The evaluation suite: `eval --quick` end to end, template matching, the peg board, selection logic.

``tiny_model`` (an untrained model file) is the shared fixture of ``tests/conftest.py``.
"""
import json
import math

import cv2
import numpy as np
import pytest
import torch

from torchrl_pp import geometry as geo
from torchrl_pp.errors import UserError


def test_eval_quick_end_to_end_writes_every_output(tiny_model, tmp_path, capsys):
    from torchrl_pp.cli.commands import main
    from torchrl_pp.eval.common import log_results

    out = tmp_path / "eval"
    assert main(["eval", str(tiny_model), "--quick", "--out", str(out)]) == 0
    for name in ("report.json", "report.md", "placement_error.png", "selection.png"):
        assert (out / name).is_file(), name
    res = json.loads((out / "report.json").read_text())
    assert set(res) >= {"placement", "noise_off", "selection", "insertion", "multistep", "sequence", "wall_time_s"}
    assert set(res["placement"]) == {"primitives", "screws", "unknown"}
    assert {"default/isolation", "separated/clutter", "random/isolation", "oracle/clutter"} <= set(res["placement"]["primitives"])
    assert set(res["selection"]) == {"primitives", "unknown"}
    assert res["insertion"]["oracle/isolation"]["success"]["n"] == 5  # one try per shape
    # the oracle is an upper bound that works: it grasps the goal's object and fills its hole
    assert res["selection"]["primitives"]["systems"]["oracle"]["success"]["mean"] == 1.0
    assert res["insertion"]["oracle/isolation"]["success"]["mean"] >= 0.8
    assert res["sequence"]["oracle"]["completion"]["mean"] >= 0.75
    # the cell's tolerance: the oracle's exact place goes in, moved by 3 mm (beyond the 1 mm clearance) it does not
    tol = res["tolerance"]
    assert tol["oracle moved 0 mm/isolation"]["success"]["n"] == 5
    assert tol["oracle moved 0 mm/isolation"]["success"]["mean"] >= 0.8
    assert tol["oracle moved 3 mm/isolation"]["success"]["mean"] <= 0.4
    pics = list((out / "pictures").glob("*.png"))
    assert any("heatmaps" in p.name for p in pics) and any("before_goal_result" in p.name for p in pics)
    md = (out / "report.md").read_text()
    assert "## The cell's insertion tolerance" in md and "| moved 3 mm |" in md
    for paper in ("2.7 mm / 2.6°", "86 %", "74 ± 6 %", "72 %"):  # the paper's figures beside ours
        assert paper in md, paper
    oracle = res["placement"]["primitives"]["oracle/isolation"]  # medians beside the means
    assert f"| {oracle['translation_mm']['median']:.1f} mm / {oracle['rotation_deg']['median']:.1f}° |" in md
    # toppled placements, and how many of those objects lay on a side before the grasp, beside the plan / release split
    assert f"| {oracle['toppled']} ({oracle['grasped_on_side']}) of {oracle['translation_mm']['n']} |" in md
    assert "report.md" in capsys.readouterr().out
    # the model carries no profile: it acts with its recipe's fields over the paper's cell, and the report says so
    assert res["profile"]["name"] == "recipe" and res["profile"]["proposals"] == 8 and not res["profile"]["align_place"]
    assert "Profile `recipe`: the paper's cell" in md
    assert "Next: a shipped model" in md and "`models/general.pt` (profile `full`)" in md  # not a shipped model

    class Logger:
        def __init__(self):
            self.scalars = {}

        def log_scalar(self, name, value, step=None):
            self.scalars[name] = value

    lg = Logger()
    assert log_results(lg, res) > 50
    assert "eval/selection/primitives/template/success/mean" in lg.scalars
    assert all(math.isfinite(v) for v in lg.scalars.values())


def test_clutter_cap_sets_the_clutter_object_count_and_the_report_says_so(tiny_model, tmp_path):
    from torchrl_pp.eval.suite import evaluate_model

    report = evaluate_model(tiny_model, quick=True, experiments=["placement"], objects="primitives", baselines=False,
                            clutter_cap=3, out_dir=tmp_path / "eval", log=None)
    cells = report["results"]["placement"]["primitives"]
    assert cells["default/clutter"]["objects"] == 3 and cells["default/isolation"]["objects"] == 1
    assert "clutter capped at 3 objects" in report["markdown"]
    with pytest.raises(UserError, match="--clutter-cap 1 leaves no clutter"):
        evaluate_model(tiny_model, quick=True, experiments=["placement"], clutter_cap=1, out_dir=tmp_path / "e2")


def test_eval_profile_and_overrides_configure_the_models_and_the_cell(tiny_model, tmp_path, monkeypatch):
    """``--profile full profile.goal_prior_mm=25``: the model systems plan with the profile's inference options
    (metres), the cell every system acts in has its options, and the report records the profile resolved
    against the model (its ``None`` fields from the recipe)."""
    from torchrl_pp.cli.commands import main
    from torchrl_pp.envs import PickPlaceEnv

    plans, cells = recorded_plans(monkeypatch), []
    init = PickPlaceEnv.__init__

    def recorded_env(self, **kw):
        cells.append(kw)
        init(self, **kw)

    monkeypatch.setattr(PickPlaceEnv, "__init__", recorded_env)
    out = tmp_path / "eval"
    assert main(["eval", str(tiny_model), "--quick", "--only", "placement", "--objects", "primitives", "--no-clutter",
                 "--no-baselines", "--no-progress", "--out", str(out), "--profile", "full", "profile.goal_prior_mm=25"]) == 0
    res = json.loads((out / "report.json").read_text())
    prof = res["profile"]
    assert prof["name"] == "full" and prof["goal_prior_mm"] == 25.0 and prof["proposals"] == 8 and prof["rerank_top"] == 0
    assert prof["in_hand_look"] and prof["place_search_mm"] == 2.8 and prof["grasp_retries"] == 2
    assert cells[0]["in_hand_look"] is True and cells[0]["place_search"] == pytest.approx(0.0028)
    assert cells[0]["reject_mismatch"] == pytest.approx(0.04) and cells[0]["fine_images"] == 3
    assert plans and all(p["fine"] == [(1, 330, 330)] * 3 for p in plans)
    assert all("goal_match" in p["plan"] and "planned_place_pose" in p["plan"] for p in plans)
    md = (out / "report.md").read_text()
    assert "Profile `full`: align_place=true, align_candidates=8, goal_prior_mm=25" in md


def recorded_plans(monkeypatch) -> list:
    """Every plan the model systems make from here on, with the fine pictures they were given."""
    from torchrl_pp.policy.inference import PickPlacePolicy

    plans, plan = [], PickPlacePolicy.plan

    def recorded(self, *images, fine_images=None, avoid=None):
        out = plan(self, *images, fine_images=fine_images, avoid=avoid)
        plans.append({"plan": out, "fine": None if fine_images is None else [tuple(f.shape) for f in fine_images]})
        return out

    monkeypatch.setattr(PickPlacePolicy, "plan", recorded)
    return plans


def test_place_rotations_override_the_recipes_place_angles(tiny_model, tmp_path, monkeypatch):
    """The model plans its places over the 6 angles of the full turn, its grasps over the recipe's 3."""
    from torchrl_pp.eval.suite import evaluate_model

    plans = recorded_plans(monkeypatch)
    report = evaluate_model(tiny_model, quick=True, experiments=["placement"], objects="primitives", baselines=False,
                            clutter=False, overrides=["profile.place_rotations=6"], out_dir=tmp_path / "eval", log=None)
    assert report["results"]["place_rotations"] == 6 and report["results"]["profile"]["place_rotations"] == 6
    cell = report["results"]["placement"]["primitives"]["default/isolation"]
    assert cell["steps"] == len(plans) >= 1 and cell["grasp_rate"]["n"] == cell["steps"]  # every action was the model's
    full_turn = geo.full_turn_rotations(6)
    for p in plans:
        plan = p["plan"]
        assert torch.equal(plan["place_angles"], full_turn) and plan["angles"].numel() == 3
        turn = (plan["place_pose"][3] - full_turn + math.pi) % (2 * math.pi) - math.pi
        assert turn.abs().min() < 1e-5, plan["place_pose"]  # the place is at one of the six angles
    assert any("heatmaps" in p.name for p in (tmp_path / "eval" / "pictures").glob("*.png"))
    with pytest.raises(UserError, match="profile.place_rotations=-1 is below 0"):
        evaluate_model(tiny_model, quick=True, experiments=["placement"], overrides=["place_rotations=-1"],
                       out_dir=tmp_path / "e2")


def test_align_place_evaluates_on_the_fine_pictures(tiny_model, tmp_path, monkeypatch):
    """``align_place`` gives the suite's env fine pictures (``align_fine``, 3 by default) and the
    report says so, with the grasps it may try (``align_candidates``); a factor or a count below 1
    is a one-line error."""
    from torchrl_pp.eval.suite import evaluate_model

    plans = recorded_plans(monkeypatch)
    report = evaluate_model(tiny_model, quick=True, experiments=["placement"], objects="primitives", baselines=False,
                            clutter=False, overrides=["profile.align_place=true", "profile.align_candidates=4"],
                            out_dir=tmp_path / "eval", log=None)
    assert report["results"]["align_place"] and report["results"]["align_fine"] == 3
    assert report["results"]["align_candidates"] == 4
    assert "place alignment on (ours; on 3x finer pictures, up to 4 grasps tried until one fits)" in report["markdown"]
    cell = report["results"]["placement"]["primitives"]["default/isolation"]
    assert cell["steps"] == len(plans) >= 1
    for p in plans:  # every plan was aligned on the three fine pictures, trying 1 to 4 grasps
        assert p["fine"] == [(1, 330, 330)] * 3
        assert "planned_place_pose" in p["plan"] and 1 <= int(p["plan"]["align_tries"]) <= 4
    with pytest.raises(UserError, match="profile.align_fine=0 is not a factor"):
        evaluate_model(tiny_model, quick=True, experiments=["placement"], profile="aligned",
                       overrides=["profile.align_fine=0"], out_dir=tmp_path / "e2")
    with pytest.raises(UserError, match="profile.align_candidates=0 is below 1"):
        evaluate_model(tiny_model, quick=True, experiments=["placement"], profile="aligned",
                       overrides=["profile.align_candidates=0"], out_dir=tmp_path / "e3")


def test_eval_avoid_failed_grasp_reaches_the_models_and_the_report(tiny_model, tmp_path):
    """``avoid_failed_grasp_mm`` and ``goal_prior_mm``: the model systems get them in metres, the report says
    so; out of range is a one-line error."""
    from torchrl_pp.eval.common import make_systems
    from torchrl_pp.eval.suite import evaluate_model
    from torchrl_pp.nets import NetConfig, PickPlaceNets

    systems = make_systems(PickPlaceNets(NetConfig(width=0.25)), rotations=3, proposals=4, seed=0,
                           profile={"avoid_failed_grasp_mm": 15, "goal_prior_mm": 20})
    assert [s.policy.avoid_failed_grasp for s in systems[:2]] == [0.015, 0.015]
    assert [s.policy.goal_prior for s in systems[:2]] == [0.02, 0.02]
    report = evaluate_model(tiny_model, quick=True, experiments=["placement"], objects="primitives", baselines=False,
                            overrides=["avoid_failed_grasp_mm=15", "goal_prior_mm=20"], out_dir=tmp_path / "eval", log=None)
    assert report["results"]["avoid_failed_grasp_mm"] == 15.0 and report["results"]["goal_prior_mm"] == 20.0
    assert "a failed grasp's next grasp kept 15 mm away (ours)" in report["markdown"]
    assert "grasps kept within 20 mm of the goal's object's best match in the grasp image (ours)" in report["markdown"]
    with pytest.raises(UserError, match="profile.goal_prior_mm=-1 is not a distance"):
        evaluate_model(tiny_model, quick=True, experiments=["placement"], overrides=["goal_prior_mm=-1"], out_dir=tmp_path / "e3")
    with pytest.raises(UserError, match="profile.avoid_failed_grasp_mm=-1 is not a distance"):
        evaluate_model(tiny_model, quick=True, experiments=["placement"], overrides=["avoid_failed_grasp_mm=-1"],
                       out_dir=tmp_path / "e2")


def test_eval_in_hand_look_reaches_the_cell_and_the_report(tiny_model, tmp_path):
    """``in_hand_look``: the cell looks at every held object (the oracle's placements report the
    looks' moves), on the fine pictures even without the place alignment; the report says so."""
    from torchrl_pp.eval.suite import evaluate_model

    report = evaluate_model(tiny_model, quick=True, experiments=["placement"], objects="primitives", clutter=False,
                            overrides=["profile.in_hand_look=true"], out_dir=tmp_path / "eval", log=None)
    results = report["results"]
    assert results["in_hand_look"] and results["in_hand_fine"] == 3 and not results["align_place"]
    assert "every place refined by a look at the held object from under the hand (ours; 3x finer pictures)" in report["markdown"]
    oracle = results["placement"]["primitives"]["oracle/isolation"]
    assert oracle["looks_aligned"] >= 1 and oracle["look_shift_mm"]["n"] == oracle["looks_aligned"]


def test_eval_set_back_options_reach_the_cell_and_the_report(tiny_model, tmp_path):
    """``reject_mismatch_pct`` and ``reject_height_mm``: the eval's cell sets back a held object the look
    tells is another (the insertion cell counts them) and the report says by what; without
    ``in_hand_look``, or out of range, a one-line error."""
    from torchrl_pp.errors import UserError
    from torchrl_pp.eval.suite import evaluate_model

    report = evaluate_model(tiny_model, quick=True, experiments=["insertion"], baselines=False, clutter=False,
                            overrides=["in_hand_look=true", "reject_mismatch_pct=4", "reject_height_mm=3",
                                       "grasp_retries=1"], out_dir=tmp_path / "eval", log=None)
    results = report["results"]
    assert results["reject_mismatch"] == 0.04 and results["reject_height_mm"] == 3
    assert results["profile"]["reject_mismatch_pct"] == 4 and results["profile"]["grasp_retries"] == 1
    assert ("a held object whose silhouette differs from the goal's on more than 4 % of its pixels or whose height "
            "differs from the goal's by more than 3 mm set back (ours)") in report["markdown"]
    cell = results["insertion"]["default/isolation"]
    assert 0 <= cell["rejected"] <= cell["actions"]["mean"] * cell["actions"]["n"]
    for option, needle in ((["reject_height_mm=3"], "needs profile.in_hand_look=true"),
                           (["reject_mismatch_pct=4"], "needs profile.in_hand_look=true"),
                           (["in_hand_look=true", "reject_height_mm=-1"], "0..100 mm")):
        with pytest.raises(UserError, match=needle):
            evaluate_model(tiny_model, quick=True, experiments=["insertion"], log=None, overrides=option)


def test_eval_place_search_reaches_the_cell_and_the_report(tiny_model, tmp_path):
    """``place_search_mm``: the eval's cell places guarded (the insertion results count the tries that
    searched) and the report says so; without ``align_place``, or out of range, a one-line error."""
    from torchrl_pp.errors import UserError
    from torchrl_pp.eval.suite import evaluate_model

    report = evaluate_model(tiny_model, quick=True, experiments=["insertion"], baselines=False, clutter=False,
                            profile="aligned", overrides=["place_search_mm=2.8"], out_dir=tmp_path / "eval", log=None)
    results = report["results"]
    assert results["place_search_mm"] == 2.8
    assert "a guarded place searching out to 2.8 mm where it stops above the expected height (ours)" in report["markdown"]
    cell = results["insertion"]["default/isolation"]
    assert 0 <= cell["searched_inserted"] <= cell["searched"] <= cell["success"]["n"]
    with pytest.raises(UserError, match="needs profile.align_place=true"):
        evaluate_model(tiny_model, quick=True, experiments=["insertion"], overrides=["place_search_mm=2.8"], log=None)
    with pytest.raises(UserError, match="radius"):
        evaluate_model(tiny_model, quick=True, experiments=["insertion"], profile="aligned",
                       overrides=["place_search_mm=-1"], log=None)


def test_insertion_grasp_retries_act_again_after_empty_jaws(tiny_model, tmp_path):
    """``grasp_retries``: a try whose grasp closes on nothing acts again on the new images (real SAPIEN):
    an oracle that misses its first grasp of every scene fills no hole in one action and every hole with
    a retry, in two actions per try; the plain oracle still takes one; the cell counts what each action
    did. The eval option reaches the report,
    and a negative count is a one-line error."""
    from torchrl_pp import keys as K
    from torchrl_pp.envs import OraclePolicy
    from torchrl_pp.eval.common import System
    from torchrl_pp.eval.insertion import insertion_experiment
    from torchrl_pp.eval.suite import evaluate_model

    class MissFirst(OraclePolicy):
        """The oracle, but each scene's first grasp goes to the bin's opposite quarter, where nothing lies."""

        def __init__(self):
            super().__init__()
            self.missed = False

        def forget(self):  # the experiments call this at every new scene
            self.missed = False

        def forward(self, td):
            td = super().forward(td)
            if not self.missed:
                self.missed = True
                g = td.get(K.GRASP_POSE).clone()
                g[0], g[1] = (-0.06 if g[0] > 0 else 0.06), (-0.06 if g[1] > 0 else 0.06)
                td.set(K.GRASP_POSE, g)
            return td

    one = insertion_experiment([System("miss", MissFirst())], tries=1, seed=10_000, settings=("isolation",), log=None)
    assert one["miss/isolation"]["success"]["mean"] == 0.0 and one["miss/isolation"]["actions"]["mean"] == 1.0
    two = insertion_experiment([System("miss", MissFirst()), System("oracle", OraclePolicy())], tries=1, seed=10_000,
                               settings=("isolation",), grasp_retries=2, log=None)
    miss, oracle = two["miss/isolation"], two["oracle/isolation"]
    assert miss["success"]["mean"] >= 0.8 and miss["actions"]["mean"] == 2.0
    assert miss["grasp_rate"]["n"] == 10 and miss["grasp_rate"]["mean"] == 0.5  # per action
    assert oracle["actions"]["mean"] == 1.0 and oracle["grasp_rate"]["n"] == 5
    # what the actions did: five empty first grasps, then the goal's objects placed
    assert miss["outcomes"] == {"empty": 5, "other_set_back": 0, "other_placed": 0, "goal_set_back": 0, "goal_placed": 5}
    assert oracle["outcomes"]["goal_placed"] == 5 and sum(oracle["outcomes"].values()) == 5
    assert miss["success_no_other"] == miss["success"]  # no other object in isolation: the paper's count agrees
    with pytest.raises(ValueError, match="grasp_retries"):
        insertion_experiment([System("oracle", OraclePolicy())], tries=1, seed=0, grasp_retries=-1, log=None)
    report = evaluate_model(tiny_model, quick=True, experiments=["insertion"], baselines=False, clutter=False,
                            overrides=["grasp_retries=2"], out_dir=tmp_path / "eval", log=None)
    cell = report["results"]["insertion"]["default/isolation"]
    assert report["results"]["grasp_retries"] == 2 and 1.0 <= cell["actions"]["mean"] <= 3.0
    assert "acted again, up to 2 more times (ours)" in report["markdown"]
    assert "| actions per try |" in report["markdown"]
    assert "| default | isolation | " in report["markdown"].split("What the actions did")[1]
    with pytest.raises(UserError, match="profile.grasp_retries=-1"):
        evaluate_model(tiny_model, quick=True, experiments=["insertion"], overrides=["grasp_retries=-1"], log=None)


def test_insertion_counts_each_actions_outcome_and_the_papers_success():
    """Each action is counted as empty, the goal's type or another object, set back or placed; a try that
    grasped another object on the way is not a success by the paper's count, even where it ends inserted."""
    import torch
    from tensordict import TensorDict

    from torchrl_pp import keys as K
    from torchrl_pp.eval.insertion import OUTCOMES, _count
    from torchrl_pp.eval.report import _insertion_md

    def step(grasped, obj, rejected):
        return TensorDict({"next": TensorDict({K.GRASP_SUCCESS: torch.tensor([grasped]), K.OBJECT_ID: torch.tensor(obj),
                                               K.GRASP_REJECTED: torch.tensor([rejected])}, [])}, [])

    r = {"grasp": [], "rejected": 0, "outcomes": dict.fromkeys(OUTCOMES, 0)}
    took_other = [_count(r, step(*a), goal_id=2) for a in ((False, -1, False), (True, 4, True), (True, 2, False))]
    assert took_other == [False, True, False]
    assert r["outcomes"] == {"empty": 1, "other_set_back": 1, "other_placed": 0, "goal_set_back": 0, "goal_placed": 1}
    assert r["grasp"] == [0.0, 1.0, 1.0] and r["rejected"] == 1
    cell = {"success": {"n": 1, "mean": 1.0, "sem": 0.0}, "success_no_other": {"n": 1, "mean": 0.0, "sem": 0.0},
            "grasp_rate": {"n": 3, "mean": 2 / 3, "sem": 0.3}, "actions": {"n": 1, "mean": 3.0}, "rejected": 1,
            "outcomes": r["outcomes"], "per_shape": {"square": {"n": 1, "mean": 1.0}}}
    md = "\n".join(_insertion_md({"shapes": ["square"], "default/clutter": cell}))
    assert "| default | clutter | 3 | 1 | 1 | 0 | 0 | 1 | 0 ± 0 % (n=1) |" in md


def test_no_isolation_runs_the_clutter_cells_alone_on_the_suites_scenes(tiny_model, tmp_path, monkeypatch):
    """``isolation=False`` (``--no-isolation``): insertion in clutter only, its tries seeded as in the whole
    suite (by the setting's name, not its place in the list), so a clutter cell alone reproduces the suite's;
    no setting at all is a one-line error."""
    import torchrl_pp.eval.insertion as insertion
    from torchrl_pp.eval.suite import evaluate_model

    seeds, seed_scene = [], insertion.seed_scene

    def recorded(env, system, seed):
        seeds.append(seed)
        return seed_scene(env, system, seed)

    monkeypatch.setattr(insertion, "seed_scene", recorded)
    report = evaluate_model(tiny_model, quick=True, experiments=["insertion"], baselines=False, isolation=False,
                            out_dir=tmp_path / "eval", log=None)
    cells = [k for k, v in report["results"]["insertion"].items() if isinstance(v, dict) and "success" in v]
    assert cells == ["default/clutter"] and report["results"]["settings"] == ["clutter"]
    assert seeds == [10_000 + 20_000 + 100_000 + 1000 * j for j in range(5)]  # the suite's clutter tries
    with pytest.raises(UserError, match="--no-isolation with --no-clutter"):
        evaluate_model(tiny_model, quick=True, experiments=["insertion"], isolation=False, clutter=False,
                       out_dir=tmp_path / "e2", log=None)


def test_scene_seeded_proposal_draws_make_an_experiment_alone_reproduce_the_suites(tiny_model, tmp_path):
    """The untrained model's actions depend on its proposal draws: with one stream through the run,
    selection after another experiment sees other draws than alone; reseeded per scene (the default),
    the same actions on the same scenes."""
    from torchrl_pp import keys as K
    from torchrl_pp.envs import PickPlaceEnv
    from torchrl_pp.eval.common import make_systems
    from torchrl_pp.eval.selection import selection_experiment
    from torchrl_pp.eval.suite import evaluate_model
    from torchrl_pp.nets.model_io import load_model

    nets = load_model(tiny_model).nets
    env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=0)

    def actions(scene_seeded, before: bool):
        systems = make_systems(nets, rotations=3, proposals=8, seed=0, baselines=False, scene_seeded=scene_seeded)
        got = []
        if before:  # another experiment first, which draws from the same policy
            selection_experiment(systems, object_set="primitives", trials=2, seed=500, env=env, log=lambda *a: None)
        selection_experiment(systems, object_set="primitives", trials=3, seed=100, env=env, log=lambda *a: None,
                             record=lambda tag, policy, td: got.append(td[K.GRASP_POSE].tolist() + td[K.PLACE_POSE].tolist()))
        return got

    try:
        alone = actions(True, False)
        assert len(alone) == 3 and alone == actions(True, True)
        run_alone = actions(False, False)
        assert len(run_alone) == 3 and actions(False, True) != run_alone
    finally:
        env.close()
    # the report says which; --only noise_off renders without the placement rows
    for mode, note in (("scene", "proposal draws seeded per scene"), ("run", "one stream of proposal draws")):
        report = evaluate_model(tiny_model, quick=True, experiments=["noise_off"], objects="primitives", baselines=False,
                                pictures=0, proposal_seed=mode, out_dir=tmp_path / mode, log=None)
        assert report["results"]["proposal_seed"] == mode and note in report["markdown"]
        assert "## Depth noise off" in report["markdown"]
    with pytest.raises(UserError, match="proposal_seed 'x' is not a choice"):
        evaluate_model(tiny_model, quick=True, experiments=["noise_off"], proposal_seed="x", out_dir=tmp_path / "e")


def test_missing_objects_folder_is_one_line_user_error(tiny_model, capsys):
    from torchrl_pp.cli.commands import main
    from torchrl_pp.eval.suite import evaluate_model

    with pytest.raises(UserError, match="Fix:"):
        evaluate_model(tiny_model, objects="/nonexistent/meshes", quick=True)
    assert main(["eval", str(tiny_model), "--objects", "/nonexistent/meshes"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Fix:" in err and "--objects" in err


def _poly(img, pts, h):
    cv2.fillPoly(img, [np.round(np.asarray(pts)).astype(np.int32)], float(h))


def _rot(pts, deg, cx, cy):
    a = math.radians(deg)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return (np.asarray(pts, float) @ R.T) + [cx, cy]


def test_template_matching_finds_known_object_in_synthetic_image():
    from torchrl_pp.eval.selection import goal_template, match_template, template_choice

    L = [(-7, -7), (7, -7), (7, -2), (-2, -2), (-2, 7), (-7, 7)]  # an L block, pixels
    before = np.zeros((110, 110), np.float32)
    goal = before.copy()
    _poly(goal, _rot(L, 0, 60, 50), 0.025)
    grasp = np.zeros((110, 110), np.float32)
    _poly(grasp, _rot(L, 40, 30, 75), 0.025)                                # the target, turned 40 deg
    _poly(grasp, _rot([(-6, -6), (6, -6), (6, 6), (-6, 6)], 10, 75, 30), 0.025)  # a square
    cv2.circle(grasp, (80, 80), 7, 0.03, -1)                                 # a disc
    tmpl = goal_template(before, goal)
    r, c, _, _ = match_template(grasp, tmpl)
    assert abs(r - 75) <= 2 and abs(c - 30) <= 2, (r, c)
    # the baseline picks the object nearest the match
    objs = [(k, *map(float, geo.pixel_to_metric(rr, cc))) for k, (rr, cc) in enumerate([(30, 75), (75, 30), (80, 80)])]
    assert template_choice(grasp, before, goal, objs) == 1
    assert goal_template(before, before) is None


def test_selection_success_logic():
    from torchrl_pp.eval.selection import selection_success

    assert selection_success(2, 2, True)
    assert not selection_success(2, 3, True)       # another object
    assert not selection_success(2, 2, False)      # the grasp failed
    assert not selection_success(-1, -1, True)     # no goal object


def test_convex_difference_covers_region_minus_hole():
    from torchrl_pp.envs.peg_board import _area, convex_difference

    sq = np.array([[-1.0, -1], [1, -1], [1, 1], [-1, 1]])
    tri = np.array([[0.0, -0.5], [0.5, 0.4], [-0.5, 0.4]])
    pieces = convex_difference(sq, tri)
    assert sum(_area(p) for p in pieces) == pytest.approx(4.0 - _area(tri), abs=1e-9)


def test_peg_board_in_hole_exact_counts_5mm_off_does_not():
    import sapien

    from torchrl_pp.envs.camera import DepthNoise
    from torchrl_pp.envs.cell import BIN_CENTERS, Cell, _quat_yaw
    from torchrl_pp.envs.objects import make_object_set
    from torchrl_pp.envs.peg_board import PegBoard

    cat = make_object_set("primitives")
    board = PegBoard(cat)
    cell = Cell(catalogue=cat, noise=DepthNoise(enabled=False))
    cell.fixtures = [board]
    cell.build(seed=0)
    c = BIN_CENTERS[1]
    names = [o.name for o in cat]
    hole, other = board.hole("square"), board.hole("cross")
    exact = cell.add_object(names.index("cube"), sapien.Pose([c[0] + hole.x, c[1] + hole.y, 0.0005], _quat_yaw(hole.theta)))
    # 5 mm off: it cannot go down; it rests on the board's edge
    off = cell.add_object(names.index("cross"), sapien.Pose([c[0] + other.x + 0.005, c[1] + other.y,
                                                            board.thickness + 0.001], _quat_yaw(0.0)))
    cell.settle(max_time=1.0)
    assert board.in_hole(hole, cell.bin_pose(exact, 1))
    assert not board.in_hole(other, cell.bin_pose(off, 1))
    # the heightmap shows the board and the cube sunk into its hole
    h = cell.render(1, rng=np.random.default_rng(0))[0]
    r, col = geo.metric_to_pixel(hole.x, hole.y)
    assert h[int(round(r)), int(round(col))] == pytest.approx(0.040, abs=1e-3)
    r, col = geo.metric_to_pixel(0.0, -0.09)
    assert h[int(round(r)), int(round(col))] == pytest.approx(board.thickness, abs=1e-3)
    # pure check: 5 mm off at floor height is not in the hole either
    assert not board.in_hole(hole, (hole.x + 0.005, hole.y, 0.0, 0.0, 0.0))


def test_multistep_measures_a_goal_object_at_its_centre():
    """A cube lying on a side with its centre exactly over its goal slot reads 0 mm, as in the placement
    experiment (at its origin, on the face it stands on upright, it would read half its 40 mm)."""
    import sapien

    from torchrl_pp.envs import PickPlaceEnv
    from torchrl_pp.envs.cell import BIN_CENTERS
    from torchrl_pp.eval.multistep import final_errors

    env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=0, noise=False)
    try:
        env.reset()
        env.cell.remove_objects()
        c = BIN_CENTERS[1]
        s = math.sqrt(0.5)  # 90 deg about x: the cube's own z axis points along -y, its origin 20 mm along +y
        env.cell.add_object(env.names["cube"], sapien.Pose([c[0] + 0.03, c[1] - 0.02 + 0.02, 0.02], [s, s, 0.0, 0.0]))
        env.cell.settle(max_time=0.5)
        ((name, mm, deg),) = final_errors(env, [("cube", 0.03, -0.02, 0.0)])
        assert name == "cube" and mm < 1.0 and deg < 1.0, (mm, deg)
        ((_, far, _),) = final_errors(env, [("cube", 0.03, 0.0, 0.0)])  # its origin's spot
        assert 19.0 < far < 21.0
    finally:
        env.close()


def test_goal_matches_count_the_objects_pixels_not_its_neighbours():
    """goal_matches (the goal prior's) matches the goal's object's own pixels: a lookalike touched by a taller
    neighbour beats a lower block standing alone, which the paper's whole-template match prefers."""
    from torchrl_pp.policy.goal_match import goal_matches, goal_template, match_template

    L = [(-7, -7), (7, -7), (7, -2), (-2, -2), (-2, 7), (-7, 7)]  # an L block, pixels
    before = np.zeros((110, 110), np.float32)
    goal = before.copy()
    _poly(goal, _rot(L, 0, 60, 50), 0.025)
    grasp = np.zeros((110, 110), np.float32)
    _poly(grasp, _rot([(-12, -12), (12, -12), (12, 12), (-12, 12)], 0, 30, 75), 0.045)  # a taller neighbour ...
    _poly(grasp, _rot(L, 30, 30, 75), 0.025)                                 # ... around the target, turned 30 deg
    _poly(grasp, _rot(L, 0, 80, 30), 0.015)                                 # a lower lookalike on the floor
    r, c, _, _ = match_template(grasp, goal_template(before, goal))
    assert abs(r - 30) <= 2 and abs(c - 80) <= 2, (r, c)  # the whole template: the lone lookalike
    (x, y, _), (x2, y2, _) = goal_matches(grasp, before, goal, count=2, spacing=0.02)
    assert math.hypot(x - geo.pixel_to_metric(75, 30)[0], y - geo.pixel_to_metric(75, 30)[1]) < 0.007
    assert math.hypot(x2 - x, y2 - y) >= 0.02
    (xw, yw, _), = goal_matches(grasp, before, goal, count=1, masked=False)  # the whole template, as the baseline
    assert math.hypot(xw - geo.pixel_to_metric(r, c)[0], yw - geo.pixel_to_metric(r, c)[1]) < 0.004
    assert goal_matches(grasp, before, before) == []


def test_goal_match_accuracy_script_scores_the_suites_clutter_scenes(tmp_path, capsys):
    """scripts/diagnostics/goal_match_accuracy.py: on the suite's clutter insertion scenes (real SAPIEN, one per hole),
    each match is scored by the object nearest it, and the summary gives the shares per shape."""
    import importlib.util
    from pathlib import Path

    from torchrl_pp.envs.objects import make_object_set

    path = Path(__file__).resolve().parents[1] / "scripts" / "diagnostics" / "goal_match_accuracy.py"
    spec = importlib.util.spec_from_file_location("goal_match_accuracy", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    script.main(["--pictures", "coarse", "--tries", "1", "--count", "2", "--out", str(tmp_path / "rows.json")])
    rows = json.loads((tmp_path / "rows.json").read_text())
    names = {o.name for o in make_object_set("primitives")}
    assert [r["seed"] for r in rows] == [130_000 + 1000 * j for j in range(5)]  # the suite's clutter tries
    assert {r["shape"] for r in rows} == {"cube", "cylinder", "triangular_prism", "oval", "cross"}
    assert all(len(r["matches"]) == 2 and {m["near"] for m in r["matches"]} <= names for r in rows)
    assert all(m["d_mm"] < 40 for r in rows for m in r["matches"])  # a match lies on an object, not on the floor
    assert "all: best" in capsys.readouterr().out


def test_a_reference_model_is_measured_beside_the_runs_and_both_gains_are_tabled(tiny_model, tmp_path, capsys):
    """``eval.reference_model`` (the quickstart's models/general.pt): the run's final evaluation also measures that
    model in the run's profile, the default and the separated system only, and ends with both models' Merge NN gain
    read from the two reports, then the next steps."""
    import shutil

    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.errors import UserError
    from torchrl_pp.training.trainer import check_run_config, final_evaluation

    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(tiny_model, run / "model.pt")
    cfg = load_recipe("quickstart", ["eval.episodes=1", f"eval.reference_model={tiny_model}"])
    assert load_recipe("quickstart").eval.reference_model == "models/general.pt"
    check_run_config(load_recipe("quickstart"))  # the shipped model is found through the manifest
    report = final_evaluation(cfg, run, None)
    ref = json.loads((run / "eval" / "reference" / "report.json").read_text())
    assert set(ref["placement"]["primitives"]) == {"default/isolation", "separated/isolation"}
    assert ref["profile"] == report["results"]["profile"]  # the run's profile, resolved
    md = (run / "eval" / "merge_gain.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| this run") or line.startswith(f"| {tiny_model}")]
    assert len(rows) == 2 and all(r.count("|") == 7 for r in rows), md
    assert md.rstrip().splitlines()[-1].startswith("Next: a shipped model")
    assert capsys.readouterr().out.rstrip().endswith(md.rstrip().splitlines()[-1])
    with pytest.raises(UserError, match="eval.reference_model 'models/nothing.pt'"):
        check_run_config(load_recipe("quickstart", ["eval.reference_model=models/nothing.pt"]))
