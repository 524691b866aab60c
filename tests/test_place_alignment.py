"""Place-pose alignment (torchrl_pp.policy.place_alignment): synthetic heightmaps with known motions, the
policy's option, and the real cell (a perturbed oracle place, aligned from the images)."""
import math

import numpy as np
import pytest
import torch

from torchrl_pp import geometry as geo
from torchrl_pp import keys as K
from torchrl_pp.policy.place_alignment import align_place_pose


def _draw(image, shape, x, y, theta, height=0.02):
    """Paint ``shape`` (list of (x, y) offsets in m, the object frame) at pose (x, y, theta), nearest
    pixel; the image's pixel is the canvas's span over its width (the nets' 3.125 mm at 110)."""
    c, s = math.cos(theta), math.sin(theta)
    size = image.shape[-1]
    pixel = geo.CANVAS * geo.PIXEL_SIZE / size
    for ox, oy in shape:
        r, q = geo.metric_to_pixel(x + c * ox - s * oy, y + s * ox + c * oy, size=size, pixel_size=pixel)
        image[0, int(round(r)), int(round(q))] = height
    return image


def _l_block():
    """An L of 0.5 mm samples (no symmetry): a 45 x 15 mm bar and a 15 x 30 mm foot at one end."""
    pts = [(x, y) for x in np.arange(-0.0225, 0.0225, 0.0005) for y in np.arange(-0.0075, 0.0075, 0.0005)]
    pts += [(x, y) for x in np.arange(-0.0225, -0.0075, 0.0005) for y in np.arange(0.0075, 0.0375, 0.0005)]
    return pts


def _landing(grasp_pose, place_pose, obj):
    """Where an object at grasp-bin pose ``obj`` lands when carried rigidly from ``grasp_pose`` to ``place_pose``."""
    gx, gy, gt = float(grasp_pose[0]), float(grasp_pose[1]), float(grasp_pose[3])
    px, py, pt = float(place_pose[0]), float(place_pose[1]), float(place_pose[3])
    dx, dy = obj[0] - gx, obj[1] - gy
    hx, hy = math.cos(gt) * dx + math.sin(gt) * dy, -math.sin(gt) * dx + math.cos(gt) * dy
    return (px + math.cos(pt) * hx - math.sin(pt) * hy, py + math.sin(pt) * hx + math.cos(pt) * hy, obj[2] - gt + pt)


@pytest.mark.parametrize("noise", [False, True])
def test_alignment_finds_a_large_turn_of_an_object_without_symmetry(noise):
    """The goal shows the L turned by 150 deg from where the plan would lay it: the full-turn
    search finds the turn (and the shift) within 4 deg and a pixel (the L is drawn to the nearest pixel), with or without depth
    noise and invalid pixels; a 30 deg search cannot reach it."""
    rng = np.random.default_rng(0)
    floor = (lambda: torch.from_numpy(rng.normal(0, 0.001, (1, 110, 110)).astype(np.float32))) if noise else \
        (lambda: torch.zeros(1, 110, 110))
    obj, goal_pose = (0.01, -0.02, 0.3), (-0.03, 0.04, 0.3 + math.radians(150) + 0.5)
    grasp = _draw(floor(), _l_block(), *obj)
    place = floor()
    goal = _draw(place.clone(), _l_block(), *goal_pose)
    if noise:  # the noise model's invalid pixels: a few at random, on the object's edges too
        for img in (grasp, goal):
            img[0].view(-1)[torch.from_numpy(rng.choice(110 * 110, 300, replace=False))] = 0.0
    gpose = torch.tensor([obj[0], obj[1], 0.01, obj[2]])  # grasp at the object's origin, jaws along its x
    true_place = torch.tensor([goal_pose[0], goal_pose[1], 0.01, goal_pose[2]])
    plan = true_place.clone()
    plan[3] -= math.radians(150)  # the nets' turn is 150 deg short; their point is right
    pose, info = align_place_pose(grasp, place, goal, gpose, plan, centre_in_jaws=False)
    assert info["aligned"] and info["cost_mm"] < info["plan_cost_mm"]
    x, y, t = _landing(gpose, pose, obj)
    assert math.hypot(x - goal_pose[0], y - goal_pose[1]) < geo.PIXEL_SIZE
    assert abs(math.degrees(geo.wrap_angle(t - goal_pose[2]))) < 4.0
    near, _ = align_place_pose(grasp, place, goal, gpose, plan, centre_in_jaws=False, turn_deg=30)
    assert abs(math.degrees(geo.wrap_angle(_landing(gpose, near, obj)[2] - goal_pose[2]))) > 90


