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


# --------------------------------------------------------------------------------------------
# user meshes: symmetry measured from the mesh, convex parts, sizes
# --------------------------------------------------------------------------------------------
def _fan_prism(poly, height, kernel=(0.0, 0.0)):
    """A prism over a polygon star-shaped from ``kernel`` (fan triangulation, no shapely needed)."""
    trimesh = pytest.importorskip("trimesh")
    poly = np.asarray(poly, dtype=np.float64)
    n = len(poly)
    faces = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])
    return trimesh.creation.extrude_triangulation(np.vstack([kernel, poly]), faces, height)


def _ngon(n, r, phase=0.0):
    a = phase + 2 * math.pi * np.arange(n) / n
    return np.c_[r * np.cos(a), r * np.sin(a)]


def _gear(teeth, r_in=0.018, r_out=0.022, height=0.01):
    pts = []
    for k in range(teeth):
        for frac, r in ((0.0, r_in), (0.2, r_out), (0.5, r_out), (0.7, r_in)):
            a = 2 * math.pi * (k + frac) / teeth
            pts.append((r * math.cos(a), r * math.sin(a)))
    return _fan_prism(pts, height)


_W, _A = 0.007, 0.020  # the cross's half arm width and half span (as the primitives' cross)
CROSS = [(_A, -_W), (_A, _W), (_W, _W), (_W, _A), (-_W, _A), (-_W, _W), (-_A, _W), (-_A, -_W), (-_W, -_W), (-_W, -_A),
         (_W, -_A), (_W, -_W)]
ELL = [(-0.02, -0.02), (0.02, -0.02), (0.02, -0.005), (-0.005, -0.005), (-0.005, 0.02), (-0.02, 0.02)]  # kernel (-0.0125, -0.0125)


def _user_meshes():
    """``{file name: (mesh, order)}``: generated meshes in metres with their true order (0: revolution)."""
    trimesh = pytest.importorskip("trimesh")
    return {
        "box.stl": (trimesh.creation.box((0.06, 0.03, 0.02)), 2),
        "square.obj": (trimesh.creation.box((0.04, 0.04, 0.025)), 4),
        "hexagon.stl": (_fan_prism(_ngon(6, 0.02), 0.02), 6),
        "puck.stl": (trimesh.creation.cylinder(radius=0.02, height=0.03), 0),
        "ell.stl": (_fan_prism(ELL, 0.02, kernel=(-0.0125, -0.0125)), 1),
        "cross.stl": (_fan_prism(CROSS, 0.02), 4),
        "triangle.ply": (_fan_prism(_ngon(3, 0.025), 0.02), 3),
    }


@pytest.fixture(scope="module")
def user_set(tmp_path_factory):
    """The generated meshes loaded from one folder at their own size: ``{name: ObjectSpec}``."""
    d = tmp_path_factory.mktemp("user_meshes")
    for fname, (mesh, _) in _user_meshes().items():
        mesh.export(d / fname)
    return {o.name: o for o in load_mesh_folder(d)}


def test_mesh_symmetry_measured(user_set):
    got = {name: spec.symmetry for name, spec in user_set.items()}
    want = {fname.split(".")[0]: order for fname, (_, order) in _user_meshes().items()}
    assert got == want
    assert user_set["puck"].any_angle and not user_set["hexagon"].any_angle
    # the placement error is taken modulo the measured order, as for the built-in sets
    hexa = user_set["hexagon"].symmetry
    assert placement_error((0.0, 0.0, math.radians(60)), (0.0, 0.0, 0.0), symmetry=hexa)[1] == pytest.approx(0.0, abs=1e-9)
    assert placement_error((0.0, 0.0, math.radians(30)), (0.0, 0.0, 0.0), symmetry=hexa)[1] == pytest.approx(30.0)
    assert placement_error((0.0, 0.0, math.radians(90)), (0.0, 0.0, 0.0), symmetry=user_set["ell"].symmetry)[1] == pytest.approx(90.0)
    # a symmetric object's origin is on its axis: the triangle's corners are equally far from it
    # (its footprint's bounding-box centre is 6 mm off the axis)
    tri = user_set["triangle"].vertices[:, :2]
    r = np.sqrt((tri ** 2).sum(1))
    assert r.max() == pytest.approx(0.025, abs=1e-6) and np.sort(r)[-6:].min() == pytest.approx(0.025, abs=1e-6)


