"""Recipes, overrides and the command line's one-line errors."""
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from torchrl_pp.config.recipe import config_from_dict, help_lines, load_recipe, recipe_names
from torchrl_pp.errors import UserError


def test_every_shipped_recipe_loads():
    names = recipe_names()
    assert {"quickstart", "paper", "screws"} <= set(names)
    for name in names:
        cfg = load_recipe(name)
        assert cfg.collect.total_actions > 0
        assert cfg.stages()


def test_documented_experiment_recipes_load_and_match_their_models():
    from pathlib import Path

    from torchrl_pp.training.trainer import initial_weights

    paths = sorted((Path(__file__).parent.parent / "docs" / "experiments").glob("*.yaml"))
    assert paths
    for path in paths:
        cfg = load_recipe(str(path))
        assert cfg.collect.total_actions > 0 and cfg.stages()
        if cfg.train.init_model and not Path(cfg.train.init_model).exists():
            continue  # a model that left the tree (git history keeps it): the experiment's record, not a recipe to run
        initial_weights(cfg)  # a UserError if its init_model has other nets (run from the repo root)


def test_a_paper_model_trains_on_with_a_wider_merge_input_but_not_another_embedding(tmp_path):
    from torchrl_pp.nets import PickPlaceNets
    from torchrl_pp.nets.model_io import save_model
    from torchrl_pp.training.trainer import initial_weights, net_config

    cfg = load_recipe("quickstart")
    model = str(save_model(tmp_path / "quickstart.pt", PickPlaceNets(net_config(cfg)), recipe=cfg.to_dict()))
    weights = initial_weights(load_recipe("quickstart", [f"train.init_model={model}", "policy.merge_input=concat"]))
    assert weights["merge.mlp.0.weight"].shape[1] == 48  # MergeNet widens it as it loads
    with pytest.raises(UserError, match="embedding_size 48 .recipe: 32."):
        initial_weights(load_recipe("quickstart", [f"train.init_model={model}", "policy.embedding=32"]))


def test_overrides_are_typed_and_nested():
    cfg = load_recipe("quickstart", ["train.lr=1e-3", "collect.total_actions=7", "env.noise=false", "run.name=x"])
    assert cfg.train.lr == pytest.approx(1e-3) and isinstance(cfg.train.lr, float)
    assert cfg.collect.total_actions == 7 and cfg.env.noise is False and cfg.run.name == "x"


def test_round_trip_through_dict():
    cfg = load_recipe("paper")
    again = config_from_dict(cfg.to_dict())
    assert again == cfg


@pytest.mark.parametrize("override,needle", [
    ("foo.bar=1", "unknown key 'foo'"),
    ("train.nope=1", "unknown key 'train.nope'"),
    ("train.lr=abc", "'train.lr' must be float"),
    ("collect.total_actions=1.5", "'collect.total_actions' must be int"),
    ("noequals", "not of the form key=value"),
    ("checkpoint.keep_models_at=[0]", "keep_models_at holds \\[0\\], not positive action counts"),
    ("exploration.bootstrap_grasp_spread=1.5", "bootstrap_grasp_spread=1.5 is not a share in \\[0, 1\\]"),
    ("env.respawn_every=-1", "env.respawn_every must be >= 0"),
    ("curriculum=[{num_objects: [25, 6]}]", "must be a count 0..100 or \\[low, high\\] with low <= high, got \\[25, 6\\]"),
    ("curriculum=[{num_objects: many}]", "'curriculum\\[\\].num_objects' must be int or list, got 'many'"),
])
def test_bad_overrides_name_the_problem(override, needle):
    with pytest.raises(UserError, match=needle):
        load_recipe("quickstart", [override])