def test_alignment_centres_the_object_between_the_jaws():
    """A bar grasped 4.7 mm off the jaws' centre along their closing axis: the jaws will push it
    there, so the aligned place is moved by that offset along the place's closing axis."""
    bar = [(x, y) for x in np.arange(-0.01, 0.01, 0.0005) for y in np.arange(-0.03, 0.03, 0.0005)]
    obj = (0.0047, 0.0, 0.0)                     # the bar's centre, 4.7 mm along the jaws (x at theta 0)
    grasp = _draw(torch.zeros(1, 110, 110), bar, *obj)
    goal = _draw(torch.zeros(1, 110, 110), bar, 0.02, 0.01, math.pi / 2)
    gpose = torch.tensor([0.0, 0.0, 0.01, 0.0])
    plan = torch.tensor([0.02, 0.01 - 0.0047, 0.01, math.pi / 2])  # lays the bar right if it stays put
    free, _ = align_place_pose(grasp, torch.zeros(1, 110, 110), goal, gpose, plan, centre_in_jaws=False)
    jaws, _ = align_place_pose(grasp, torch.zeros(1, 110, 110), goal, gpose, plan)
    assert float((free[:2] - plan[:2]).norm()) < geo.PIXEL_SIZE  # the plan was right for a bar that stays put
    # the bar ends centred (hand x = 0); the place's hand x is the bin's y at theta = pi/2
    assert float(jaws[1] - free[1]) == pytest.approx(0.0047, abs=0.0008)
    assert float(jaws[0] - free[0]) == pytest.approx(0.0, abs=0.0008)


def test_alignment_keeps_the_plan_when_the_goal_adds_nothing_near_it():
    goal = _draw(torch.zeros(1, 110, 110), _l_block(), 0.08, 0.08, 0.0)
    plan = torch.tensor([-0.05, -0.05, 0.01, 0.2])
    pose, info = align_place_pose(goal.clone(), torch.zeros(1, 110, 110), goal, torch.tensor([0.0, 0, 0.01, 0]), plan)
    assert not info["aligned"] and torch.equal(pose, plan)
    empty, info = align_place_pose(goal, torch.zeros(1, 110, 110), torch.zeros(1, 110, 110),
                                   torch.tensor([0.0, 0, 0.01, 0]), plan)
    assert not info["aligned"] and torch.equal(empty, plan)


def test_alignment_keeps_the_plan_when_the_best_fit_is_poor():
    """The grasp image shows a tall block where the goal shows a flat bar: no motion lays one on the
    other (the grasped object leans, or is another one), so the plan stays, and says why."""
    bar = [(x, y) for x in np.arange(-0.01, 0.01, 0.0005) for y in np.arange(-0.03, 0.03, 0.0005)]
    grasp = _draw(torch.zeros(1, 110, 110), bar, 0.0, 0.0, 0.0, height=0.045)
    goal = _draw(torch.zeros(1, 110, 110), bar, 0.02, 0.01, 0.3, height=0.012)
    plan = torch.tensor([0.02, 0.01, 0.01, 0.3])
    pose, info = align_place_pose(grasp, torch.zeros(1, 110, 110), goal, torch.tensor([0.0, 0, 0.01, 0]), plan)
    assert not info["aligned"] and torch.equal(pose, plan) and info["cost_mm"] > 2.5
    flat = _draw(torch.zeros(1, 110, 110), bar, 0.0, 0.0, 0.0, height=0.012)
    assert align_place_pose(flat, torch.zeros(1, 110, 110), goal, torch.tensor([0.0, 0, 0.01, 0]), plan)[1]["aligned"]


