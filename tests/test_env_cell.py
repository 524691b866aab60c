"""The SAPIEN cell: heightmaps, noise, gripper physics, goal demonstration."""
import math

import numpy as np
import pytest
import sapien

from torchrl_pp.envs.camera import DepthNoise
from torchrl_pp.envs.cell import BIN_CENTERS, WALL_HEIGHT, Cell
from torchrl_pp.envs.gripper import OPENINGS
from torchrl_pp.envs.objects import make_object_set
from torchrl_pp.geometry import PIXEL_SIZE, metric_to_pixel


@pytest.fixture(scope="module")
def cell():
    c = Cell(catalogue=make_object_set("primitives"), noise=DepthNoise(enabled=False))
    c.build(seed=0)
    return c


def _fresh(cell):
    cell.build(seed=0)
    return cell


def test_heightmap_of_known_box(cell):
    _fresh(cell)
    # a 40 mm cube (catalogue 0), axis-aligned, centred at bin-frame (0.05, 0.03)
    cell.add_object(0, sapien.Pose([BIN_CENTERS[0][0] + 0.05, BIN_CENTERS[0][1] + 0.03, 0.0]))
    img = cell.render(0, rng=np.random.default_rng(0))
    assert img.shape == (1, 110, 110) and img.dtype == np.float32
    h = img[0]
    r, c = metric_to_pixel(0.05, 0.03)  # row 0 = +y, column 0 = -x
    assert h[int(round(r)), int(round(c))] == pytest.approx(0.040, abs=1e-5)  # noise off: exact height
    inner = h[20:90, 20:90]
    rows, cols = np.nonzero(inner > 0.02)
    rows, cols = rows + 20, cols + 20
    half_px = 0.020 / PIXEL_SIZE
    assert rows.min() == int(math.ceil(r - half_px)) and rows.max() == int(math.floor(r + half_px))
    assert cols.min() == int(math.ceil(c - half_px)) and cols.max() == int(math.floor(c + half_px))
    assert abs(h[55, 30]) < 1e-6  # floor: exactly 0
    assert h[14, 55] == pytest.approx(WALL_HEIGHT, abs=1e-5)  # the +y wall (y = 0.12..0.13)
    # the other bin is empty
    assert cell.render(1, rng=np.random.default_rng(0))[0, 20:90, 20:90].max() < 1e-6


def test_colour_pictures_are_lit_and_the_heights_are_the_depth_shaders(cell):
    """Height-only cameras render with SAPIEN's unlit "trivial" pack (no BRDF table to build, which
    takes seconds on a CPU); a colour camera keeps the lit "default" pack. The same scene reads the
    same heights through both, to a few micrometres, and its colours are shaded (they differ from
    the cube's flat base colour)."""
    _fresh(cell)
    cell.add_object(0, sapien.Pose([BIN_CENTERS[0][0] + 0.05, BIN_CENTERS[0][1] + 0.03, 0.0]))
    cell.settle(max_time=0.2)
    depth = cell.render(0, rng=np.random.default_rng(0))
    lit = Cell(catalogue=make_object_set("primitives"), noise=DepthNoise(enabled=False), rgb=True)
    lit.build(seed=0)
    cube = lit.add_object(0, sapien.Pose([BIN_CENTERS[0][0] + 0.05, BIN_CENTERS[0][1] + 0.03, 0.0]))
    lit.settle(max_time=0.2)
    colour = lit.render(0, rng=np.random.default_rng(0))
    assert colour.shape == (4, 110, 110) and np.abs(colour[0] - depth[0]).max() < 1e-5
    r, c = (int(round(v)) for v in metric_to_pixel(0.05, 0.03))
    base = np.array(cube.spec.color[:3])
    assert np.abs(colour[1:, r, c] - base).max() > 0.02 and 0.0 <= colour[1:].min() and colour[1:].max() <= 1.0


