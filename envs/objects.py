"""Object sets of the simulated cell: the paper's wooden primitives, screws, unknown shapes, user meshes.

Every object is an :class:`ObjectSpec`: a list of convex parts (vertex arrays in the object
frame, metres), a rotational symmetry order about the object's z axis (used by the
placement-error metric), and oracle grasp candidates. The object frame has z up with the
resting face at ``z = 0`` and the origin on the symmetry axis (an asymmetric object's: the
footprint's centre), so a pose error between two object frames is the placement error.

Named sets (:func:`make_object_set`):

* ``"primitives"``: ~4 cm wooden blocks as in the paper: cube, cuboid, cylinder, triangular
  prism, cross, oval, semicircle, hexagon, L-block.
* ``"screws"``: M10x60-like hex screws (cylinder shaft plus a hexagonal head; steel).
* ``"unknown"``: shapes deliberately unlike the primitives (star, T-block, pentagon, wedge,
  ring, frustum) for generalisation tests.
* any folder path: every ``*.obj``, ``*.stl``, ``*.glb``, ``*.gltf``, ``*.ply`` mesh in it
  (:func:`load_mesh_folder`): kept at its own size in metres (or rescaled to ``mesh_size``),
  split into convex parts by coacd, its rotational symmetry measured from the mesh
  (:mod:`~torchrl_pp.envs.symmetry`) or read from a ``<name>.yaml`` sidecar file.

Examples:
    >>> from torchrl_pp.envs.objects import make_object_set
    >>> objs = make_object_set("primitives")
    >>> [o.name for o in objs][:3]
    ['cube', 'cuboid', 'cylinder']
    >>> objs[0].symmetry
    4
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_pp.errors import UserError

from .symmetry import surface_centroid, symmetry_order

__all__ = ["ObjectSpec", "make_object_set", "load_mesh_folder", "OBJECT_SETS", "GraspCandidate"]

OBJECT_SETS = ("primitives", "screws", "unknown")
MESH_SUFFIXES = (".obj", ".stl", ".glb", ".gltf", ".ply")


@dataclass(frozen=True)
class GraspCandidate:
    """An oracle grasp in the object frame: centre ``(x, y)`` (m), closing-axis angle (rad), width (m),
    and optionally the TCP height ``z`` in the object frame (default: 12 mm below the top)."""

    x: float
    y: float
    angle: float
    width: float
    z: float | None = None


@dataclass
class ObjectSpec:
    """One object type.

    Args:
        name: unique name within its set (also used in goal layout files).
        parts: convex parts, each ``(n, 3)`` vertices in the object frame (m), resting face at z=0.
        symmetry: rotational symmetry order about z (``0`` = continuous, ``1`` = none).
        grasps: oracle grasp candidates (closing axis and centre with parallel contact faces).
        density: kg/m^3 (wood ~600, steel 7800).
        color: RGBA in [0, 1] for rendering.
        any_angle: the object is round, so any closing angle works (cylinder, ring).
        roll_x: the object is symmetric about its local x axis (a screw's shaft); rolling about it
            is no topple, and its tilt is the x axis' elevation.
    """

    name: str
    parts: list
    symmetry: int = 1
    grasps: list = field(default_factory=list)
    density: float = 600.0
    color: tuple = (0.8, 0.6, 0.4, 1.0)
    any_angle: bool = False
    roll_x: bool = False  # rotationally symmetric about its local x axis (a screw): tilt = x-axis elevation

    @property
    def vertices(self) -> np.ndarray:
        return np.concatenate(self.parts, 0)

    @property
    def height(self) -> float:
        v = self.vertices
        return float(v[:, 2].max() - v[:, 2].min())

    @property
    def radius(self) -> float:
        """Largest horizontal distance of a vertex from the origin (m)."""
        v = self.vertices
        return float(np.sqrt((v[:, :2] ** 2).sum(1)).max())

    def top_height(self, x: float, y: float, r: float = 0.004) -> float:
        """Object-frame height of the top surface near ``(x, y)`` (max z of parts covering it)."""
        best = 0.0
        for p in self.parts:
            xy = p[:, :2]
            if _inside_hull(xy, np.array([x, y]), margin=r):
                best = max(best, float(p[:, 2].max()))
        return best or self.height


# --------------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------------
def _prism(poly, z0: float, z1: float) -> np.ndarray:
    poly = np.asarray(poly, dtype=np.float64)
    lo = np.c_[poly, np.full(len(poly), z0)]
    hi = np.c_[poly, np.full(len(poly), z1)]
    return np.concatenate([lo, hi], 0)


def _box(cx, cy, sx, sy, h, z0=0.0):
    hx, hy = sx / 2, sy / 2
    return _prism([(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)], z0, z0 + h)


def _ngon(n, r, phase=0.0, cx=0.0, cy=0.0):
    a = phase + 2 * math.pi * np.arange(n) / n
    return np.c_[cx + r * np.cos(a), cy + r * np.sin(a)]


def hull_2d(pts: np.ndarray) -> np.ndarray:
    """Monotone-chain convex hull of 2D points, counter-clockwise."""
    pts = np.unique(np.round(pts, 9), axis=0)
    if len(pts) < 3:
        return pts
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _inside_hull(xy: np.ndarray, q: np.ndarray, margin: float = 0.0) -> bool:
    h = hull_2d(xy)
    if len(h) < 3:
        return False
    for i in range(len(h)):
        a, b = h[i], h[(i + 1) % len(h)]
        e = b - a
        n = np.array([e[1], -e[0]]) / (np.linalg.norm(e) + 1e-12)  # outward for ccw
        if np.dot(q - a, n) > margin:
            return False
    return True


def auto_grasps(parts, max_width: float = 0.080, n_angles: int = 36) -> list:
    """Generic oracle grasps: the narrowest closing directions of the footprint's hull."""
    xy = np.concatenate(parts, 0)[:, :2]
    cands = []
    for a in np.linspace(0, math.pi, n_angles, endpoint=False):
        d = np.array([math.cos(a), math.sin(a)])
        n = np.array([-d[1], d[0]])
        s, t = xy @ d, xy @ n
        w = float(s.max() - s.min())
        c = 0.5 * (s.max() + s.min()) * d + 0.5 * (t.max() + t.min()) * n
        cands.append(GraspCandidate(float(c[0]), float(c[1]), float(a), w))
    cands.sort(key=lambda g: g.width)
    return [g for g in cands[:3] if g.width <= max_width] or cands[:1]


def _center(parts, axis=None):
    """Shift parts so the bottom is at z=0 and the origin is at ``axis`` ``(x, y)`` (default: the
    footprint's bounding-box centre)."""
    v = np.concatenate(parts, 0)
    if axis is None:
        axis = ((v[:, 0].max() + v[:, 0].min()) / 2, (v[:, 1].max() + v[:, 1].min()) / 2)
    off = np.array([float(axis[0]), float(axis[1]), v[:, 2].min()])
    return [p - off for p in parts]


# --------------------------------------------------------------------------------------------
# named sets
# --------------------------------------------------------------------------------------------
_WOOD = (0.80, 0.62, 0.40, 1.0)


def _primitives() -> list:
    G = GraspCandidate
    out = []
    out.append(ObjectSpec("cube", [_box(0, 0, 0.040, 0.040, 0.040)], 4, [G(0, 0, 0, 0.040), G(0, 0, math.pi / 2, 0.040)],
                          color=(0.85, 0.35, 0.30, 1)))
    out.append(ObjectSpec("cuboid", [_box(0, 0, 0.060, 0.030, 0.030)], 2, [G(0, 0, math.pi / 2, 0.030)],
                          color=(0.30, 0.55, 0.85, 1)))
    out.append(ObjectSpec("cylinder", [_prism(_ngon(48, 0.020), 0, 0.030)], 0, [G(0, 0, 0, 0.040)],
                          color=(0.35, 0.75, 0.40, 1), any_angle=True))
    # triangular prism lying on a rectangular face, axis along y: grasp the parallel end faces
    tri = np.array([[-0.020, 0.0], [0.020, 0.0], [0.0, 0.0346]])
    prism = np.concatenate([np.c_[tri[:, 0], np.full(3, -0.020), tri[:, 1]], np.c_[tri[:, 0], np.full(3, 0.020), tri[:, 1]]])
    out.append(ObjectSpec("triangular_prism", [prism], 2, [G(0, 0, math.pi / 2, 0.040)], color=(0.90, 0.75, 0.25, 1)))
    out.append(ObjectSpec("cross", [_box(0, 0, 0.040, 0.014, 0.020), _box(0, 0, 0.014, 0.040, 0.020)], 4,
                          [G(0, 0, 0, 0.040), G(0, 0, math.pi / 2, 0.040)], color=(0.65, 0.40, 0.80, 1)))
    ell = np.c_[0.025 * np.cos(np.linspace(0, 2 * math.pi, 48, endpoint=False)),
                0.015 * np.sin(np.linspace(0, 2 * math.pi, 48, endpoint=False))]
    out.append(ObjectSpec("oval", [_prism(ell, 0, 0.025)], 2, [G(0, 0, math.pi / 2, 0.030)], color=(0.95, 0.55, 0.20, 1)))
    r = 0.025
    semi = np.c_[r * np.cos(np.linspace(0, math.pi, 33)), r * np.sin(np.linspace(0, math.pi, 33)) - r / 2]
    out.append(ObjectSpec("semicircle", [_prism(semi, 0, 0.020)], 1, [G(0, 0, math.pi / 2, r)], color=(0.40, 0.80, 0.80, 1)))
    hexa = _ngon(6, 0.018 / math.cos(math.pi / 6))
    out.append(ObjectSpec("hexagon", [_prism(hexa, 0, 0.025)], 6, [G(0, 0, math.pi / 2, 0.036)], color=(0.75, 0.75, 0.30, 1)))
    L = _center([_box(0, -0.0125, 0.040, 0.015, 0.020), _box(-0.0125, 0.0075, 0.015, 0.025, 0.020)])
    out.append(ObjectSpec("l_block", L, 1, [G(0, -0.0125, 0, 0.040)], color=(0.55, 0.45, 0.35, 1)))
    for o in out:
        o.density = 600.0
    return out


def _screws() -> list:
    shaft_r, length, head_af, head_t = 0.005, 0.060, 0.017, 0.0064
    head_r = head_af / 2 / math.cos(math.pi / 6)
    ring = _ngon(20, shaft_r)  # (y, z) circle
    shaft = np.concatenate([np.c_[np.full(20, 0.0), ring], np.c_[np.full(20, length), ring]])
    hexring = _ngon(6, head_r, phase=math.pi / 6)
    head = np.concatenate([np.c_[np.full(6, -head_t), hexring], np.c_[np.full(6, 0.0), hexring]])
    parts = _center([shaft, head])
    xc = float((shaft[:, 0].mean()) - (np.concatenate([shaft, head])[:, 0].max() + np.concatenate([shaft, head])[:, 0].min()) / 2)
    spec = ObjectSpec("screw_m10x60", parts, 1, [GraspCandidate(xc, 0.0, math.pi / 2, 2 * shaft_r, head_r - 0.001)],
                      density=7800.0, color=(0.62, 0.64, 0.68, 1), roll_x=True)
    return [spec]


def _unknown() -> list:
    G = GraspCandidate
    out = []
    R, r = 0.026, 0.011
    inner = _ngon(5, r, phase=math.pi / 2 + math.pi / 5)
    star_parts = [_prism(inner, 0, 0.018)]
    for k in range(5):
        a = math.pi / 2 + 2 * math.pi * k / 5
        tip = (R * math.cos(a), R * math.sin(a))
        b1, b2 = inner[(k - 1) % 5], inner[k % 5]
        star_parts.append(_prism([tip, b1, b2], 0, 0.018))
    out.append(ObjectSpec("star", _center(star_parts), 5, [], color=(0.95, 0.85, 0.20, 1)))
    T = _center([_box(0, 0.0125, 0.050, 0.015, 0.022), _box(0, -0.0075, 0.016, 0.030, 0.022)])
    out.append(ObjectSpec("t_block", T, 1, [G(0, 0.0075 + 0.0125 - 0.0075, 0, 0.050)], color=(0.30, 0.70, 0.95, 1)))
    out.append(ObjectSpec("pentagon", _center([_prism(_ngon(5, 0.021, phase=math.pi / 2), 0, 0.022)]), 5, [],
                          color=(0.85, 0.30, 0.60, 1)))
    wedge_tri = np.array([[-0.025, 0.0], [0.025, 0.0], [-0.025, 0.028]])
    wedge = np.concatenate([np.c_[wedge_tri[:, 0], np.full(3, -0.016), wedge_tri[:, 1]],
                            np.c_[wedge_tri[:, 0], np.full(3, 0.016), wedge_tri[:, 1]]])
    out.append(ObjectSpec("wedge", _center([wedge]), 1, [G(0, 0, math.pi / 2, 0.032)], color=(0.50, 0.85, 0.50, 1)))
    ring_parts = []
    n = 10
    for k in range(n):
        a0, a1 = 2 * math.pi * k / n, 2 * math.pi * (k + 1) / n
        quad = [(0.014 * math.cos(a0), 0.014 * math.sin(a0)), (0.024 * math.cos(a0), 0.024 * math.sin(a0)),
                (0.024 * math.cos(a1), 0.024 * math.sin(a1)), (0.014 * math.cos(a1), 0.014 * math.sin(a1))]
        ring_parts.append(_prism(quad, 0, 0.015))
    out.append(ObjectSpec("ring", ring_parts, 0, [G(0, 0, 0, 0.048)], color=(0.90, 0.45, 0.45, 1), any_angle=True))
    lo = np.c_[_box(0, 0, 0.040, 0.040, 0.0)[:4, :2], np.zeros(4)]
    hi = np.c_[_box(0, 0, 0.024, 0.024, 0.0)[:4, :2], np.full(4, 0.026)]
    out.append(ObjectSpec("frustum", [np.concatenate([lo, hi])], 4, [G(0, 0, 0, 0.040)], color=(0.60, 0.50, 0.90, 1)))
    for o in out:
        if not o.grasps:
            o.grasps = auto_grasps(o.parts)
    return out


def load_mesh_folder(folder: str | os.PathLike, *, mesh_size: float | None = None, density: float = 600.0,
                     symmetry: dict | None = None, max_parts: int = 16) -> list[ObjectSpec]:
    """Load every mesh file in ``folder`` as an :class:`ObjectSpec`.

    Each mesh is taken as it lies in its file: z up, resting on its lowest point, in metres.
    Its size is kept unless ``mesh_size`` asks for a rescale. Non-convex meshes are split into
    convex parts by coacd (its console log silenced), for the physics and the pictures alike;
    convex ones stay one part.

    Rotational symmetry about the vertical axis (what the placement error is taken modulo) is
    measured from the mesh (:func:`~torchrl_pp.envs.symmetry.symmetry_order`: an order from 1 to
    12, or 0 for a body of revolution). A sidecar file next to the mesh, with the mesh's name and
    the suffix ``.yaml`` (``nut.yaml`` for ``nut.stl``), overrides it::

        symmetry: 6     # 1: none; k: the same after a turn by 360/k deg; 0 or .inf: a body of revolution

    ``symmetry=`` overrides both. A symmetric object's origin is on its symmetry axis (the
    surface's centroid); an asymmetric one's is the centre of its footprint's bounding box.

    Args:
        folder: directory with ``.obj``/``.stl``/``.glb``/``.gltf``/``.ply`` files, one object each.
        mesh_size: ``None`` (default): keep each mesh's own size, read as metres; a number:
            rescale each mesh so its largest horizontal side is that many metres.
        density: kg/m^3.
        symmetry: optional ``{name: order}`` (``0``: a body of revolution) that overrides the
            sidecar files and the measured orders.
        max_parts: cap for the convex decomposition.

    Raises:
        ValueError: a one-line message naming the file when it is not a usable mesh, when its
            sidecar file is not one ``symmetry:`` line, or when the object is too wide for the
            gripper's largest opening (:data:`~torchrl_pp.envs.gripper.OPENINGS`, less
            :data:`GRASP_CLEARANCE` a side), wider than the bin or taller than :data:`MAX_HEIGHT`
            (a mesh in millimetres reads 1000 times too large: give it in metres or pass ``mesh_size``).

    Examples:
        >>> import tempfile, trimesh
        >>> d = tempfile.mkdtemp()
        >>> _ = trimesh.creation.box((0.06, 0.03, 0.02)).export(d + "/brick.stl")
        >>> brick = load_mesh_folder(d)[0]
        >>> brick.name, brick.symmetry, round(float(brick.vertices[:, 0].max()), 3)
        ('brick', 2, 0.03)
        >>> round(float(load_mesh_folder(d, mesh_size=0.04)[0].vertices[:, 0].max()), 3)
        0.02
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"object set {str(folder)!r} is neither one of {OBJECT_SETS} nor a folder.", "name a set or a folder of .obj/.stl/.glb meshes")
    if mesh_size is not None and (isinstance(mesh_size, bool) or not isinstance(mesh_size, (int, float))
                                  or not math.isfinite(mesh_size) or mesh_size <= 0):
        raise UserError(f"mesh_size must be None (keep each mesh's size) or a side in metres > 0, got {mesh_size!r}.",
                        "pass e.g. mesh_size=0.05 for a 5 cm side")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise UserError(f"mesh folder {str(folder)!r} holds no {'/'.join(MESH_SUFFIXES)} file.", "put mesh files in it, one object each")
    symmetry = symmetry or {}
    return [_load_mesh(p, mesh_size, density, symmetry.get(p.stem), max_parts) for p in files]


GRASP_CLEARANCE = 0.004  # m: free space a grasp needs on each side of the object (the oracle's CLEARANCE)
MAX_HEIGHT = 0.15  # m: the tallest object; PickPlaceEnv refuses a TCP above 0.15 m, a grasp goes ~12 mm below the top
SIDECAR_SUFFIX = ".yaml"
_SYMMETRY_FIX = "write one line such as 'symmetry: 6' (1: none, 0 or .inf: a body of revolution)"


def _symmetry_value(value, where) -> int:
    """A symmetry order from a sidecar or the ``symmetry=`` mapping: an int >= 0, or infinity (0)."""
    if isinstance(value, str) and value.strip().lower() in ("inf", "infinity", ".inf"):
        return 0
    if isinstance(value, float) and math.isinf(value) and value > 0:
        return 0
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 0:
        return int(value)
    if isinstance(value, float) and value.is_integer() and value >= 0:
        return int(value)
    raise UserError(f"{where}: symmetry must be an order >= 0 or inf, got {value!r}.", _SYMMETRY_FIX)


def _sidecar_symmetry(path: Path) -> int | None:
    """The order a sidecar ``<mesh name>.yaml`` next to the mesh gives, or ``None`` without one."""
    side = path.with_suffix(SIDECAR_SUFFIX)
    if not side.is_file():
        return None
    import yaml

    try:
        data = yaml.safe_load(side.read_text())
    except yaml.YAMLError as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{side}: not valid YAML ({first}).", _SYMMETRY_FIX) from None
    if not isinstance(data, dict) or set(data) != {"symmetry"}:
        got = sorted(map(str, data)) if isinstance(data, dict) else type(data).__name__
        raise UserError(f"{side}: expected the one key 'symmetry', got {got}.", _SYMMETRY_FIX)
    return _symmetry_value(data["symmetry"], side)


def _narrowest_width(xy: np.ndarray, n_angles: int = 180) -> float:
    """The narrowest width of ``(n, 2)`` footprint points over closing directions (m): what the gripper must open to."""
    a = np.linspace(0, math.pi, n_angles, endpoint=False)
    s = xy @ np.stack([np.cos(a), np.sin(a)])
    return float((s.max(0) - s.min(0)).min())


def _check_fits(path: Path, v: np.ndarray, mesh_size) -> None:
    """One-line errors for an object (vertices ``v``, m) the gripper cannot grasp or the bin cannot hold."""
    from torchrl_pp.geometry import BIN_HALF_SIZE, OPENINGS

    fix = ("give the mesh in metres (one in millimetres reads 1000 times too large) or pass mesh_size "
           "(the largest horizontal side, m; e.g. 0.05)" if mesh_size is None else "pass a smaller mesh_size")
    xy = v[:, :2] - (v[:, :2].max(0) + v[:, :2].min(0)) / 2
    width = _narrowest_width(xy)
    if width + 2 * GRASP_CLEARANCE > max(OPENINGS):
        raise UserError(f"{path}: {1000 * width:.0f} mm wide at its narrowest, too wide for the gripper's "
                        f"{1000 * max(OPENINGS):.0f} mm opening ({1000 * GRASP_CLEARANCE:.0f} mm clearance a side).", fix)
    radius = float(np.sqrt((xy ** 2).sum(1)).max())
    if radius > BIN_HALF_SIZE:
        raise UserError(f"{path}: reaches {1000 * radius:.0f} mm from its centre, more than the bin's "
                        f"{1000 * BIN_HALF_SIZE:.0f} mm half side.", fix)
    height = float(v[:, 2].max() - v[:, 2].min())
    if height > MAX_HEIGHT:
        raise UserError(f"{path}: {1000 * height:.0f} mm tall, taller than the {1000 * MAX_HEIGHT:.0f} mm the hand reaches.", fix)


def _convex_parts(path: Path, mesh, max_parts: int) -> list:
    """Convex parts of a mesh: the hull if it is convex, else coacd's decomposition (quiet)."""
    hull_v, hull_vol = _convex_hull(np.asarray(mesh.vertices))
    if mesh.is_volume and hull_vol <= 1.02 * abs(float(mesh.volume)):
        return [hull_v]
    try:
        import coacd
    except ImportError:
        if mesh.is_volume and hull_vol > 1.15 * abs(mesh.volume):
            warnings.warn(f"{path.name}: coacd is not installed, using one convex hull for a non-convex mesh "
                          "(pip install coacd)", stacklevel=4)
        return [hull_v]
    try:
        coacd.set_log_level("off")  # else ~170 lines of progress per mesh on the console
        res = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)),
                              max_convex_hull=max_parts)
    except Exception as e:
        raise UserError(f"{path}: convex decomposition failed ({type(e).__name__}).", "repair or remove that file") from None
    return [np.asarray(vs, dtype=np.float64) for vs, _ in res if len(vs) >= 4]