def test_alignment_says_how_much_higher_the_goal_shows_the_object():
    """``rise``: the goal's heights minus the grasp image's where the fit sends them: 0 for a bar
    moved floor to floor or into a hole through a plate (its top stands as high as it did), the
    plate's 10 mm for the bar set on top of it; NaN where the fit fails. The policy hands it on."""
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

    bar = [(x, y) for x in np.arange(-0.01, 0.01, 0.0005) for y in np.arange(-0.03, 0.03, 0.0005)]
    hole = [(x, y) for x in np.arange(-0.012, 0.012, 0.0005) for y in np.arange(-0.032, 0.032, 0.0005)]
    grasp = _draw(torch.zeros(1, 110, 110), bar, 0.0, 0.0, 0.0, height=0.02)
    g, plan = torch.tensor([0.0, 0, 0.01, 0]), torch.tensor([0.02, 0.01, 0.01, 0.3])
    floor = torch.zeros(1, 110, 110)
    plate = torch.full((1, 110, 110), 0.01)
    holed = _draw(plate.clone(), hole, 0.02, 0.01, 0.3, height=1e-4)  # a hole's floor (exact 0s read as no depth)
    for place, top, rise in ((floor, 0.02, 0.0), (holed, 0.02, 0.0), (plate, 0.03, 0.01)):
        goal = _draw(place.clone(), bar, 0.02, 0.01, 0.3, height=top)
        _, info = align_place_pose(grasp, place, goal, g, plan)
        assert info["aligned"] and info["rise"] == pytest.approx(rise, abs=1e-4), (top, info)
    tall = _draw(torch.zeros(1, 110, 110), bar, 0.0, 0.0, 0.0, height=0.045)
    assert math.isnan(align_place_pose(tall, floor, _draw(floor.clone(), bar, 0.02, 0.01, 0.3, height=0.012), g, plan)[1]["rise"])

    class FixedPlan(PickPlacePolicy):
        def _plan(self, grasp_image, place_image, goal_image, avoid=None, matches=None):
            one = torch.ones(1)
            return {"grasp_pose": g.clone(), "place_pose": plan.clone(), "grasp_primitive": torch.tensor(0),
                    "psi": one, "xi_p": one, "xi": one, "score": one}, None

    from tensordict import TensorDict

    goal = _draw(plate.clone(), bar, 0.02, 0.01, 0.3, height=0.03)
    td = TensorDict({K.GRASP_IMAGE: grasp, K.PLACE_IMAGE: plate, K.GOAL_IMAGE: goal}, [])
    out = FixedPlan(PickPlaceNets(NetConfig(width=0.25)), options=PolicyOptions(align_place=True))(td)
    assert out[K.PLACE_RISE].shape == (1,) and float(out[K.PLACE_RISE]) == pytest.approx(0.01, abs=1e-4)
    assert K.PLACE_RISE not in FixedPlan(PickPlaceNets(NetConfig(width=0.25)))(td.exclude("action")).keys(True)


def test_policy_aligns_only_its_greedy_places():
    """``PickPlacePolicy(align_place=True)`` aligns the nets' greedy place and keeps theirs beside it;
    sampled plans (exploration) are left alone. The nets' plan is fixed here (untrained nets place
    anywhere), so the test sees the policy's use of the alignment only."""
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

    class FixedPlan(PickPlacePolicy):
        def _plan(self, grasp_image, place_image, goal_image, avoid=None, matches=None):
            return {"grasp_pose": torch.tensor([0.0, 0.0, 0.01, 0.0]), "place_pose": torch.tensor([0.02, 0.01, 0.01, 0.2])}, None

    grasp = _draw(torch.zeros(1, 110, 110), _l_block(), 0.0, 0.0, 0.0)
    place = torch.zeros(1, 110, 110)
    goal = _draw(place.clone(), _l_block(), 0.02, 0.01, 0.5)  # the plan's place, turned 0.3 rad further
    nets = PickPlaceNets(NetConfig(width=0.25))
    aligned = FixedPlan(nets, options=PolicyOptions(align_place=True)).plan(grasp, place, goal)
    assert torch.equal(aligned["planned_place_pose"], torch.tensor([0.02, 0.01, 0.01, 0.2]))
    assert float(aligned["align_turn_deg"][0]) == pytest.approx(math.degrees(0.3), abs=4.0)
    assert float(aligned["place_pose"][3]) == pytest.approx(0.5, abs=math.radians(4.0))
    plain = FixedPlan(nets).plan(grasp, place, goal)
    assert "planned_place_pose" not in plain and torch.equal(plain["place_pose"], torch.tensor([0.02, 0.01, 0.01, 0.2]))
    sampled = FixedPlan(nets, options=PolicyOptions(align_place=True, selection="sample")).plan(grasp, place, goal)
    assert "planned_place_pose" not in sampled
    with pytest.raises(ValueError, match="align_turn_deg"):
        PickPlacePolicy(nets, options=PolicyOptions(align_place=True, align_turn_deg=200))
    # the real nets' plan goes through the same step
    real = PickPlacePolicy(nets, options=PolicyOptions(rotations=3, num_proposals=4, align_place=True)).plan(
        grasp, place, goal)
    assert "planned_place_pose" in real and real["place_pose"].shape == (4,)


