"""The policy's options as objects: a bad one is a one-line UserError naming the field and the fix, the policy reads
them back read-only, a profile and a recipe build them, and the modules' examples run."""
import doctest
import inspect
import math

import pytest

from torchrl_pp.config.policy_options import PolicyOptions
from torchrl_pp.config.recipe import PolicyConfig
from torchrl_pp.errors import UserError
from torchrl_pp.nets import NetConfig, PickPlaceNets
from torchrl_pp.policy.inference import GeometryOptions, PickPlacePolicy, PolicyKeys


def one_line(err) -> str:
    text = str(err.value)
    assert "\n" not in text and " Fix: " in text, text
    return text


@pytest.mark.parametrize("bad,needle", [
    # the checks the old PickPlacePolicy keywords made
    (dict(align_turn_deg=200), "PolicyOptions.align_turn_deg=200 is not a half width in 0..180 degrees. Fix: write align_turn_deg=180"),
    (dict(align_candidates=0), "PolicyOptions.align_candidates=0 is below 1. Fix: write align_candidates=1"),
    (dict(avoid_failed_grasp=-1.0), "PolicyOptions.avoid_failed_grasp=-1 is not a distance >= 0 m. Fix: write avoid_failed_grasp=0"),
    (dict(avoid_memory=0), "PolicyOptions.avoid_memory=0 is below 1 (the failed grasps kept away from). Fix: write avoid_memory=1"),
    (dict(goal_prior=-0.01), "PolicyOptions.goal_prior=-0.01 is not a distance >= 0 m. Fix: write goal_prior=0"),
    (dict(goal_prior_matches=0), "PolicyOptions.goal_prior_matches=0 is below 1. Fix: write goal_prior_matches=3"),
    (dict(rerank_top=-1), "PolicyOptions.rerank_top=-1 is below 0. Fix: write rerank_top=0"),
    # and the ones the call or nothing made before
    (dict(selection="best"), "PolicyOptions.selection='best' is not a selection. Fix: write selection=greedy, sample or random"),
    (dict(num_proposals=0), "PolicyOptions.num_proposals=0 is below 1. Fix: write num_proposals=200"),
    (dict(rotations=0), "PolicyOptions.rotations=0 is below 1. Fix: write rotations=37"),
    (dict(alpha=math.nan), "PolicyOptions.alpha=nan is not a finite number. Fix: write alpha=6"),
    (dict(num_proposals="many"), "PolicyOptions.num_proposals='many' is not an int. Fix: write num_proposals=200"),
])
def test_a_bad_policy_option_is_one_line_naming_the_field_and_the_fix(bad, needle):
    with pytest.raises(UserError) as err:
        PolicyOptions(**bad)
    assert one_line(err).startswith(needle)
    with pytest.raises(UserError) as err:  # a copy is checked as well
        PolicyOptions().replace(**bad)
    assert one_line(err).startswith(needle)