def _load_mesh(path: Path, mesh_size: float | None, density: float, sym, max_parts: int) -> ObjectSpec:
    try:
        import trimesh
    except ImportError as e:  # pragma: no cover
        raise UserError("loading mesh files needs trimesh.", "pip install trimesh") from e
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as e:
        raise UserError(f"{path}: not a readable mesh ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}).", "repair or remove that file") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise UserError(f"{path}: mesh has no faces.", "repair or remove that file")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(v).all():
        raise UserError(f"{path}: mesh has non-finite vertices.", "repair or remove that file")
    ext = v.max(0) - v.min(0)
    if ext.min() <= 1e-9 or ext[:2].max() <= 0:
        raise UserError(f"{path}: mesh is flat or degenerate (extents {ext.tolist()}).", "repair or remove that file")
    mesh = mesh.copy()
    if mesh_size is not None:
        mesh.apply_scale(float(mesh_size) / float(ext[:2].max()))
    _check_fits(path, np.asarray(mesh.vertices, dtype=np.float64), mesh_size)
    if sym is not None:
        sym = _symmetry_value(sym, f"symmetry[{path.stem!r}]")
    else:
        sym = _sidecar_symmetry(path)
    if sym is None:
        sym = symmetry_order(mesh.vertices, mesh.faces)
    parts = _convex_parts(path, mesh, max_parts)
    parts = [p for p in parts if np.linalg.matrix_rank(p - p.mean(0), tol=1e-6) == 3]
    if not parts:
        raise UserError(f"{path}: no convex part with volume.", "repair or remove that file")
    axis = None if sym == 1 else surface_centroid(mesh.vertices, mesh.faces)[:2]
    parts = _center(parts, axis)
    return ObjectSpec(path.stem, parts, int(sym), auto_grasps(parts), density=density, color=(0.7, 0.7, 0.75, 1),
                      any_angle=sym == 0)


def _convex_hull(vertices: np.ndarray):
    """Convex hull vertices and volume, cooked by PhysX (no scipy needed)."""
    import sapien.physx as physx

    shape = physx.PhysxCollisionShapeConvexMesh(np.asarray(vertices, np.float32), np.ones(3, np.float32),
                                                physx.PhysxMaterial(0.5, 0.5, 0.0))
    v = np.asarray(shape.get_vertices(), np.float64)
    t = np.asarray(shape.get_triangles(), np.int64)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    vol = abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)
    return v, vol


def make_object_set(name_or_folder: str | os.PathLike = "primitives", **kwargs: Any) -> list[ObjectSpec]:
    """The object set of that name, or the meshes of a folder (see :func:`load_mesh_folder`).

    Examples:
        >>> len(make_object_set("screws"))
        1
    """
    if isinstance(name_or_folder, (list, tuple)):
        return list(name_or_folder)
    if name_or_folder == "primitives":
        return _primitives()
    if name_or_folder == "screws":
        return _screws()
    if name_or_folder == "unknown":
        return _unknown()
    return load_mesh_folder(name_or_folder, **kwargs)