def test_policy_tries_the_next_grasps_where_the_chosen_one_does_not_fit():
    """``align_candidates``: the nets' first grasp takes a tall block (its fit fails the check: the
    goal shows a flat bar), the second lies 10 mm from the first (skipped: the same object, not
    counted), the third takes the flat bar. With 1 candidate the first plan stands, unaligned; with
    2 or 3 the bar's grasp is the second tried, and is taken and aligned."""
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

    bar = [(x, y) for x in np.arange(-0.01, 0.01, 0.0005) for y in np.arange(-0.03, 0.03, 0.0005)]
    grasp = _draw(torch.zeros(1, 110, 110), bar, -0.04, 0.0, 0.0, height=0.045)   # the tall block
    grasp = _draw(grasp, bar, 0.04, 0.0, 0.0, height=0.012)                       # the flat bar
    goal = _draw(torch.zeros(1, 110, 110), bar, 0.02, 0.01, 0.3, height=0.012)
    grasps = {0: (-0.04, 0.0), 1: (-0.04, 0.01), 2: (0.04, 0.0)}  # flat pair index -> grasp point
    one = torch.ones(1)

    def plan_of(k):
        x, y = grasps[k]
        return {"grasp_pose": torch.tensor([x, y, 0.01, 0.0]), "place_pose": torch.tensor([0.02, 0.01, 0.01, 0.25]),
                "grasp_primitive": torch.tensor(0), "psi": one, "xi_p": one, "xi": one * 0.5 ** k, "score": one}

    class RankedPlan(PickPlacePolicy):
        def _plan(self, grasp_image, place_image, goal_image, avoid=None, matches=None):
            return plan_of(0), (plan_of, torch.tensor([0, 1, 2]))

    nets = PickPlaceNets(NetConfig(width=0.25))
    first = RankedPlan(nets, options=PolicyOptions(align_place=True)).plan(grasp, torch.zeros(1, 110, 110), goal)
    assert float(first["grasp_pose"][0]) == pytest.approx(-0.04) and int(first["align_tries"]) == 1
    assert torch.equal(first["place_pose"], first["planned_place_pose"])  # its fit failed: the plan stands
    for k in (2, 3):
        tried = RankedPlan(nets, options=PolicyOptions(align_place=True, align_candidates=k)).plan(
            grasp, torch.zeros(1, 110, 110), goal)
        assert float(tried["grasp_pose"][0]) == pytest.approx(0.04) and int(tried["align_tries"]) == 2
        assert float(tried["xi"]) == 0.25  # the chosen pair's own scores come with it
        assert float(tried["place_pose"][3]) == pytest.approx(0.3, abs=math.radians(2.0))
    with pytest.raises(ValueError, match="align_candidates"):
        PickPlacePolicy(nets, options=PolicyOptions(align_place=True, align_candidates=0))
    # the real nets' ranking goes through the same step
    real = PickPlacePolicy(nets,
                           options=PolicyOptions(rotations=3, num_proposals=4, align_place=True, align_candidates=4)).plan(
        grasp, torch.zeros(1, 110, 110), goal)
    assert 1 <= int(real["align_tries"]) <= 4 and real["place_pose"].shape == (4,)


