"""Object sets, mesh loading, layout files and placement metrics (no rendering)."""
import math

import numpy as np
import pytest

from torchrl_pp.envs.goals import GoalDatabase, GoalObject, format_layout, load_layout, parse_layout
from torchrl_pp.envs.gripper import OPENINGS
from torchrl_pp.envs.metrics import is_toppled, placement_error, rotation_error
from torchrl_pp.envs.objects import load_mesh_folder, make_object_set


def test_named_sets():
    prim = make_object_set("primitives")
    names = [o.name for o in prim]
    for n in ("cube", "cuboid", "cylinder", "triangular_prism", "cross", "oval", "semicircle"):
        assert n in names
    assert len(prim) >= 8
    sym = {o.name: o.symmetry for o in prim}
    assert sym["cube"] == 4 and sym["cuboid"] == 2 and sym["cylinder"] == 0 and sym["semicircle"] == 1
    for o in prim:  # ~4 cm, graspable with a pre-shaped opening
        assert 0.015 <= o.height <= 0.045
        assert o.grasps and min(g.width for g in o.grasps) + 0.008 <= max(OPENINGS)
        assert abs(o.vertices[:, 2].min()) < 1e-9  # resting face at z = 0
    screw = make_object_set("screws")[0]
    assert screw.density > 5000 and min(g.width for g in screw.grasps) == pytest.approx(0.010)
    unknown = {o.name for o in make_object_set("unknown")}
    assert unknown.isdisjoint(names) and len(unknown) >= 5


def test_mesh_folder(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    trimesh.creation.box((10.0, 20.0, 5.0)).export(tmp_path / "brick.stl")  # any unit: scaled into range
    trimesh.creation.cylinder(radius=1.0, height=1.0).export(tmp_path / "puck.obj")
    objs = load_mesh_folder(tmp_path, mesh_size=0.05)
    assert [o.name for o in objs] == ["brick", "puck"]
    ext = objs[0].vertices.max(0) - objs[0].vertices.min(0)
    assert ext[:2].max() == pytest.approx(0.05, rel=1e-6)
    assert min(g.width for g in objs[0].grasps) == pytest.approx(0.025, rel=1e-3)


def test_bad_mesh_file_is_one_line_error(tmp_path):
    (tmp_path / "broken.obj").write_text("this is not a mesh\n")
    with pytest.raises(ValueError) as e:
        load_mesh_folder(tmp_path)
    assert "broken.obj" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValueError, match="neither"):
        make_object_set(str(tmp_path / "missing"))


def test_layout_format(tmp_path):
    lay = parse_layout("# comment\ncube 30mm -2cm 90deg\ncuboid 0.01 0.02 0.5  # trailing\n")
    assert lay[0] == GoalObject("cube", 0.03, -0.02, math.pi / 2)
    assert lay[1].theta == 0.5
    p = tmp_path / "goal.txt"
    p.write_text(format_layout(lay))
    assert [o.name for o in load_layout(p)] == ["cube", "cuboid"]
    with pytest.raises(ValueError, match=":1:"):
        parse_layout("cube 1 2")
    with pytest.raises(ValueError, match="furlongs"):
        parse_layout("cube 1furlongs 0 0")


def test_placement_error_symmetry():
    assert placement_error((0.01, 0.02, 0.3), (0.01, 0.02, 0.3), symmetry=1) == (0.0, 0.0)
    mm, deg = placement_error((0.013, 0.024, 0.0), (0.01, 0.02, 0.0), symmetry=1)
    assert mm == pytest.approx(5.0) and deg == 0.0
    assert rotation_error(math.pi / 2, 0.0, symmetry=4) == pytest.approx(0.0, abs=1e-12)  # cube turned 90 deg
    assert math.degrees(rotation_error(math.pi / 2, 0.0, symmetry=2)) == pytest.approx(90.0)
    assert math.degrees(rotation_error(math.radians(170), math.radians(-170), symmetry=1)) == pytest.approx(20.0)
    assert rotation_error(1.234, 0.0, symmetry=0) == 0.0
    assert is_toppled(math.radians(90)) and not is_toppled(math.radians(5))


def test_goal_database_capacity():
    db = GoalDatabase(capacity=2)
    for k in range(3):
        db.add(np.full((1, 4, 4), k, np.float32), ((0, 0.0, 0.0, 0.0),))
    assert len(db) == 2 and db.entries[0].image[0, 0, 0] == 1
    with pytest.raises(ValueError):
        GoalDatabase().sample(np.random.default_rng(0))
