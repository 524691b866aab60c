"""The curriculum transform switches a real env to the next stage's object count."""
import pytest

pytest.importorskip("sapien")

from torchrl.envs import TransformedEnv  # noqa: E402

from torchrl_pp.envs import OraclePolicy, PickPlaceEnv  # noqa: E402
from torchrl_pp.training.curriculum import CurriculumTransform, Stage  # noqa: E402


def test_stage_boundary_resets_into_the_next_stage():
    env = TransformedEnv(PickPlaceEnv(num_objects=1, noise=False, seed=0),
                         CurriculumTransform([Stage(3, 1), Stage(0, 4)]))
    td = env.rollout(5, OraclePolicy(), break_when_any_done=False)
    truncated = td["next", "truncated"].reshape(-1).tolist()
    assert truncated == [False, False, True, False, False]  # the 3rd action ends stage 0
    assert len(env.base_env.object_poses()) == 4  # the reset built the 4-object scene


def test_the_stage_follows_the_runs_stored_actions_not_the_envs_steps(tmp_path):
    # a multi_async worker collects batches its learner never takes (and drops them): its own steps run ahead
    # of the run's stored actions, which are what the curriculum's boundaries count
    import pickle

    from torchrl_pp.training.curriculum import SharedActionCount

    stored = SharedActionCount(tmp_path / "count")
    seen_by_worker = pickle.loads(pickle.dumps(stored))  # as a collector process receives it: the same file
    env = TransformedEnv(PickPlaceEnv(num_objects=1, noise=False, seed=0),
                         CurriculumTransform([Stage(3, 1), Stage(0, 4)], share=0.5, run_actions=seen_by_worker))
    td = env.rollout(5, OraclePolicy(), break_when_any_done=False)
    assert not td["next", "truncated"].any()  # 5 steps of this env, none stored yet: still stage 0
    assert len(env.base_env.object_poses()) == 1
    stored.fill_(3)  # the learner stored the third action
    td = env.rollout(2, OraclePolicy(), break_when_any_done=False)
    assert td["next", "truncated"].reshape(-1).tolist() == [True, False]
    assert len(env.base_env.object_poses()) == 4


def test_a_stage_with_a_count_range_draws_the_count_at_each_reset(tmp_path):
    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.training.trainer import curriculum_stages

    recipe = tmp_path / "range.yaml"
    recipe.write_text("curriculum:\n  - {until_actions: 0, num_objects: [2, 4]}\n")
    stages = curriculum_stages(load_recipe(str(recipe)))
    assert stages[0].num_objects == (2, 4)
    env = TransformedEnv(PickPlaceEnv(num_objects=1, noise=False, seed=0), CurriculumTransform(stages))
    counts = set()
    for _ in range(8):
        env.reset()
        counts.add(len(env.base_env.object_poses()))
    assert counts <= {2, 3, 4} and len(counts) > 1