def test_policy_aligns_on_the_fine_images_where_the_tensordict_has_them():
    """With ``fine_*_image`` entries beside the three images, the policy's alignment reads those: here
    the fine goal shows the object 9 mm further right than the nets' goal image, and the aligned
    place follows the fine one; without them it follows the nets' images."""
    from tensordict import TensorDict

    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

    class FixedPlan(PickPlacePolicy):
        def _plan(self, grasp_image, place_image, goal_image, avoid=None, matches=None):
            one = torch.ones(1)
            return {"grasp_pose": torch.tensor([0.0, 0.0, 0.01, 0.0]), "place_pose": torch.tensor([0.02, 0.01, 0.01, 0.3]),
                    "grasp_primitive": torch.tensor(0), "psi": one, "xi_p": one, "xi": one, "score": one}, None

    def images(size, goal_x):
        empty = torch.zeros(1, size, size)
        return (_draw(empty.clone(), _l_block(), 0.0, 0.0, 0.0), empty, _draw(empty.clone(), _l_block(), goal_x, 0.01, 0.3))

    coarse, fine = images(110, 0.02), images(330, 0.029)
    td = TensorDict({K.GRASP_IMAGE: coarse[0], K.PLACE_IMAGE: coarse[1], K.GOAL_IMAGE: coarse[2]}, [])
    policy = FixedPlan(PickPlaceNets(NetConfig(width=0.25)), options=PolicyOptions(align_place=True))
    on_coarse = float(policy(td.clone())[K.PLACE_POSE][0])
    td.update({K.FINE_GRASP_IMAGE: fine[0], K.FINE_PLACE_IMAGE: fine[1], K.FINE_GOAL_IMAGE: fine[2]})
    on_fine = float(policy(td)[K.PLACE_POSE][0])
    assert on_fine - on_coarse == pytest.approx(0.009, abs=0.0015)


@pytest.mark.parametrize("fine", [1, 3])
def test_alignment_corrects_a_turned_place_in_the_cell(fine):
    """The real cell: the oracle's place turned by 12 deg and moved by 4 mm misplaces each object
    by about that; aligned from the three rendered heightmaps (noise model on), the same grasps
    place them within a few mm and degrees; the same from the fine pictures (``fine_images=3``),
    whose env's observations are the nets' images as without them."""
    from torchrl_pp.envs import PickPlaceEnv

    env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=10_000, fine_images=fine)
    keys = (K.GRASP_IMAGE, K.PLACE_IMAGE, K.GOAL_IMAGE)
    fine_keys = (K.FINE_GRASP_IMAGE, K.FINE_PLACE_IMAGE, K.FINE_GOAL_IMAGE)
    errors = {"turned": [], "aligned": []}
    try:
        for seed in (11, 12, 13):
            for how in errors:
                env.set_seed(seed)
                td = env.reset()
                gpose, ppose = td[K.ORACLE_GRASP_POSE].clone(), td[K.ORACLE_PLACE_POSE].clone()
                ppose[0] += 0.004
                ppose[3] += math.radians(12)
                if how == "aligned":
                    pictures = [td[k] for k in (fine_keys if fine > 1 else keys)]
                    assert all(p.shape == (1, 110 * fine, 110 * fine) for p in pictures)
                    ppose, info = align_place_pose(*pictures, gpose, ppose, pixel_size=geo.PIXEL_SIZE / fine, ring=2 * fine)
                    assert info["aligned"]
                if fine > 1 and seed == 11 and how == "turned":
                    plain = PickPlaceEnv(num_objects=1, goal_mode="random", seed=seed)
                    reference = plain.reset()
                    plain.close()
                    assert all(torch.equal(td[k], reference[k]) for k in keys)
                td.set(K.GRASP_POSE, gpose)
                td.set(K.GRASP_PRIMITIVE, td[K.ORACLE_GRASP_PRIMITIVE])
                td.set(K.PLACE_POSE, ppose)
                out = env.step(td)["next"]
                errors[how].append((float(out[K.PLACE_ERROR_MM]), float(out[K.PLACE_ERROR_DEG])))
    finally:
        env.close()
    turned, aligned = np.array(errors["turned"]), np.array(errors["aligned"])
    assert np.isfinite(turned).all() and np.isfinite(aligned).all()
    assert aligned[:, 1].mean() < turned[:, 1].mean() / 2
    assert aligned[:, 0].mean() < turned[:, 0].mean()


def test_module_example_runs():
    import doctest

    import torchrl_pp.policy.place_alignment as module

    assert doctest.testmod(module).failed == 0