def test_user_recipe_file_by_path(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("collect:\n  total_actions: 12\ncurriculum:\n  - {until_actions: 0, num_objects: 2}\n")
    cfg = load_recipe(str(p))
    assert cfg.collect.total_actions == 12 and cfg.stages()[0].num_objects == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("curriculum:\n  - {until: 3}\n")
    with pytest.raises(UserError, match="unknown key 'curriculum\\[\\].until'"):
        load_recipe(str(bad))


def test_help_lists_every_field_with_a_doc():
    lines = help_lines()
    assert any(l.strip().startswith("train.lr (float") for l in lines)
    assert all(l.split(": ", 1)[1].strip() for l in lines if ": " in l)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "torchrl_pp", *args], capture_output=True, text=True, timeout=120)


def _cli_batch(argvs: list) -> list:
    """Each command line's exit status, stdout and stderr, run in one process (tests/cli_batch.py)."""
    r = subprocess.run([sys.executable, str(Path(__file__).with_name("cli_batch.py"))], input=json.dumps(argvs),
                       capture_output=True, text=True, timeout=60 + 30 * len(argvs))
    assert r.returncode == 0, r.stderr
    return [SimpleNamespace(**x) for x in json.loads(r.stdout)]


def _assert_one_line_error(r, needle, *, fix=True):
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(err) == 1 and needle in err[0], err
    assert not fix or "Fix:" in err[0], err


CLI_ERRORS = [
    (["train", "no_such_recipe"], "unknown recipe 'no_such_recipe'"),
    (["train", "quickstart", "train.batch_size=big"], "'train.batch_size' must be int"),
    (["resume", "/nonexistent/run"], "run folder"),
    (["eval", "TINY", "--counts", "selection=many"], "--counts item 'selection=many'"),
    (["eval", "TINY", "--counts", "dancing=3"], "--counts item 'dancing=3'"),
    (["train", "quickstart", "train.jiggle_mode=[0.002, 0.002]", "--run-dir", "/nonexistent/x"], "three components"),
    (["train", "quickstart", "train.jiggle_turn_only=2", "--run-dir", "/nonexistent/x"], "turn_only must be a share"),
    (["train", "quickstart", "train.half_turn=1.5", "--run-dir", "/nonexistent/x"], "half_turn must be a share"),
    (["train", "quickstart", "train.grasp_jiggle_flip=-1", "--run-dir", "/nonexistent/x"], "flip must be a share"),
    (["train", "quickstart", "train.offline_half_turn=2", "--run-dir", "/nonexistent/x"], "offline_half_turn must be a share"),
    (["train", "quickstart", "policy.place_rotations=-3"], "policy.place_rotations must be >= 0"),
    (["train", "quickstart", "policy.merge_input=sum"], "policy.merge_input 'sum' is not one of"),
    (["train", "quickstart", "policy.rerank_top=50"], "policy.rerank_top=50 needs a count >= 0 and, above 0, policy.window_match=true"),
    (["eval", "TINY", "profile.rerank_top=20"], "profile.rerank_top=20: the model has no Window Match NN"),
    (["train", "quickstart", "policy.align_fine=0"], "policy.align_fine=0 is not a factor >= 1"),
    (["eval", "TINY", "--profile", "aligned", "profile.align_fine=0"], "profile.align_fine=0 is not a factor in 1..8"),
    (["train", "quickstart", "policy.align_candidates=0"], "policy.align_candidates=0 tries no grasp"),
    (["eval", "TINY", "profile.align_place=true", "profile.align_candidates=0"], "profile.align_candidates=0 is below 1"),
    (["infer", "TINY", "--grasp", "a.npy", "--place", "a.npy", "--goal", "a.npy", "profile.align_place=true",
      "profile.align_candidates=0"], "profile.align_candidates=0 is below 1"),
    (["infer", "TINY", "--grasp", "a.npy", "--place", "a.npy", "--goal", "a.npy", "profile.rerank_top=-2"],
     "profile.rerank_top=-2 is below 0"),
    (["eval", "TINY", "--align-place", "--align-candidates", "8"], "--align-place is a profile field now"),
    (["eval", "TINY", "--goal-prior", "20"], "write profile.goal_prior_mm=MM"),
    (["infer", "TINY", "--grasp", "a.npy", "--place", "a.npy", "--goal", "a.npy", "--selection", "sample"],
     "write profile.selection=NAME"),
    (["eval", "TINY", "--profile", "fastest"], "unknown profile 'fastest'"),
    (["eval", "TINY", "--profile", "/nonexistent/p.yaml"], "profile file '/nonexistent/p.yaml' does not exist"),
    (["eval", "TINY", "profile.goal_prior=20"], "unknown profile field 'profile.goal_prior'"),
    (["eval", "TINY", "--only", "placement", "profile.reject_height_mm=3"], "needs profile.in_hand_look=true"),
    (["eval", "TINY", "profile.align_place=maybe"], "'profile.align_place' must be bool"),
    (["train", "quickstart", "profile=fastest"], "unknown profile 'fastest'"),
    (["train", "quickstart", "train.ema_decay=1.5", "--run-dir", "/nonexistent/x"], "train.ema_decay must be in [0, 1)"),
    (["train", "quickstart", "checkpoint.offline_select_every=100", "--run-dir", "/nonexistent/x"],
     "checkpoint.offline_select_every needs placements to score"),
    (["train", "quickstart", "checkpoint.select_placements=2", "checkpoint.offline_select_every=150",
      "--run-dir", "/nonexistent/x"], "is not a multiple of train.offline_checkpoint_every=100"),
    (["train", "quickstart", "train.offline_sample_mix={turn_jigle: 1}", "--run-dir", "/nonexistent/x"],
     "bad train.offline_sample_mix: unknown sample type 'turn_jigle'"),
    (["train", "quickstart", "train.init_model=models/general.pt", "--run-dir", "/nonexistent/x"], "has other nets: width 1.0 (recipe: 0.5)"),
    (["train", "quickstart", "train.init_model=/nonexistent/m.pt", "--run-dir", "/nonexistent/x"], "'/nonexistent/m.pt' does not exist"),
    (["train", "quickstart", "train.offline_nets=[match, hand]", "--run-dir", "/nonexistent/x"],
     "train.offline_nets names unknown nets ['hand']"),
    (["train", "quickstart", "train.offline_nets=[match]", "--run-dir", "/nonexistent/x"],
     "train.offline_nets has match, but the recipe's nets have no Window Match NN"),
    (["train", "quickstart", "train.offline_from=models/general.pt", "--run-dir", "/nonexistent/x"],
     "train.offline_from 'models/general.pt' has other nets: width 1.0 (recipe: 0.5)"),
]