def test_bin_pose_centre_is_where_the_object_lies_whatever_face_it_rests_on(cell):
    """The placement error is measured at an object's centre: a 40 mm cube standing at (0.05, 0.03)
    and one rolled onto a side over the same footprint have the same centre, while their origins
    (on the face they stood on) lie 20 mm apart."""
    _fresh(cell)
    bx, by = BIN_CENTERS[0][0], BIN_CENTERS[0][1]
    upright = cell.add_object(0, sapien.Pose([bx + 0.05, by + 0.03, 0.0]))
    on_side = cell.add_object(0, sapien.Pose([bx - 0.05 - 0.02, by - 0.03, 0.02], [math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0]))
    x, y, z, _, tilt = cell.bin_pose(upright, 0, centre=True)
    assert (x, y, z) == pytest.approx((0.05, 0.03, 0.02), abs=1e-6) and tilt == pytest.approx(0.0, abs=1e-6)
    assert cell.bin_pose(upright, 0)[:2] == pytest.approx((0.05, 0.03), abs=1e-6)  # upright: centre above origin
    x, y, z, _, tilt = cell.bin_pose(on_side, 0, centre=True)
    assert (x, y, z) == pytest.approx((-0.05, -0.03, 0.02), abs=1e-6) and tilt == pytest.approx(math.pi / 2, abs=1e-6)
    assert cell.bin_pose(on_side, 0)[:2] == pytest.approx((-0.07, -0.03), abs=1e-6)  # its origin: 20 mm aside


def test_noise_model(cell):
    _fresh(cell)
    cell.add_object(1, sapien.Pose([BIN_CENTERS[0][0], 0.0, 0.0]))
    exact = cell.render(0, rng=np.random.default_rng(0))[0]
    cell.noise = DepthNoise()
    try:
        a = cell.render(0, rng=np.random.default_rng(1))[0]
        b = cell.render(0, rng=np.random.default_rng(1))[0]
    finally:
        cell.noise = DepthNoise(enabled=False)
    np.testing.assert_array_equal(a, b)  # seeded
    floor = a[40:70, 30:45]
    valid = floor != 0
    assert 0.0005 < floor[valid].std() < 0.002  # ~1 mm noise
    edges = np.abs(np.diff(exact, axis=1)) > 0.008
    assert (a == 0).sum() > 20 and (a[:, 1:][edges] == 0).mean() > 0.2  # invalid pixels at edges


def test_oracle_grasp_isolated_cube_and_place(cell):
    _fresh(cell)
    o = cell.spawn(0, [0], np.random.default_rng(3))[0]
    x, y, z, th, _ = cell.bin_pose(o, 0)
    c = BIN_CENTERS[0]
    res = cell.gripper.grasp(c[0] + x, c[1] + y, 0.028, th, OPENINGS[1], obstacles=set(cell.walls))
    assert res["success"] and not res["collided"]
    assert res["width"] == pytest.approx(0.040, abs=0.0015)
    assert o.entity.get_pose().p[2] > 0.08  # lifted by friction, not teleported
    p = BIN_CENTERS[1]
    cell.gripper.place(p[0] + 0.02, p[1] - 0.01, 0.025, th, OPENINGS[1])
    cell.gripper.go_park()
    cell.settle()
    assert cell.which_bin(o) == 1
    x2, y2, *_ = cell.bin_pose(o, 1)
    assert math.hypot(x2 - 0.02, y2 + 0.01) < 0.002


def test_grasp_beside_object_fails(cell):
    _fresh(cell)
    o = cell.spawn(0, [0], np.random.default_rng(4))[0]
    x, y, *_ = cell.bin_pose(o, 0)
    c = BIN_CENTERS[0]
    tx = x + (0.08 if x < 0 else -0.08)
    res = cell.gripper.grasp(c[0] + tx, c[1] + y, 0.02, 0.0, OPENINGS[0], obstacles=set(cell.walls))
    assert not res["success"] and res["width"] < 0.005


def test_wall_collision_is_reported(cell):
    _fresh(cell)
    c = BIN_CENTERS[0]
    # the right finger comes down on the +x wall (x = 0.12..0.13)
    res = cell.gripper.grasp(c[0] + 0.11, c[1], 0.02, 0.0, OPENINGS[0], obstacles=set(cell.walls))
    assert res["collided"] and not res["success"]


