"""The place refined from a look at the held object (torchrl_pp.envs.in_hand_alignment): synthetic
silhouettes with known in-hand poses, and the real cell (a perturbed oracle place, refined)."""
import math

import numpy as np
import pytest
import torch

from test_place_alignment import _l_block

from torchrl_pp import geometry as geo
from torchrl_pp.envs.in_hand_alignment import fingers_mask, refine_place_in_hand

FINE = geo.PIXEL_SIZE / 3
LOOK = round(geo.IN_HAND_SPAN / FINE)


def _paint(image, shape, pose, value):
    """Paint ``shape`` ((x, y) offsets, m, in the object's frame) at ``pose`` (x, y, theta) of an image of ``FINE`` pixels."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    for ox, oy in shape:
        r, q = geo.metric_to_pixel(pose[0] + c * ox - s * oy, pose[1] + s * ox + c * oy, size=image.shape[-1],
                                   pixel_size=FINE)
        image[0, int(round(r)), int(round(q))] = value
    return image


def _compose(a, b):
    """Pose ``a`` then ``b`` in its frame: ``a b`` as planar rigid motions ``(x, y, theta)``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _scene(held=(0.002, -0.003, math.radians(20)), goal_pose=(0.03, -0.02, math.radians(50)), shape=None):
    """The look (the L held at ``held`` in the hand), an empty place bin, and a goal with the L at
    ``goal_pose``; and the TCP pose that lays the held L onto the goal's (``goal_pose held^-1``)."""
    look = _paint(torch.zeros(1, LOOK, LOOK), shape or _l_block(), held, 0.06)
    goal = _paint(torch.zeros(1, 330, 330), _l_block(), goal_pose, 0.02)
    c, s = math.cos(held[2]), math.sin(held[2])
    inverse = (-(c * held[0] + s * held[1]), s * held[0] - c * held[1], -held[2])
    return look, goal, torch.zeros(1, 330, 330), _compose(goal_pose, inverse)


def _off(pose, truth):
    return (1000 * math.hypot(float(pose[0]) - truth[0], float(pose[1]) - truth[1]),
            abs(math.degrees(geo.wrap_angle(float(pose[3]) - truth[2]))))


def test_the_look_lays_the_held_silhouette_onto_the_goal():
    """A plan 5 mm and 6 deg off is moved to where the held L lands on the goal's (to the search's grid)."""
    look, goal, place, truth = _scene()
    plan = torch.tensor([truth[0] + 0.004, truth[1] - 0.003, 0.02, truth[2] + math.radians(6)])
    assert _off(plan, truth)[0] == pytest.approx(5.0)
    pose, info = refine_place_in_hand(look, goal, place, plan, jaw_width=0.015, pixel_size=FINE)
    mm, deg = _off(pose, truth)
    assert info["aligned"] and mm < 0.6 and deg < 0.5, (mm, deg, info)
    assert info["mismatch"] < 0.1 and info["plan_mismatch"] > 2 * info["mismatch"]
    assert float(pose[2]) == pytest.approx(0.02)  # the height is the plan's
    assert info["shift_mm"] == pytest.approx(1000 * math.hypot(float(pose[0] - plan[0]), float(pose[1] - plan[1])))


def test_the_fingers_pixels_carry_no_weight():
    """The pads under the jaws read like the object from below; masked by the jaws' width, they move nothing."""
    look, goal, place, truth = _scene()
    plan = torch.tensor([truth[0] - 0.003, truth[1] + 0.002, 0.02, truth[2] - math.radians(4)])
    clean, _ = refine_place_in_hand(look, goal, place, plan, jaw_width=0.015, pixel_size=FINE)
    fingers = fingers_mask(LOOK, jaw_width=0.015, pixel_size=FINE, margin=0)
    assert 2 * (8 / 1.0417) * (20 / 1.0417) * 0.8 < int(fingers.sum()) < 2 * (10 / 1.0417) * (22 / 1.0417)
    with_pads = look.clone()
    with_pads[0][fingers] = 0.05
    pose, info = refine_place_in_hand(with_pads, goal, place, plan, jaw_width=0.015, pixel_size=FINE)
    assert info["aligned"] and _off(pose, (float(clean[0]), float(clean[1]), float(clean[3])))[0] < 0.3
    # the pads lie along the hand's x axis, the closing axis, on either side of the jaws' gap
    for x, y, covered in ((0.0115, 0.0, True), (-0.0115, 0.005, True), (0.0, 0.0115, False), (0.005, 0.0, False)):
        r, c = geo.metric_to_pixel(x, y, size=LOOK, pixel_size=FINE)
        assert bool(fingers[int(r), int(c)]) == covered, (x, y)