@pytest.fixture(scope="module")
def cli_error_runs(tmp_path_factory):
    """Every command line of CLI_ERRORS, run once in one process; ``TINY`` is an untrained tiny model file."""
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.nets.model_io import save_model

    tiny = str(save_model(tmp_path_factory.mktemp("model") / "tiny.pt", PickPlaceNets(NetConfig(width=0.25)),
                          recipe={"policy": {"rotations": 3, "proposals": 4}}))
    runs = _cli_batch([[tiny if w == "TINY" else w for w in a] for a, _ in CLI_ERRORS])
    return dict(zip((tuple(a) for a, _ in CLI_ERRORS), runs))


@pytest.mark.parametrize("args,needle", CLI_ERRORS)
def test_cli_errors_are_one_line_without_traceback(cli_error_runs, args, needle):
    _assert_one_line_error(cli_error_runs[tuple(args)], needle)


def test_cli_error_in_its_own_process_is_one_line():
    """The same through the real entry point, once: the batch above shares one interpreter."""
    _assert_one_line_error(_cli("train", "quickstart", "train.batch_size=big"), "'train.batch_size' must be int")


def test_cli_help_lists_options():
    r = _cli("train", "--help")
    assert r.returncode == 0
    assert "collect.total_actions" in r.stdout and "quickstart" in r.stdout


def test_cli_object_folder_errors(tmp_path):
    pytest.importorskip("sapien")
    empty = tmp_path / "empty"
    empty.mkdir()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.obj").write_text("this is not a mesh\n")
    cases = ((empty, "holds no"), (bad, "x.obj"))
    runs = _cli_batch([["demo", "--objects", str(folder), "--out", str(tmp_path / "out")] for folder, _ in cases])
    for r, (_, needle) in zip(runs, cases):
        _assert_one_line_error(r, needle)