def test_bad_geometry_keys_or_run_knobs_are_one_line_too():
    nets = PickPlaceNets(NetConfig(width=0.25))
    cases = [
        (lambda: GeometryOptions(openings=()), "GeometryOptions.openings=() is not one opening > 0 m or more."),
        (lambda: GeometryOptions(pixel_size=0), "GeometryOptions.pixel_size=0 is not a length > 0 m."),
        (lambda: GeometryOptions(place_opening=-0.01), "GeometryOptions.place_opening=-0.01 is not a length > 0 m."),
        (lambda: PickPlacePolicy(nets, geometry=GeometryOptions(openings=(0.05,))),
         "GeometryOptions.openings=(0.05,) gives 1 openings for 4 grasp primitives."),
        (lambda: PickPlacePolicy(nets, options=PolicyOptions(rerank_top=5)),
         "PolicyOptions.rerank_top=5 needs nets with a Window Match NN."),
        (lambda: PickPlacePolicy(nets, precision="fp16"), "PickPlacePolicy.precision='fp16' is not float32 or bfloat16."),
        (lambda: PickPlacePolicy(nets, exploration="sometimes"), "PickPlacePolicy.exploration='sometimes' is not an exploration."),
        (lambda: PickPlacePolicy(nets, options={"rotations": 3}), "PickPlacePolicy(options=...) takes a PolicyOptions, got dict."),
        (lambda: PolicyOptions().replace(proposals=3), "unknown policy option 'proposals'."),
        (lambda: PolicyKeys().replace(image="x"), "unknown PolicyKeys field 'image'."),
    ]
    for make, needle in cases:
        with pytest.raises(UserError) as err:
            make()
        assert one_line(err).startswith(needle)
    policy = PickPlacePolicy(nets, options=PolicyOptions(rotations=3, num_proposals=4))
    policy.selection = "best"  # a plain attribute: checked when the policy acts
    with pytest.raises(UserError, match="selection='best' is not a selection"):
        policy.plan(*[nets_input() for _ in range(3)])


def nets_input():
    import torch

    return torch.rand(1, 110, 110) * 0.02


def test_the_policy_takes_its_options_as_objects_and_reads_them_back_read_only():
    params = inspect.signature(PickPlacePolicy.__init__).parameters
    assert len(params) <= 15 and all(p.kind == p.KEYWORD_ONLY for n, p in params.items() if n not in ("self", "nets"))
    nets = PickPlaceNets(NetConfig(width=0.25))
    options = PolicyOptions(rotations=3, num_proposals=4, goal_prior=0.02, avoid_failed_grasp=0.015)
    policy = PickPlacePolicy(nets, options=options, geometry=GeometryOptions(bin_half_size=0.1))
    assert policy.options is options and policy.num_proposals == 4 and policy.goal_prior == 0.02
    assert policy.angles.numel() == 3 and policy.place_angles is policy.angles
    assert policy.place_opening == max(policy.openings) and policy.jaw_kwargs["bin_half_size"] == 0.1
    assert policy.info_keys == PolicyKeys().infos and policy.in_keys == list(PolicyKeys().images)
    with pytest.raises(AttributeError, match="options.replace"):
        policy.goal_prior = 0.03
    policy.selection, policy.exploration, policy.keep_maps = "sample", "random", True  # run-time switches
    assert policy.options.selection == "greedy"


def test_a_profile_and_a_recipe_build_the_options_in_metres():
    from torchrl_pp.config.profile import load_profile

    full = load_profile("full")
    options = full.policy_options(rotations=5)
    assert options == PolicyOptions(**full.policy_kwargs(), rotations=5)
    assert (options.align_place, options.align_candidates, options.avoid_memory) == (True, 8, 4)
    assert options.goal_prior == pytest.approx(0.02) and options.avoid_failed_grasp == pytest.approx(0.015)
    recipe = PolicyConfig(rotations=9, place_rotations=81, proposals=50, alpha=4.0, align_place=True, align_candidates=3)
    o = PolicyOptions.from_recipe(recipe, selection="sample")
    assert (o.rotations, o.place_rotations, o.num_proposals, o.alpha, o.selection) == (9, 81, 50, 4.0, "sample")
    assert (o.align_place, o.align_candidates, o.rerank_top) == (True, 3, 0)
    policy = PickPlacePolicy.from_profile(PickPlaceNets(NetConfig(width=0.25)), full, rotations=3, keep_maps=True)
    assert policy.options == full.policy_options(rotations=3) and policy.keep_maps


def test_the_options_modules_examples_run():
    import torchrl_pp.config.policy_options as policy_options
    import torchrl_pp.config.profile as profile
    import torchrl_pp.policy.inference as inference
    import torchrl_pp.policy.options as options

    for module in (policy_options, options, inference, profile):
        result = doctest.testmod(module)
        assert result.failed == 0 and result.attempted > 0, module.__name__