def test_layout_demonstration_restores_bin(cell):
    _fresh(cell)
    cell.spawn(1, [2, 3], np.random.default_rng(0))
    before = cell.render(1, rng=np.random.default_rng(0))
    goal = cell.render_layout(1, [(0, 0.05, -0.04, 0.0), (0, -0.05, 0.04, math.pi / 4)], rng=np.random.default_rng(0))
    after = cell.render(1, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(before, after)
    r, c = metric_to_pixel(0.05, -0.04)
    assert goal[0, int(round(r)), int(round(c))] == pytest.approx(0.04, abs=1e-5)
    assert (np.abs(goal[0, 20:90, 20:90] - 0.04) < 1e-4).sum() > 2 * 100  # two cubes, the old objects hidden
    assert (np.abs(goal[0, 20:90, 20:90] - 0.03) < 1e-4).sum() == 0  # cylinder (30 mm) is gone


def test_goal_copies_rest_as_the_objects_do(cell):
    """A screw rests on its head and tip (axis tilted about 4.8 deg): its goal copy is pictured so, and the
    slot's centre (the placement measure's reference) lies along its axis; primitives stay flat and exact."""
    screws = Cell(catalogue=make_object_set("screws"), noise=DepthNoise(enabled=False))
    screws.build(seed=0)
    rest = screws.rest_pose(0)
    assert rest is not None
    from torchrl_pp.envs.cell import _planar_pose
    _, _, _, _, tilt = _planar_pose(rest, screws.catalogue[0], (0.0, 0.0, 0.0))
    assert 3.0 < math.degrees(tilt) < 7.0
    x, y, th = screws.slot_centre(0, 1, 0.02, -0.01, math.pi / 3)
    aside = math.hypot(x - 0.02, y + 0.01)
    assert 0.0005 < aside < 0.0012  # the centre of a tilted 60 mm shaft, about 0.8 mm along it
    assert abs(math.cos(math.atan2(y + 0.01, x - 0.02) - math.pi / 3)) > 0.95  # along the axis, not across it
    assert abs(th - math.pi / 3) < math.radians(0.5)
    flat = screws.render_layout(1, [], rng=np.random.default_rng(0))
    goal = screws.render_layout(1, [(0, 0.0, 0.0, 0.0)], rng=np.random.default_rng(0))
    shown = goal[0] - flat[0]
    rows, cols = np.nonzero(shown > 0.002)
    heights = [shown[rows[cols == c], c].max() for c in (cols.min() + 2, cols.max() - 2)]
    assert abs(heights[0] - heights[1]) > 0.002  # one end higher: the copy rests tilted, not flat
    _fresh(cell)
    assert all(cell.rest_pose(i) is None for i in range(len(cell.catalogue)))
    assert cell.slot_centre(0, 1, 0.02, -0.01, 0.5) == (0.02, -0.01, 0.5)


def test_a_goal_copy_of_a_type_that_topples_is_pictured_lying_as_it_fell():
    """A user mesh set down on an edge (a prism standing on its apex) falls onto a face; its goal copy is
    pictured lying so (the lowest point of the copy on the floor, a wide footprint), not balanced on the edge."""
    from torchrl_pp.envs.objects import ObjectSpec

    a, b, h = 0.02, 0.02, 0.03  # a triangle in x-z (apex down at z = 0, off the middle), extruded along y
    tri = np.array([[x, y, z] for y in (-b, b) for x, z in ((-a, h), (a, h), (0.012, 0.0))])
    spec = ObjectSpec("apex_down", [tri], 1)
    c = Cell(catalogue=[spec], noise=DepthNoise(enabled=False))
    c.build(seed=0)
    rest = c.rest_pose(0)
    assert rest is not None
    from torchrl_pp.envs.cell import _planar_pose
    assert math.degrees(_planar_pose(rest, spec, (0.0, 0.0, 0.0))[4]) > 20.0  # it lies on a face
    flat = c.render_layout(1, [], rng=np.random.default_rng(0))
    goal = c.render_layout(1, [(0, 0.0, 0.0, 0.0)], rng=np.random.default_rng(0))
    shown = goal[0] - flat[0]
    assert 0.015 < shown.max() < 0.029  # lying: lower than the 30 mm it stands (a flat copy shows 30)
    x, y, _ = c.slot_centre(0, 1, 0.0, 0.0, 0.0)
    assert math.hypot(x, y) > 0.003  # its centre moved aside with the fall
