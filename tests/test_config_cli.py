"""Recipes, overrides and the command line's one-line errors."""
import subprocess
import sys

import pytest

from torchrl_pp.config import config_from_dict, help_lines, load_recipe, recipe_names
from torchrl_pp.errors import UserError


def test_every_shipped_recipe_loads():
    names = recipe_names()
    assert {"quickstart", "paper", "screws"} <= set(names)
    for name in names:
        cfg = load_recipe(name)
        assert cfg.collect.total_actions > 0
        assert cfg.stages()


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


@pytest.mark.parametrize("args,needle", [
    (["train", "no_such_recipe"], "unknown recipe 'no_such_recipe'"),
    (["train", "quickstart", "train.batch_size=big"], "'train.batch_size' must be int"),
    (["resume", "/nonexistent/run"], "run folder"),
])
def test_cli_errors_are_one_line_without_traceback(args, needle):
    r = _cli(*args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Fix:" in err[0]


def test_cli_help_lists_options():
    r = _cli("train", "--help")
    assert r.returncode == 0
    assert "collect.total_actions" in r.stdout and "quickstart" in r.stdout