def test_cli_infer_and_eval_input_errors(tmp_path):
    import numpy as np
    import torch

    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.nets.model_io import save_model

    model = save_model(tmp_path / "model.pt", PickPlaceNets(NetConfig(width=0.25)), recipe={"policy": {"rotations": 3, "proposals": 4}})
    good = tmp_path / "g.npy"
    np.save(good, np.zeros((110, 110), np.float32))
    wrong_shape = tmp_path / "s.npy"
    np.save(wrong_shape, np.zeros((64, 64), np.float32))
    wrong_dtype = tmp_path / "d.npy"
    np.save(wrong_dtype, np.zeros((110, 110), np.int32))
    fine = tmp_path / "f.npy"
    np.save(fine, np.zeros((330, 330), np.float32))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    stray_checkpoint = tmp_path / "checkpoint-000000000010"  # a TorchRL checkpoint outside a run folder
    stray_checkpoint.mkdir()
    (stray_checkpoint / "manifest.json").write_text("{}")
    cases = [
        (["infer", str(model), "--grasp", str(wrong_shape), "--place", str(good), "--goal", str(good)], "has shape (1, 64, 64)"),
        (["infer", str(model), "--grasp", str(good), "--place", str(wrong_dtype), "--goal", str(good)], "dtype int32"),
        (["infer", str(corrupt), "--grasp", str(good), "--place", str(good), "--goal", str(good)], "corrupt"),
        (["infer", str(tmp_path / "missing.pt"), "--grasp", str(good), "--place", str(good), "--goal", str(good)], "does not exist"),
        (["eval", str(tmp_path / "missing.pt"), "--quick"], "does not exist"),
        (["eval", str(stray_checkpoint), "--quick"], "is not inside a run folder"),
        (["infer", str(model), "--grasp", str(good), "--place", str(good), "--goal", str(good), "profile.align_place=true",
          "--fine-grasp", str(fine), "--fine-place", str(fine)], "--fine-goal is missing"),
        (["infer", str(model), "--grasp", str(good), "--place", str(good), "--goal", str(good), "--profile", "aligned",
          "--fine-grasp", str(fine), "--fine-place", str(fine), "--fine-goal", str(good)], "expected (1, F*110, F*110)"),
        (["infer", str(model), "--grasp", str(good), "--place", str(good), "--goal", str(good),
          "--fine-grasp", str(fine), "--fine-place", str(fine), "--fine-goal", str(fine)], "add profile.align_place=true"),
        (["infer", str(model), "--grasp", str(good), "--place", str(good), "--goal", str(good), "profile.goal_prior_mm=-5"],
         "profile.goal_prior_mm=-5 is not a distance"),
    ]
    ok = ["infer", str(model), "--grasp", str(good), "--place", str(good), "--goal", str(good), "--out", str(tmp_path / "i.png")]
    ok_fine = ok[:-1] + [str(tmp_path / "f.png"), "--profile", "aligned", "--fine-grasp", str(fine), "--fine-place", str(fine),
                         "--fine-goal", str(fine)]
    ok_prior = ok[:-1] + [str(tmp_path / "p.png"), "profile.goal_prior_mm=20", "--fine-grasp", str(fine), "--fine-place",
                          str(fine), "--fine-goal", str(fine)]  # the prior reads the fine pictures without the alignment
    *runs, r, r_fine, r_prior = _cli_batch([args for args, _ in cases] + [ok, ok_fine, ok_prior])
    for r_case, (_, needle) in zip(runs, cases):
        _assert_one_line_error(r_case, needle, fix=False)
    assert r.returncode == 0 and (tmp_path / "i.png").exists() and '"grasp"' in r.stdout
    assert r_fine.returncode == 0 and (tmp_path / "f.png").exists() and '"place"' in r_fine.stdout
    assert '"profile": "aligned (proposals=4, align_place=true, align_candidates=8)"' in r_fine.stdout
    assert '"profile": "recipe (proposals=4)"' in r.stdout  # the model carries none: its recipe's fields act
    assert r_prior.returncode == 0 and '"goal_match": null' in r_prior.stdout  # the goal adds nothing: no match


