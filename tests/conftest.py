"""Test tiers and the fixtures several test files share.

Every test lands in exactly one of three tiers, each a pytest marker and each runnable alone:

- ``fast``: no SAPIEN and no training run: nets, inference, losses, samples, buffers, recipes, the
  CLI's errors, reports, the paper's fixed numbers (``test_paper_spec.py``). Under a minute on two
  cores (``OMP_NUM_THREADS=1``, one process). Under ``-m fast`` the files without a fast test are not
  imported and SAPIEN's import is refused, so a fast test that reaches the simulator fails and names
  this file.
- ``sim``: the SAPIEN cell: the env, the oracle, the evaluation suite, the scripts that render scenes.
- ``e2e``: end to end: training runs (``torchrl-pp train`` in a process of its own, resumes,
  collector processes, the README's composed loop, the learning check) and the wheel's layout.

Commands::

    pytest -m fast tests    # the quick check before a commit
    pytest -m sim tests
    pytest -m e2e tests
    pytest tests            # every tier

A test keeps a tier marker it carries (``@pytest.mark.sim``, or ``pytestmark`` in its file); otherwise
its file's tier in :data:`MODULE_TIERS` applies, a test named in :data:`TEST_TIERS` takes the tier
given there, and a file named in neither is fast.
"""
from __future__ import annotations

import importlib.abc
import sys
from pathlib import Path

import pytest

TIERS = {
    "fast": "no SAPIEN, no training run (about a minute on two cores)",
    "sim": "needs the SAPIEN simulator",
    "e2e": "end to end: training runs and the installed package",
}

# A file's tier where it is not fast.
MODULE_TIERS = {
    "test_env_cell": "sim",
    "test_env_objects": "sim",        # imports torchrl_pp.envs, hence SAPIEN
    "test_env_pick_place": "sim",
    "test_in_hand_alignment": "sim",  # the look under the hand lives in envs/, whose package imports SAPIEN
    "test_curriculum_env": "sim",
    "test_evaluate": "sim",
    "test_eval_progress": "sim",
    "test_sample_defects": "sim",
    "test_collectors": "e2e",
    "test_learning_check": "e2e",     # trains the nets on synthetic samples until they rank
    "test_tracking": "e2e",
    "test_train_resume": "e2e",
}

# Tests whose tier is not their file's, by name (parameters left off).
TEST_TIERS = {
    "test_config_cli": {"test_cli_object_folder_errors": "sim"},
    "test_diagnostics": {"test_pose_sensitivity_half_turns_score_only_objects_without_symmetry": "sim"},
    "test_eval_progress": {"test_progress_none_follows_tqdm_a_bar_only_on_a_terminal": "fast"},
    "test_evaluate": {
        "test_template_matching_finds_known_object_in_synthetic_image": "fast",
        "test_selection_success_logic": "fast",
        "test_insertion_counts_each_actions_outcome_and_the_papers_success": "fast",
        "test_goal_matches_count_the_objects_pixels_not_its_neighbours": "fast",
    },
    "test_packaging": {"test_wheel_layout": "e2e"},
    "test_place_alignment": {"test_alignment_corrects_a_turned_place_in_the_cell": "sim"},
    "test_readme": {"test_composing_example_runs": "e2e"},
}


def tier_of(module: str, name: str) -> str:
    """The tier of test ``name`` (without parameters) of file ``module`` (without ``.py``) by the tables.

    Examples:
        >>> tier_of("test_nets", "test_window_shapes_any_batch"), tier_of("test_env_cell", "test_bins")
        ('fast', 'sim')
        >>> tier_of("test_evaluate", "test_selection_success_logic")
        'fast'
    """
    return TEST_TIERS.get(module, {}).get(name, MODULE_TIERS.get(module, "fast"))


def _fast_only(config) -> bool:
    return (config.getoption("markexpr", "") or "").strip() == "fast"


class SapienInFastTier(RuntimeError):
    """Raised by ``import sapien`` under ``-m fast``: not an ImportError, so no skip or fallback hides it."""


class _RefuseSapien(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "sapien" or name.startswith("sapien."):
            raise SapienInFastTier(
                "the fast tier runs without SAPIEN; a test that needs the simulator is a sim test: "
                "name it in TEST_TIERS of tests/conftest.py or mark it @pytest.mark.sim")
        return None


def pytest_configure(config):
    for name, doc in TIERS.items():
        config.addinivalue_line("markers", f"{name}: {doc} (tests/conftest.py)")
    if _fast_only(config) and "sapien" not in sys.modules:
        sys.meta_path.insert(0, _RefuseSapien())


class _NoFastTests(pytest.Module):
    """A file with no fast test, under ``-m fast``: not imported (it may import SAPIEN), nothing collected."""

    def collect(self):
        return []


@pytest.hookimpl(tryfirst=True)
def pytest_pycollect_makemodule(module_path: Path, parent):
    module = module_path.stem
    if (_fast_only(parent.config) and MODULE_TIERS.get(module, "fast") != "fast"
            and "fast" not in TEST_TIERS.get(module, {}).values()):
        return _NoFastTests.from_parent(parent, path=module_path)
    return None


def pytest_collection_modifyitems(config, items):
    for item in items:
        marked = {m.name for m in item.iter_markers() if m.name in TIERS}
        if len(marked) > 1:
            raise pytest.UsageError(f"{item.nodeid} is marked {' and '.join(sorted(marked))}: one tier per test")
        if not marked:
            module = item.path.stem
            name = getattr(item, "originalname", None) or item.name.split("[")[0]
            item.add_marker(getattr(pytest.mark, tier_of(module, name)))


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory):
    """An untrained tiny model file (plumbing, not performance): width 0.25, 3 rotations, N = 8, primitives.

    Its weights are drawn from seed 0, whatever ran before, and the global random state is left as it was.
    """
    import torch

    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.nets.model_io import save_model

    path = tmp_path_factory.mktemp("model") / "model.pt"
    recipe = {"policy": {"rotations": 3, "proposals": 8, "width": 0.25}, "env": {"object_set": "primitives"}}
    with torch.random.fork_rng():
        torch.manual_seed(0)
        nets = PickPlaceNets(NetConfig(width=0.25))
    save_model(path, nets, recipe=recipe)
    return path