def test_a_silhouette_unlike_the_goals_keeps_the_plan():
    """A held square does not fit the goal's L: the plan is returned, its mismatch reported."""
    square = [(x, y) for x in np.arange(-0.015, 0.015, 0.0005) for y in np.arange(-0.015, 0.015, 0.0005)]
    look, goal, place, truth = _scene(shape=square)
    plan = torch.tensor([truth[0], truth[1], 0.02, truth[2]])
    pose, info = refine_place_in_hand(look, goal, place, plan, jaw_width=0.03, pixel_size=FINE)
    assert not info["aligned"] and info["mismatch"] > 0.2 and torch.equal(pose, plan)


def test_an_object_hanging_tilted_in_the_jaws_keeps_the_plan():
    """An underside that slopes 15 deg (held off its centre of mass) is foreshortened from below: the
    plan stands; the same L level is refined."""
    look, goal, place, truth = _scene()
    rows, cols = torch.nonzero(look[0] > 0, as_tuple=True)
    x, _ = geo.pixel_to_metric(rows.double(), cols.double(), size=LOOK, pixel_size=FINE)
    tilted = look.clone()
    tilted[0, rows, cols] = (0.06 + math.tan(math.radians(15)) * x).float()
    plan = torch.tensor([truth[0] + 0.003, truth[1], 0.02, truth[2]])
    pose, info = refine_place_in_hand(tilted, goal, place, plan, jaw_width=0.015, pixel_size=FINE)
    assert not info["aligned"] and info["tilt_deg"] == pytest.approx(15, abs=0.5) and torch.equal(pose, plan)
    _, level = refine_place_in_hand(look, goal, place, plan, jaw_width=0.015, pixel_size=FINE)
    assert level["aligned"] and level["tilt_deg"] < 0.5


def test_a_goal_adding_nothing_near_the_plan_keeps_it_and_bad_pictures_are_refused():
    look, _, place, _ = _scene()
    plan = torch.tensor([0.0, 0.0, 0.02, 0.0])
    pose, info = refine_place_in_hand(look, place.clone(), place, plan, jaw_width=0.015, pixel_size=FINE)
    assert not info["aligned"] and torch.equal(pose, plan)
    with pytest.raises(ValueError, match="in_hand_image must be"):
        refine_place_in_hand(look[0], place, place, plan, jaw_width=0.015, pixel_size=FINE)


def test_the_cell_looks_at_the_held_object_and_corrects_a_place_that_is_off():
    """The real cell: the oracle's place moved 3 mm and turned 4 deg lands within about a millimetre
    with the look; without it, the 3 mm stay. The picture shows the object held at the TCP."""
    from torchrl_pp.envs import PerturbedOraclePolicy, PickPlaceEnv

    errors = {}
    for look in (False, True):
        env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=10000, clear_place_bin=True, fine_images=3,
                           in_hand_look=look)
        policy = PerturbedOraclePolicy(shift=0.003, turn=math.radians(4), seed=0)
        td, errs = env.reset(), []
        for _ in range(4):
            td = env.step(policy(td))
            errs.append(float(td["next", "place_error_mm"]))
            if look:
                d = env.last_diag
                assert d["look_aligned"] and d["look_shift_mm"] > 1.0 and abs(d["look_turn_deg"]) > 1.0
                picture = env.last_in_hand_picture
                assert picture.shape == (1, LOOK, LOOK)
                rows, cols = np.nonzero(picture[0] > 0.01)
                x, y = geo.pixel_to_metric(rows.mean(), cols.mean(), size=LOOK, pixel_size=FINE)
                held = env.last_in_hand  # the oracle grasps at the object's centre
                assert math.hypot(x - held[0], y - held[1]) < 0.002
            td = env.step_mdp(td)
        errors[look] = float(np.mean(errs))
        env.close()
    assert errors[False] > 2.0 and errors[True] < 1.2, errors
