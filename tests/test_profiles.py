"""Profiles (one checked object for every inference and cell option), the shipped models' manifest, and the
commands that list models, recipes and profiles."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from torchrl_pp.errors import UserError
from torchrl_pp.config.profile import (LEGACY_FLAGS, Profile, legacy_flag_error, load_profile, model_profile, profile_names,
                                recipe_profile)

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_profiles_build_on_each_other():
    paper, aligned, full = (load_profile(n) for n in ("paper", "aligned", "full"))
    assert profile_names()[:3] == ["paper", "aligned", "full"]
    # the paper's cell is the defaults, and the paper's nets alone: a model's Window Match NN (ours) is off
    assert paper.changes() == {"rerank_top": 0} and paper.name == "paper"
    assert aligned.changes() == {"align_place": True, "align_candidates": 8}
    # full: today's best flags (--align-place --align-candidates 8 --place-search 2.8 --in-hand-look --grasp-retries 2
    # --avoid-failed-grasp 15 --avoid-memory 4 --reject-mismatch 0.04 --reject-height 3 --goal-prior 20)
    assert full.changes() == {"align_place": True, "align_candidates": 8, "goal_prior_mm": 20.0,
                              "avoid_failed_grasp_mm": 15.0, "avoid_memory": 4, "in_hand_look": True,
                              "place_search_mm": 2.8, "reject_mismatch_pct": 4.0, "reject_height_mm": 3.0,
                              "grasp_retries": 2}


def test_a_profile_speaks_mm_and_percent_and_configures_policy_and_env_in_metres():
    full = load_profile("full")
    policy = full.policy_kwargs()
    assert policy["avoid_failed_grasp"] == pytest.approx(0.015) and policy["goal_prior"] == pytest.approx(0.02)
    assert policy["avoid_memory"] == 4 and policy["align_candidates"] == 8 and policy["align_place"] is True
    assert "num_proposals" not in policy and "rerank_top" not in policy  # the model's own until resolved
    env = full.env_kwargs()
    assert env == {"fine_images": 3, "in_hand_look": True, "place_search": pytest.approx(0.0028),
                   "reject_mismatch": pytest.approx(0.04), "reject_height": pytest.approx(0.003)}
    assert load_profile("paper").env_kwargs()["fine_images"] == 1  # nothing reads fine pictures
    assert Profile(goal_prior_mm=20).fine_images == 3  # the goal prior reads them without the alignment


def test_the_policy_built_from_a_profile_acts_as_it_says():
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

    nets = PickPlaceNets(NetConfig(width=0.25))
    policy = PickPlacePolicy.from_profile(nets, load_profile("full", ["profile.proposals=6"]), rotations=3)
    assert (policy.align_place, policy.align_candidates, policy.num_proposals) == (True, 8, 6)
    assert policy.avoid_failed_grasp == pytest.approx(0.015) and policy.goal_prior == pytest.approx(0.02)
    assert policy.angles.numel() == 3  # the keywords beside the profile
    # the keywords win over the profile; the old keywords still work alone
    assert PickPlacePolicy.from_profile(nets, "full", rotations=3, align_candidates=2).align_candidates == 2
    assert PickPlacePolicy(nets, options=PolicyOptions(rotations=3, align_place=True, goal_prior=0.02)).goal_prior == 0.02


@pytest.mark.parametrize("override,needle", [
    ("profile.goal_prior_mm=-1", "profile.goal_prior_mm=-1 is not a distance in 0..100 mm. Fix: write profile.goal_prior_mm=0"),
    ("profile.align_candidates=0", "profile.align_candidates=0 is below 1. Fix:"),
    ("profile.align_turn_deg=200", "profile.align_turn_deg=200 is not a half width in 0..180°"),
    ("profile.place_search_mm=2.8", "profile.place_search_mm=2.8 needs profile.align_place=true"),
    ("profile.reject_height_mm=3", "profile.reject_height_mm=3 needs profile.in_hand_look=true"),
    ("profile.reject_mismatch_pct=100", "not a percentage in 0..100"),
    ("profile.selection=best", "profile.selection=best is not a selection. Fix: write profile.selection=greedy"),
    ("profile.proposals=0", "profile.proposals=0 is below 1"),
    ("profile.align_place=maybe", "'profile.align_place' must be bool, got 'maybe'"),
    ("profile.goal_prior=20", "unknown profile field 'profile.goal_prior'. Fix: known fields: name, proposals"),
    ("profile.align.place=1", "override 'align.place' is not a profile field"),
    ("goal_prior_mm", "is not of the form profile.FIELD=VALUE"),
])
def test_a_bad_field_is_one_line_naming_the_field_and_the_fix(override, needle):
    with pytest.raises(UserError) as e:
        load_profile("paper", [override])
    assert needle in str(e.value) and "\n" not in str(e.value) and "Fix:" in str(e.value)


def test_overrides_take_yaml_values_with_or_without_the_prefix_and_empty_means_the_models():
    p = load_profile("full", ["goal_prior_mm=25", "profile.in_hand_look=false", "reject_mismatch_pct=0",
                              "reject_height_mm=0", "profile.proposals=50"])
    assert p.name == "full" and p.goal_prior_mm == 25.0 and p.in_hand_look is False and p.proposals == 50
    assert load_profile(p, ["proposals="]).proposals is None


def test_a_users_yaml_file_is_a_profile_and_may_start_from_a_named_one(tmp_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text("base: full\ngoal_prior_mm: 25\nin_hand_look: false\nreject_mismatch_pct: 0\nreject_height_mm: 0\n")
    p = load_profile(str(mine), ["profile.avoid_memory=2"])
    assert p.name == "mine" and p.goal_prior_mm == 25 and p.align_candidates == 8 and p.avoid_memory == 2
    assert not p.in_hand_look and p.place_search_mm == 2.8
    plain = tmp_path / "plain.yaml"
    plain.write_text("align_place: true\n")
    assert load_profile(str(plain)).changes() == {"align_place": True}  # over the paper's cell
    loop = tmp_path / "loop.yaml"
    loop.write_text("base: " + str(loop) + "\n")
    with pytest.raises(UserError, match="go round in a circle"):
        load_profile(str(loop))
    bad = tmp_path / "bad.yaml"
    bad.write_text("in_hand_look: true\nreject_height_mm: 300\n")
    with pytest.raises(UserError, match="profile.reject_height_mm=300 is not a height in 0..100 mm"):
        load_profile(str(bad))


def test_resolving_against_a_model_fills_the_models_own_fields_and_checks_the_window_match_nn():
    recipe = {"policy": {"proposals": 50, "place_rotations": 81, "rerank_top": 200, "rerank_merge_weight": 1.0}}
    p = load_profile("aligned").resolve(recipe, window_match=True)
    assert (p.proposals, p.place_rotations, p.rerank_top, p.rerank_merge_weight) == (50, 81, 200, 1.0)
    assert load_profile("aligned", ["rerank_top=0"]).resolve(recipe).rerank_top == 0  # a profile's value wins
    with pytest.raises(UserError, match="profile.rerank_top=200: the model has no Window Match NN"):
        load_profile("aligned").resolve(recipe, window_match=False)
    assert load_profile("paper").resolve(recipe, window_match=False).rerank_top == 0  # the paper's nets need none
    assert load_profile("paper").resolve({}).proposals == 200  # a recipe without the field: the paper's


def test_a_model_file_carries_its_default_profile_and_an_old_one_acts_with_its_recipe(tmp_path):
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.nets.model_io import load_model, save_model

    nets = PickPlaceNets(NetConfig(width=0.25))
    carried = load_model(save_model(tmp_path / "a.pt", nets, recipe={}, profile="full"))
    assert model_profile(carried) == load_profile("full")
    old = load_model(save_model(tmp_path / "b.pt", nets, recipe={"policy": {"align_place": True, "align_candidates": 4}}))
    assert old.profile is None and model_profile(old).changes() == {"align_place": True, "align_candidates": 4}
    assert model_profile(old).name == "recipe" and recipe_profile({}).changes() == {}
    named = load_model(save_model(tmp_path / "c.pt", nets, recipe={"profile": "aligned"}))
    assert model_profile(named).name == "aligned"  # a training run's model: its recipe's profile field
    with pytest.raises(UserError, match="unknown profile"):
        save_model(tmp_path / "d.pt", nets, recipe={}, profile="fastest")


def test_the_shipped_models_carry_the_manifests_profiles():
    from torchrl_pp.eval.suite import resolve_profile
    from torchrl_pp.nets.model_io import load_model

    general = load_model(ROOT / "models" / "general.pt")
    assert model_profile(general) == load_profile("full")
    resolved = resolve_profile(general)  # no flags: the full profile with the model's re-ranking
    assert resolved.name == "full" and resolved.rerank_top == 200 and resolved.proposals == 200
    assert resolve_profile(general, "paper").changes() == {  # the paper's nets alone: no Window Match NN (ours)
        "proposals": 200, "place_rotations": 0, "rerank_top": 0, "rerank_merge_weight": 1.0}
    assert resolve_profile(general, "aligned").rerank_top == 200  # ours: the model's re-ranking again
    assert model_profile(load_model(ROOT / "models" / "screws.pt")) == load_profile("aligned")


def test_the_manifest_lists_every_shipped_model_with_its_size_sha256_recipe_profile_and_figures():
    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.nets.model_manifest import MANIFEST_FIELDS, check_files, load_manifest

    models = load_manifest(ROOT / "models" / "manifest.yaml")
    assert [m["file"] for m in models] == ["general.pt", "screws.pt"]  # the general model first
    assert {m["file"] for m in models} == {p.name for p in (ROOT / "models").glob("*.pt")}
    for m in check_files(models):
        assert set(MANIFEST_FIELDS) <= set(m)
        assert m["ok"], (m["file"], m.get("problem"))  # the file's size and sha256 are the manifest's
        assert m["profile"] in profile_names()
        recipe = ROOT / m["recipe"]
        assert recipe.parent.name == "recipes" and load_recipe(recipe.stem).profile == m["profile"]
        assert m["figures"] and all((ROOT / f["report"]).is_file() and f["value"] for f in m["figures"])
        # each figure is read from the results folder whose report it names (scripts/make_results.py table)
        assert all(f["report"].startswith(f"docs/results/{f['results']}/") for f in m["figures"])


def test_a_changed_model_file_does_not_pass_the_manifests_check(tmp_path):
    from torchrl_pp.nets.model_manifest import check_files, file_sha256

    f = tmp_path / "m.pt"
    f.write_bytes(b"weights")
    entry = {"file": "m.pt", "path": str(f), "size_bytes": 7, "sha256": file_sha256(f)}
    assert check_files([entry])[0]["ok"]
    f.write_bytes(b"weightz")
    assert check_files([entry])[0]["problem"] == "sha256 differs from the manifest's"
    f.write_bytes(b"more weights")
    assert "size 12 bytes" in check_files([entry])[0]["problem"]


def test_models_command_prints_the_manifest_and_json(capsys):
    from torchrl_pp.cli.commands import main

    assert main(["models"]) == 0
    text = capsys.readouterr().out
    assert "models/general.pt" in text and "profile: full" in text and "ok)" in text and "recipes/general.yaml" in text
    assert main(["models", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["file"] for r in rows] == ["general.pt", "screws.pt"] and all(r["ok"] and len(r["sha256"]) == 64 for r in rows)
    assert rows[1]["profile"] == "aligned" and "°" in rows[0]["figures"][0]["value"]


def test_recipes_command_gives_each_recipe_a_purpose_and_a_time(capsys):
    from torchrl_pp.cli.commands import main
    from torchrl_pp.config.recipe import recipe_names, recipe_summaries

    rows = {r["name"]: r for r in recipe_summaries()}
    assert set(rows) == set(recipe_names()) >= {"quickstart", "general", "screws", "paper", "paper_fullbin"}
    for r in rows.values():
        assert len(r["purpose"]) > 20 and r["time"], r
    assert rows["quickstart"]["time"].startswith("about") and "min" in rows["general"]["time"]
    assert main(["recipes"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in rows) and out.count("time: ") == len(rows)


def _help(*args) -> str:
    return subprocess.run([sys.executable, "-m", "torchrl_pp", *args, "--help"], capture_output=True, text=True,
                          timeout=120, cwd=ROOT).stdout


def test_train_recipe_help_shows_that_recipes_values_and_eval_help_each_profiles_time():
    quick = _help("train", "quickstart")
    assert "with the values of the recipe 'quickstart'" in quick
    assert "policy.rotations (int, 9; default 37)" in quick and "policy.proposals (int, 50; default 200)" in quick
    assert "policy.rotations (int, default 37)" in _help("train")  # no recipe: the defaults
    ev = _help("eval")
    for name in ("paper", "aligned", "full"):
        line = next(line for line in ev.splitlines() if line.strip().startswith(f"{name}:"))
        suite = ev.splitlines()[ev.splitlines().index(line) + 1]
        assert "suite: about" in suite, suite
    assert "profile.goal_prior_mm (float, default 0.0)" in ev and "--align-place" not in ev


def test_every_old_flag_names_its_profile_field():
    for flag, fix in LEGACY_FLAGS.items():
        err = legacy_flag_error(["MODEL", flag, "3"])
        assert err is not None and flag in str(err) and fix in str(err)
        field = fix.split("=")[0].removeprefix("profile.")
        assert field in Profile.__dataclass_fields__, fix
    assert legacy_flag_error(["--quick", "profile.goal_prior_mm=3"]) is None


def test_the_profile_files_are_documented():
    from torchrl_pp.config.profile import PROFILE_DIR, profile_summaries

    for s in profile_summaries():
        assert s["purpose"] and s["suite"].startswith("about"), s
        assert yaml.safe_load((PROFILE_DIR / f"{s['name']}.yaml").read_text())["name"] == s["name"]
