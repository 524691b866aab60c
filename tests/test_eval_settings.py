"""The evaluation suite's settings object: every bad value is one line naming the problem and the fix, raised when
the object is made (before a model loads); the CLI's flags build the same object; the suite's entry points stay
within the project's signature size. No simulator: objects stay unset here."""
import dataclasses
import doctest
import inspect

import pytest

from torchrl_pp.errors import UserError
from torchrl_pp.eval import settings as settings_module
from torchrl_pp.eval.settings import EXPERIMENTS, FULL_COUNTS, QUICK_COUNTS, SuiteSettings


@pytest.mark.parametrize("changes,needle", [
    ({"experiments": ["placement", "dancing"]}, "unknown experiment(s) ['dancing']"),
    ({"proposal_seed": "x"}, "proposal_seed 'x' is not a choice"),
    ({"clutter_cap": 1}, "--clutter-cap 1 leaves no clutter"),
    ({"isolation": False, "clutter": False}, "--no-isolation with --no-clutter leaves no setting"),
    ({"counts": {"dancing": 3}}, "counts names 'dancing', which is no experiment"),
    ({"counts": {"selection": 0}}, "counts selection=0 is not a count"),
    ({"counts": {"selection": "many"}}, "counts selection='many' is not a count"),
    ({"episodes": -1}, "episodes -1 is below 0"),
    ({"threads": -2}, "threads -2 is below 0"),
    ({"pictures": -1}, "pictures -1 is below 0"),
])
def test_each_bad_setting_is_a_one_line_user_error_with_a_fix(changes, needle):
    with pytest.raises(UserError) as err:
        SuiteSettings(**changes)
    assert needle in str(err.value) and "Fix: " in str(err.value) and "\n" not in str(err.value)
    assert err.value.problem and err.value.fix
    with pytest.raises(UserError, match="Fix: "):  # a changed copy is checked again
        SuiteSettings().replace(**changes)


def test_settings_are_frozen_normalised_and_resolve_the_counts():
    s = SuiteSettings(experiments=["selection", "placement"], counts={"sequence": 2, "selection": 4}, clutter=None)
    assert s.experiments == ("selection", "placement") and s.clutter is True
    assert s.counts == (("selection", 4), ("sequence", 2))  # pairs in EXPERIMENTS order: hashable
    assert hash(s) == hash(SuiteSettings(experiments=("selection", "placement"), counts=s.counts))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3
    assert SuiteSettings().experiments == EXPERIMENTS and SuiteSettings().episode_counts() == FULL_COUNTS
    assert SuiteSettings(experiments=None).experiments == EXPERIMENTS
    quick = SuiteSettings(quick=True, episodes=5, counts={"selection": 3})
    assert quick.episode_counts() == {**QUICK_COUNTS, "placement": 1, "selection": 3}  # quick caps placement at 1
    assert SuiteSettings(episodes=12).episode_counts()["placement"] == 12
    assert SuiteSettings(episodes=0).episode_counts()["placement"] == 30  # 0: the default, as before
    assert SuiteSettings(quick=True).run_options() == {"clutter_cap": 8, "multistep_objects": 3, "budget": 2.0,
                                                        "attempts": 1}
    assert SuiteSettings(clutter_cap=3).run_options()["clutter_cap"] == 3
    assert SuiteSettings(isolation=False).scene_settings == ("clutter",)
    assert SuiteSettings(clutter=False).scene_settings == ("isolation",)


def test_the_cli_flags_build_the_settings_and_bad_ones_fail_before_the_model_loads(tmp_path, capsys):
    from torchrl_pp.cli.commands import build_parser, main
    from torchrl_pp.eval.suite import split_overrides

    args = build_parser().parse_args(["eval", "m.pt", "--quick", "--only", "insertion", "placement",
                                      "profile.align_place=true", "--counts", "insertion=3", "--seed", "5",
                                      "--no-noise", "--no-isolation", "--clutter-cap", "4", "--no-baselines",
                                      "--threads", "2", "--proposal-seed", "run", "--out", str(tmp_path), "--no-progress"])
    assert split_overrides(args) == ["profile.align_place=true"]
    s = SuiteSettings.from_args(args)
    assert s == SuiteSettings(experiments=("insertion", "placement"), quick=True, counts={"insertion": 3}, seed=5,
                              noise=False, isolation=False, clutter_cap=4, baselines=False, threads=2,
                              proposal_seed="run", out_dir=str(tmp_path), progress=False)
    default = SuiteSettings.from_args(build_parser().parse_args(["eval", "m.pt"]))
    assert default == SuiteSettings(progress=True)  # the CLI shows bars; a library call is quiet
    # a bad setting is the settings' error, though the model does not exist: checked first, nothing written
    assert main(["eval", str(tmp_path / "missing.pt"), "--no-isolation", "--no-clutter"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--no-isolation with --no-clutter" in err and "Fix:" in err
    assert main(["eval", str(tmp_path / "missing.pt"), "--clutter-cap", "1"]) == 2
    assert "--clutter-cap 1 leaves no clutter" in capsys.readouterr().err


def test_the_suites_entry_points_take_the_model_the_profile_and_the_settings():
    from torchrl_pp.eval import suite

    params = list(inspect.signature(suite.evaluate_model).parameters)
    assert params[:3] == ["model_path", "profile", "settings"] and len(params) <= 8
    assert list(inspect.signature(suite._evaluate).parameters)[:3] == ["loaded", "prof", "settings"]
    for fn in (suite.evaluate_model, suite._evaluate, suite._prepare, suite._run_experiments):
        assert len(inspect.signature(fn).parameters) <= 15
        assert len(inspect.getsource(fn).splitlines()) <= 80, fn.__name__


def test_the_settings_docstrings_examples_run():
    finder, runner = doctest.DocTestFinder(), doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for t in finder.find(settings_module, globs=dict(vars(settings_module))):
        runner.run(t)
    assert runner.failures == 0 and runner.tries >= 8


def test_baselines_may_be_named_and_an_unknown_one_is_a_one_line_error():
    from torchrl_pp.eval.common import make_systems
    from torchrl_pp.nets import NetConfig, PickPlaceNets

    assert SuiteSettings(baselines=["separated"]).baselines == ("separated",)
    assert SuiteSettings(baselines=True).baselines is True and SuiteSettings(baselines=False).baselines is False
    with pytest.raises(UserError, match=r"unknown baseline\(s\) \['template'\]"):
        SuiteSettings(baselines=("template",))
    nets = PickPlaceNets(NetConfig(width=0.25))
    names = {b: [s.name for s in make_systems(nets, rotations=3, proposals=4, seed=0, baselines=b)]
             for b in (True, False, ("separated",), ("oracle", "random"))}
    assert names == {True: ["default", "separated", "random", "oracle"], False: ["default"],
                     ("separated",): ["default", "separated"], ("oracle", "random"): ["default", "random", "oracle"]}