def test_a_run_folder_has_one_writer(tmp_path):
    from torchrl_pp.training.trainer import lock_run_dir

    held = lock_run_dir(tmp_path)
    with pytest.raises(UserError, match="in use by another process"):
        lock_run_dir(tmp_path)
    held.close()
    lock_run_dir(tmp_path).close()  # free again once the holder is gone


def test_a_run_folder_deleted_under_a_run_is_not_written(tmp_path):
    import shutil

    from torchrl_pp.training.trainer import holds_run_dir, lock_run_dir

    run = tmp_path / "run"
    run.mkdir()
    old = lock_run_dir(run)
    assert holds_run_dir(old, run)
    shutil.rmtree(run)  # deleted while the old process is still stopping...
    assert not holds_run_dir(old, run)
    run.mkdir()  # ...and a new run of the same name starts there
    new = lock_run_dir(run)
    assert holds_run_dir(new, run) and not holds_run_dir(old, run)
    old.close()
    new.close()


@pytest.mark.parametrize("argv", [
    ["resume", "--no-eval", "RUN", "train.lr=1e-4", "collect.total_actions=50"],
    ["resume", "RUN", "--no-eval", "train.lr=1e-4", "collect.total_actions=50"],
    ["resume", "RUN", "train.lr=1e-4", "--no-eval", "collect.total_actions=50"],
])
def test_cli_overrides_may_follow_options(monkeypatch, argv):
    from torchrl_pp.cli.commands import main
    import torchrl_pp.training.trainer as trainer

    seen = {}
    monkeypatch.setattr(trainer, "resume", lambda run_dir, overrides, evaluate: seen.update(
        run_dir=run_dir, overrides=overrides, evaluate=evaluate))
    main(argv)
    assert seen == {"run_dir": "RUN", "overrides": ["train.lr=1e-4", "collect.total_actions=50"], "evaluate": False}


def test_a_full_disk_is_a_one_line_error_and_other_failures_stay_tracebacks(monkeypatch, capsys):
    import errno

    from torchrl_pp.cli.commands import main
    import torchrl_pp.training.trainer as trainer

    def full(run_dir, overrides, evaluate):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(trainer, "resume", full)
    assert main(["resume", "RUN"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "disk is full" in err and "torchrl-pp resume" in err

    def broken(run_dir, overrides, evaluate):
        raise OSError(errno.EIO, "I/O error")

    monkeypatch.setattr(trainer, "resume", broken)
    with pytest.raises(OSError):
        main(["resume", "RUN"])


def test_cli_stray_option_is_still_an_error():
    from torchrl_pp.cli.commands import main

    with pytest.raises(SystemExit) as e:
        main(["resume", "RUN", "--bogus"])
    assert e.value.code == 2


def test_eval_counts_parse():
    from torchrl_pp.eval.suite import parse_counts

    assert parse_counts(["selection=20", "insertion=10"]) == {"selection": 20, "insertion": 10}
    assert parse_counts(None) == {}
    with pytest.raises(UserError):
        parse_counts(["insertion=0"])


def test_a_bad_resume_override_leaves_the_runs_config_as_it_was(tmp_path):
    import yaml

    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.errors import UserError
    from torchrl_pp.training.trainer import resume

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(load_recipe("quickstart").to_dict(), sort_keys=False))
    before = (run / "config.yaml").read_text()
    with pytest.raises(UserError, match="not a multiple of train.offline_checkpoint_every"):
        resume(run, overrides=["checkpoint.select_placements=2", "checkpoint.offline_select_every=150"], evaluate=False)
    assert (run / "config.yaml").read_text() == before  # the next resume without the override still works