@pytest.mark.parametrize("name,mesh,order", [
    ("star", lambda: _fan_prism([((0.026 if k % 2 == 0 else 0.011) * math.cos(math.pi / 2 + math.pi * k / 5),
                                  (0.026 if k % 2 == 0 else 0.011) * math.sin(math.pi / 2 + math.pi * k / 5)) for k in range(10)], 0.018), 5),
    ("gear12", lambda: _gear(12), 12),
    ("gear16", lambda: _gear(16), 8),  # order 16 is above 12: its largest order in 1..12 is 8
    ("notched_square", lambda: _fan_prism([(-0.02, -0.02), (0.02, -0.02), (0.02, 0.016), (0.016, 0.016), (0.016, 0.02),
                                           (-0.02, 0.02)], 0.02), 1),  # a 4 mm notch in one corner breaks the order 4
])
def test_symmetry_order(name, mesh, order):
    from torchrl_pp.envs.symmetry import SYMMETRY_TOL, symmetry_order, symmetry_residual

    m = mesh()
    assert symmetry_order(m.vertices, m.faces) == order, name
    assert symmetry_order(m.vertices + np.array([0.3, -0.2, 0.1]), m.faces) == order, name  # wherever the mesh lies
    if order > 1:
        assert symmetry_residual(m.vertices, m.faces, 2 * math.pi / order) < SYMMETRY_TOL
    assert symmetry_residual(m.vertices, m.faces, 2 * math.pi / (order + 1)) > SYMMETRY_TOL  # the next order fails


def test_mesh_non_convex_keeps_parts(user_set):
    from torchrl_pp.envs.objects import hull_2d, _inside_hull

    assert len(user_set["box"].parts) == 1 and len(user_set["hexagon"].parts) == 1  # convex: one hull
    for name, notch in (("cross", (0.012, 0.012)), ("ell", (0.004, 0.004))):  # inside the hull, outside the shape
        spec = user_set[name]
        assert len(spec.parts) >= 2, name
        assert _inside_hull(spec.vertices[:, :2], np.array(notch))  # one hull would fill the notch ...
        assert not any(_inside_hull(p[:, :2], np.array(notch), margin=-0.001) for p in spec.parts), name  # ... the parts do not
        hull_area = 0.0
        for p in spec.parts:  # and the parts' footprints add up to about the shape's area, not its hull's
            h = hull_2d(p[:, :2])
            hull_area += 0.5 * abs(np.dot(h[:, 0], np.roll(h[:, 1], 1)) - np.dot(h[:, 1], np.roll(h[:, 0], 1)))
        area = {"cross": 2 * 0.040 * 0.014 - 0.014 ** 2, "ell": 0.040 * 0.015 + 0.015 * 0.025}[name]
        assert hull_area == pytest.approx(area, rel=0.25), name


def test_coacd_is_installed_and_quiet(tmp_path, capfd):
    pytest.importorskip("coacd", reason=None)  # a main dependency: this import must work
    _fan_prism(CROSS, 0.02).export(tmp_path / "cross.stl")
    capfd.readouterr()
    (spec,) = load_mesh_folder(tmp_path)
    out, err = capfd.readouterr()
    assert len(spec.parts) >= 2
    assert (out + err).count("\n") <= 1, (out + err)[:500]


def test_mesh_sidecar_overrides_symmetry(tmp_path):
    _fan_prism(_ngon(6, 0.02), 0.02).export(tmp_path / "nut.stl")
    assert load_mesh_folder(tmp_path)[0].symmetry == 6
    side = tmp_path / "nut.yaml"
    side.write_text("symmetry: 2  # the user knows better\n")
    assert load_mesh_folder(tmp_path)[0].symmetry == 2
    side.write_text("symmetry: .inf\n")
    nut = load_mesh_folder(tmp_path)[0]
    assert nut.symmetry == 0 and nut.any_angle
    assert load_mesh_folder(tmp_path, symmetry={"nut": 3})[0].symmetry == 3  # the argument beats the file
    for bad in ("symetry: 6\n", "symmetry: six\n", "symmetry: -1\n", "[6]\n"):
        side.write_text(bad)
        with pytest.raises(ValueError) as e:
            load_mesh_folder(tmp_path)
        assert "nut.yaml" in str(e.value) and "symmetry: 6" in str(e.value) and "\n" not in str(e.value), bad


def test_mesh_size_kept_or_rescaled(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    trimesh.creation.box((0.06, 0.03, 0.02)).export(tmp_path / "brick.stl")

    def extents(spec):
        return spec.vertices.max(0) - spec.vertices.min(0)

    kept = load_mesh_folder(tmp_path)[0]
    assert extents(kept) == pytest.approx([0.06, 0.03, 0.02], rel=1e-6)  # STL stores float32
    assert kept.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    scaled = load_mesh_folder(tmp_path, mesh_size=0.04)[0]
    assert extents(scaled) == pytest.approx([0.04, 0.02, 0.04 / 3], rel=1e-6)
    assert min(g.width for g in scaled.grasps) == pytest.approx(0.02, rel=1e-3)
    for bad in (0, -0.05, float("nan"), "5cm"):
        with pytest.raises(ValueError, match="mesh_size"):
            load_mesh_folder(tmp_path, mesh_size=bad)
    # PickPlaceEnv passes it through to the catalogue it builds from the folder
    from torchrl_pp.envs import PickPlaceEnv

    assert extents(PickPlaceEnv(object_set=str(tmp_path), num_objects=1, noise=False).catalogue[0]) == pytest.approx(
        [0.06, 0.03, 0.02], rel=1e-6)
    env = PickPlaceEnv(object_set=str(tmp_path), mesh_size=0.04, num_objects=1, noise=False)
    assert extents(env.catalogue[0]) == pytest.approx([0.04, 0.02, 0.04 / 3], rel=1e-6)


@pytest.mark.parametrize("size,what", [
    ((60.0, 30.0, 20.0), "too wide for the gripper"),  # a 60 x 30 x 20 mm brick given in millimetres
    ((0.09, 0.10, 0.02), "too wide for the gripper"),  # 90 mm at its narrowest: over 86 mm less the clearance
    ((0.05, 0.30, 0.02), "bin"),  # a plank longer than the 24 cm bin
    ((0.03, 0.03, 0.20), "tall"),
])
def test_mesh_too_large_is_one_line_error(tmp_path, size, what):
    trimesh = pytest.importorskip("trimesh")
    trimesh.creation.box(size).export(tmp_path / "big.stl")
    with pytest.raises(ValueError) as e:
        load_mesh_folder(tmp_path)
    msg = str(e.value)
    assert "big.stl" in msg and what in msg and "mesh_size" in msg and "\n" not in msg, msg
    if what == "too wide for the gripper":
        assert "86 mm" in msg
    if what != "tall":  # the fix the message names works (a rescaled tall one stays too tall)
        spec = load_mesh_folder(tmp_path, mesh_size=0.05)[0]
        assert (spec.vertices.max(0) - spec.vertices.min(0))[:2].max() == pytest.approx(0.05)


def test_spread_grasps_lie_on_the_object_along_the_faces():
    """The oracle's spread grasps: on a part, along the contact faces (not the closing axis), over both
    sides of the face's centre, within the object's ends; none for a screw's explicit-height grasp."""
    import cv2

    from torchrl_pp.envs.oracle import PAD_HOLD, spread_grasp

    rng = np.random.default_rng(0)
    for spec in make_object_set("primitives"):
        for g in spec.grasps:
            d = np.array([math.cos(g.angle), math.sin(g.angle)])
            n = np.array([-d[1], d[0]])
            t = (spec.vertices[:, :2] - [g.x, g.y]) @ n
            shifts = []
            for _ in range(100):
                h = spread_grasp(spec, g, rng, 1.0)
                if h is None:
                    continue
                off = np.array([h.x - g.x, h.y - g.y])
                assert abs(off @ d) < 1e-9 and (h.angle, h.width) == (g.angle, g.width)
                assert t.min() + PAD_HOLD - 1e-9 <= off @ n <= t.max() - PAD_HOLD + 1e-9
                assert any(cv2.pointPolygonTest(cv2.convexHull(p[:, :2].astype(np.float32)), (h.x, h.y), False) >= 0
                           for p in spec.parts), (spec.name, h)
                shifts.append(off @ n)
            assert len(shifts) >= 50, spec.name
            if spec.name in ("cube", "cuboid", "cross", "oval"):  # symmetric about the face's centre
                assert min(shifts) < -0.005 and max(shifts) > 0.005, (spec.name, min(shifts), max(shifts))
            reach = max(abs(t.min() + PAD_HOLD), abs(t.max() - PAD_HOLD))
            for _ in range(20):  # a smaller spread stays nearer the centre
                h = spread_grasp(spec, g, rng, 0.25)
                assert h is None or math.hypot(h.x - g.x, h.y - g.y) <= 0.25 * reach + 1e-9
        assert spread_grasp(spec, spec.grasps[0], rng, 0.0) is None
    screw = make_object_set("screws")[0]
    assert spread_grasp(screw, screw.grasps[0], rng, 1.0) is None
