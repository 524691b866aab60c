"""An oracle pick-and-place policy from ground truth (tests, demos, the upper bound in evaluations).

:func:`oracle_action` reads the true object poses of a :class:`~torchrl_pp.envs.cell.Cell`
and returns the action ``(grasp_pose, primitive, place_pose)``: grasp a free, flat-lying object
whose type the goal still lacks at a parallel-face grasp of its shape and place it so that it
lands on its goal pose; else put another object aside at a free spot off the goal's slots
(de-cluttering), and a toppled object of a wanted type only as a last resort, since it cannot
land on its goal pose. :class:`PickPlaceEnv`
computes it after every step and exposes it as the observation keys
``oracle_grasp_pose``/``oracle_grasp_primitive``/``oracle_place_pose``, so :class:`OraclePolicy`
(which only copies those keys into the action) works unbatched, in ``SerialEnv`` and in
``ParallelEnv``.

Examples:
    >>> # doctest: +SKIP
    >>> env = PickPlaceEnv(seed=0)
    >>> td = env.rollout(3, OraclePolicy())
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_pp import keys as K
from torchrl_pp.geometry import BIN_HALF_SIZE, jaws_inside_bin, metric_to_pixel

from .cell import WALL_HEIGHT
from .gripper import FINGER_LENGTH, FINGER_THICKNESS, FINGER_WIDTH, OPENINGS, PALM_HALF

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    from .cell import Cell
    from .objects import GraspCandidate, ObjectSpec

__all__ = ["oracle_action", "spread_grasp", "OraclePolicy", "jaws_inside", "ORACLE_GRASP_POSE", "ORACLE_GRASP_PRIMITIVE",
           "ORACLE_PLACE_POSE", "ORACLE_FORCED"]

ORACLE_GRASP_POSE = "oracle_grasp_pose"
ORACLE_GRASP_PRIMITIVE = "oracle_grasp_primitive"
ORACLE_PLACE_POSE = "oracle_place_pose"
ORACLE_FORCED = "oracle_forced"  # (1,) bool: the oracle found no clear grasp and tries a blocked one

MAX_REACH = OPENINGS[-1] / 2 + FINGER_THICKNESS + 0.002  # m: jaw reach from the TCP
CLEARANCE = 0.004  # m: free space wanted on each side of the object inside the opening
TOPPLED_TILT = math.radians(20)  # above this tilt an object's planar pose means nothing
SEATED_TILT = math.radians(5)  # below this an object lies flat and can be put on its goal pose


def jaws_inside(x: float, y: float, theta: float, opening: float, *, z: float | None = None, margin: float = 0.0) -> bool:
    """Whether the open finger pads at bin-frame ``(x, y, theta)`` lie inside the bin.

    With the TCP height ``z`` given, the palm's footprint is checked too when the palm would
    come down below the wall top.
    """
    if not bool(jaws_inside_bin(torch.tensor([x, y, theta], dtype=torch.float64), opening,
                                bin_half_size=BIN_HALF_SIZE - margin)):
        return False
    if z is not None and z + FINGER_LENGTH < WALL_HEIGHT + 0.003:  # the palm comes below the wall top
        c, s = math.cos(theta), math.sin(theta)
        lim = BIN_HALF_SIZE - margin
        for u in (-PALM_HALF[0], PALM_HALF[0]):
            for v in (-PALM_HALF[1], PALM_HALF[1]):
                px, py = x + c * u - s * v, y + s * u + c * v
                if abs(px) > lim or abs(py) > lim:
                    return False
    return True


def _wrap_half(theta: float) -> float:
    """Wrap to [-pi/2, pi/2): a parallel gripper is the same after a half turn."""
    return (theta + math.pi / 2) % math.pi - math.pi / 2


def _pad_height(height, gx, gy, gth, opening, *, margin=0.002) -> float:
    """Highest point of the heightmap ``(H, W)`` under the open pads' footprints (plus ``margin``)."""
    c, s = math.cos(gth), math.sin(gth)
    us = np.linspace(-margin, FINGER_THICKNESS + margin, 5)
    vs = np.linspace(-FINGER_WIDTH / 2 - margin, FINGER_WIDTH / 2 + margin, 7)
    H, W = height.shape
    best = -1.0
    for sign in (-1.0, 1.0):
        u = sign * (opening / 2 + us)
        uu, vv = np.meshgrid(u, vs)
        px, py = gx + c * uu - s * vv, gy + s * uu + c * vv
        r, col = metric_to_pixel(px, py, size=H)
        r = np.clip(np.round(r).astype(int), 0, H - 1)
        col = np.clip(np.round(col).astype(int), 0, W - 1)
        best = max(best, float(height[r, col].max()))
    return best


def _clear_z(height, gx, gy, gth, opening, gz, top, *, tol=0.003, min_contact=0.005):
    """The grasp height, raised above whatever lies under the pads; ``None`` if that leaves too little contact."""
    if height is None:
        return gz
    ph = _pad_height(height, gx, gy, gth, opening)
    if ph <= gz + tol:
        return gz
    gz = ph + tol
    return gz if gz <= top - min_contact else None


def oracle_action(cell: Cell, grasp_bin: int, place_bin: int, goal_objects: Iterable[Sequence[float]],
                  rng: np.random.Generator, height: np.ndarray | None = None, *,
                  grasp_spread: float = 0.0) -> tuple[np.ndarray, int, np.ndarray, int, bool]:
    """The oracle action for the cell's current state (see :func:`_oracle_action`).

    When no object passes the jaw-clearance test on the heightmap, the oracle still tries the
    best remaining grasp (the fingers may meet a neighbour and stop on contact), as a robot
    would, rather than doing nothing.

    ``grasp_spread`` (0 to 1) moves each grasp along its contact faces to a random point, over
    that share of the length where the pads still hold the object (:func:`spread_grasp`); 0
    grasps at the faces' centre, which only an object model knows.
    """
    act = _oracle_action(cell, grasp_bin, place_bin, goal_objects, rng, height, grasp_spread=grasp_spread)
    if act[3] < 0 and height is not None:
        act = _oracle_action(cell, grasp_bin, place_bin, goal_objects, rng, None, covered_map=height, shuffle=True,
                             grasp_spread=grasp_spread)
        return (*act, act[3] >= 0)
    return (*act, False)


def _oracle_action(cell, grasp_bin: int, place_bin: int, goal_objects, rng: np.random.Generator, height=None,
                   covered_map=None, shuffle=False, grasp_spread=0.0):
    """The oracle action for the cell's current state.

    Args:
        cell: the :class:`~torchrl_pp.envs.cell.Cell`.
        grasp_bin, place_bin: bin indices.
        goal_objects: the current goal's objects as ``(catalogue_id, x, y, theta)`` (place-bin frame).
        rng: generator for the free-spot fallback.
        height: the grasp bin's current heightmap ``(H, W)`` for the jaw clearance test.

    Returns:
        ``(grasp_pose (4,), primitive, place_pose (4,), catalogue_id, forced)`` as numpy/int/bool;
        the catalogue id is -1 (and the poses a harmless unsafe default) when nothing is
        graspable; ``forced`` is True when no grasp passed the jaw-clearance test and the
        oracle tries a blocked one (random among the candidates).
    """
    objs = cell.objects_in(grasp_bin)
    poses = {id(o): cell.bin_pose(o, grasp_bin) for o in objs}
    place_objs = [(o, cell.bin_pose(o, place_bin)) for o in cell.objects_in(place_bin)]
    # goal slots not yet filled by an object of that type
    unfilled = []
    for g in goal_objects:
        cid, gx, gy, gth = g
        if not any(o.catalogue_id == cid and math.hypot(p[0] - gx, p[1] - gy) < 0.01 for o, p in place_objs):
            unfilled.append(g)
    wanted = {g[0] for g in unfilled}
    cands = []
    for o in objs:
        x, y, z, th, tilt = poses[id(o)]
        top = z + o.spec.height
        cmap = height if height is not None else covered_map
        if cmap is not None and _covered(o, grasp_bin, cmap):
            continue
        seated = tilt <= SEATED_TILT
        # a wanted type lying flat first; then the other types (putting them aside de-clutters);
        # a wanted type that leans or lies on its side last: it cannot land on its goal pose, and
        # its place would still be scored against that goal
        rank = 0 if (o.catalogue_id in wanted and seated) else (1 if o.catalogue_id not in wanted else 2)
        cands.append((rank, -top, o))  # then the highest: the least likely to be covered
    cands.sort(key=lambda t: t[:2])
    if shuffle:
        cands = [cands[i] for i in rng.permutation(len(cands))]
    for *_, o in cands:
        x, y, z, th, tilt = poses[id(o)]
        if tilt > TOPPLED_TILT:  # toppled or flipped: a generic grasp on its world footprint, put down anywhere
            for act in _generic_grasps(cell, o, grasp_bin, place_bin, rng, height, unfilled=unfilled):
                return act
            continue
        c, s = math.cos(th), math.sin(th)
        grasps = list(o.spec.grasps)
        if o.spec.any_angle:
            grasps = [type(g)(g.x, g.y, g.angle + a, g.width, g.z) for g in grasps for a in np.linspace(0, math.pi, 6, endpoint=False)]
        elif o.spec.symmetry > 1:  # the same grasp on the symmetric copies of the shape
            rots = [2 * math.pi * k / o.spec.symmetry for k in range(o.spec.symmetry)]
            grasps = [type(g)(math.cos(a) * g.x - math.sin(a) * g.y, math.sin(a) * g.x + math.cos(a) * g.y,
                              g.angle + a, g.width, g.z) for g in grasps for a in rots]
        if grasp_spread > 0:  # a spread grasp first, each face's centre as the fallback
            grasps = [h for g in grasps for h in (spread_grasp(o.spec, g, rng, grasp_spread), g) if h is not None]
        for g in grasps:
            for opening in [w for w in OPENINGS if w >= g.width + 2 * CLEARANCE]:
                act = _try(cell, o, g, opening, x, y, z, th, c, s, unfilled, place_bin, rng, height)
                if act is not None:
                    return act
        # no face grasp is clear: any narrow direction, still placed on the goal when the type is wanted
        for act in _generic_grasps(cell, o, grasp_bin, place_bin, rng, height, planar=(x, y, th), unfilled=unfilled):
            return act
    return np.array([0.0, 0.0, 0.3, 0.0], np.float32), 0, np.array([0.0, 0.0, 0.3, 0.0], np.float32), -1


PAD_HOLD = 0.006  # m: a spread grasp keeps the pads' centre this far inside the object's ends along the faces


def spread_grasp(spec: ObjectSpec, g: GraspCandidate, rng: np.random.Generator, spread: float, *,
                 tries: int = 4) -> GraspCandidate | None:
    """``g`` moved along its contact faces (perpendicular to the closing axis) to a uniformly drawn point.

    The point lies within ``spread`` of the object's extent along the faces through ``g``, at least
    :data:`PAD_HOLD` inside its ends, and on one of the object's parts; the width stays ``g``'s (the
    widest chord along the closing axis, so the same opening fits). Returns ``None`` for a grasp with
    an explicit height (a screw's shaft) or when no drawn point lies on the object.
    """
    if g.z is not None or spread <= 0:
        return None
    n = np.array([-math.sin(g.angle), math.cos(g.angle)])
    t = (spec.vertices[:, :2] - np.array([g.x, g.y])) @ n
    lo, hi = spread * (float(t.min()) + PAD_HOLD), spread * (float(t.max()) - PAD_HOLD)
    if lo >= hi:
        return None
    for _ in range(tries):
        v = float(rng.uniform(lo, hi))
        x, y = g.x + n[0] * v, g.y + n[1] * v
        if any(_inside_part(p[:, :2], x, y) for p in spec.parts):
            return type(g)(x, y, g.angle, g.width, None)
    return None


def _inside_part(xy: np.ndarray, x: float, y: float) -> bool:
    """Whether ``(x, y)`` lies inside the convex hull of a part's footprint points ``xy``."""
    hull = cv2.convexHull(xy.astype(np.float32))
    return cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0


def _world_vertices(o, bin_index):
    from .cell import BIN_CENTERS

    pose = o.entity.get_pose()
    R = pose.to_transformation_matrix()[:3, :3]
    return o.spec.vertices @ R.T + np.asarray(pose.p) - np.asarray(BIN_CENTERS[bin_index])


def _covered(o, bin_index, height, tol=0.005) -> bool:
    """Whether the heightmap rises above the object's top inside its footprint (something lies on it)."""
    v = _world_vertices(o, bin_index)
    top = float(v[:, 2].max())
    ctr = v[:, :2].mean(0)
    pts = np.concatenate([ctr[None], ctr + 0.6 * (v[:, :2] - ctr)])
    H, W = height.shape
    r, c = metric_to_pixel(pts[:, 0], pts[:, 1], size=H)
    r = np.clip(np.round(r).astype(int), 0, H - 1)
    c = np.clip(np.round(c).astype(int), 0, W - 1)
    return bool(height[r, c].max() > top + tol)


def _generic_grasps(cell, o, grasp_bin, place_bin, rng, height, *, planar=None, unfilled=()):
    """Grasps of an object in any orientation from its true world vertices (narrowest directions first).

    With the object's planar pose ``planar = (x, y, theta)`` (an upright object) the place goes
    through :func:`_place_pose`, so a wanted type still lands on its goal slot; without it (a
    toppled object) the object is put down at a free spot.
    """
    v = _world_vertices(o, grasp_bin)
    xy, zmax = v[:, :2], float(v[:, 2].max())
    h = zmax - float(v[:, 2].min())
    cands = []
    for a in np.linspace(-math.pi / 2, math.pi / 2, 18, endpoint=False):
        d = np.array([math.cos(a), math.sin(a)])
        n = np.array([-d[1], d[0]])
        sd, sn = xy @ d, xy @ n
        w = float(sd.max() - sd.min())
        ctr = 0.5 * (sd.max() + sd.min()) * d + 0.5 * (sn.max() + sn.min()) * n
        cands.append((w, float(a), ctr))
    cands.sort(key=lambda t: t[0])
    for w, a, ctr in cands[:6]:
        for opening in [q for q in OPENINGS if q >= w + 2 * CLEARANCE]:
            gz = zmax - min(0.012, 0.5 * h)
            gx, gy = float(ctr[0]), float(ctr[1])
            if not jaws_inside(gx, gy, a, opening, z=gz, margin=0.002):
                continue
            gz = _clear_z(height, gx, gy, a, opening, gz, zmax)
            if gz is None:
                continue
            dz = gz - float(v[:, 2].min())  # TCP above the object's bottom
            if planar is not None:
                place = _place_pose(cell, o, gx, gy, a, dz, planar, unfilled, place_bin, rng, opening)
                if place is None:
                    continue
            else:
                tx, ty = _free_target(cell, o, place_bin, rng, unfilled)
                place = np.array([tx, ty, max(dz - 0.003, 0.0), a], np.float32)
            yield np.array([gx, gy, gz, a], np.float32), OPENINGS.index(opening), place, o.catalogue_id
            return


def _try(cell, o, g, opening, x, y, z, th, c, s, unfilled, place_bin, rng, height):
    """One oracle grasp candidate with its place; ``None`` when unsafe or blocked."""
    prim = OPENINGS.index(opening)
    gth = _wrap_half(th + g.angle)
    h_obj = o.spec.top_height(g.x, g.y)
    depth = min(0.012, max(h_obj - 0.004, 0.5 * h_obj))
    if g.z is None:  # a flat-resting object: the grasp point from its planar pose
        gx, gy, gz = x + c * g.x - s * g.y, y + s * g.x + c * g.y, z + h_obj - depth
    else:  # explicit height (a screw's shaft axis): the grasp point through the full pose (tilt, roll)
        from .cell import BIN_CENTERS

        pose = o.entity.get_pose()
        R = pose.to_transformation_matrix()[:3, :3]
        w = R @ np.array([g.x, g.y, g.z]) + np.asarray(pose.p) - np.asarray(BIN_CENTERS[cell.which_bin(o)])
        gx, gy, gz = float(w[0]), float(w[1]), float(w[2])
    if not jaws_inside(gx, gy, gth, opening, z=gz, margin=0.002):
        return None
    top = gz + 0.5 * g.width if g.z is not None else z + h_obj  # explicit z: a round shaft of that width
    gz = _clear_z(height, gx, gy, gth, opening, gz, top)
    if gz is None:
        return None
    place = _place_pose(cell, o, gx, gy, gth, gz - z, (x, y, th), unfilled, place_bin, rng, opening)
    if place is None:
        return None
    return np.array([gx, gy, gz, gth], dtype=np.float32), prim, place, o.catalogue_id


def _free_target(cell, o, place_bin, rng, unfilled=()):
    """A free spot of the place bin for ``o``, off the goal's empty slots, where the open jaws still fit."""
    keep_clear = cell._placed_circles(place_bin) + [(gx, gy, cell.catalogue[cid].radius) for cid, gx, gy, _ in unfilled]
    tx, ty, _free = cell._free_spot(place_bin, o.spec, rng, keep_clear)
    lim = BIN_HALF_SIZE - MAX_REACH
    return float(np.clip(tx, -lim, lim)), float(np.clip(ty, -lim, lim))


def _place_pose(cell, o, gx, gy, gth, dz, planar, unfilled, place_bin, rng, opening):
    """The place pose that moves an upright object held at TCP ``(gx, gy, gth)`` onto its goal slot.

    Args:
        dz: TCP height above the object's bottom.
        planar: the object's ``(x, y, theta)`` in the grasp bin.
        unfilled: goal slots ``(catalogue_id, x, y, theta)`` still empty; with none of this type,
            a free spot at a random yaw.

    Returns:
        the place pose ``(4,)`` or ``None`` when the jaws would not fit inside the place bin.
    """
    x, y, th = planar
    target = next(((tx, ty, tth) for gcid, tx, ty, tth in unfilled if gcid == o.catalogue_id), None)
    if target is None:  # no goal slot for this type: a free spot away from the walls
        target = (*_free_target(cell, o, place_bin, rng, unfilled), float(rng.uniform(-math.pi, math.pi)))
    tx, ty, tth = target
    dth = tth - th
    cr, sr = math.cos(dth), math.sin(dth)
    rx, ry = gx - x, gy - y
    px, py = tx + cr * rx - sr * ry, ty + sr * rx + cr * ry
    pth = math.atan2(math.sin(gth + dth), math.cos(gth + dth))  # place yaw in [-pi, pi]: the held object turns with it
    pz = max(dz - 0.003, 0.0)
    if not jaws_inside(px, py, pth, opening, z=pz, margin=0.0):
        return None
    return np.array([px, py, pz, pth], dtype=np.float32)


class OraclePolicy(TensorDictModuleBase):
    """A TorchRL policy that copies the env's ground-truth oracle action into the action keys.

    Works for any batch size (unbatched, ``SerialEnv``, ``ParallelEnv``) since the env writes the
    oracle's action into its observations.

    Examples:
        >>> # doctest: +SKIP
        >>> from torchrl_pp.envs import PickPlaceEnv, OraclePolicy
        >>> env = PickPlaceEnv(seed=0)
        >>> env.rollout(2, OraclePolicy())["next", "reward"].shape
        torch.Size([2, 1])
    """

    in_keys = [ORACLE_GRASP_POSE, ORACLE_GRASP_PRIMITIVE, ORACLE_PLACE_POSE]
    out_keys = [K.GRASP_POSE, K.GRASP_PRIMITIVE, K.PLACE_POSE]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(K.GRASP_POSE, tensordict.get(ORACLE_GRASP_POSE).clone())
        tensordict.set(K.GRASP_PRIMITIVE, tensordict.get(ORACLE_GRASP_PRIMITIVE).clone())
        tensordict.set(K.PLACE_POSE, tensordict.get(ORACLE_PLACE_POSE).clone())
        return tensordict


class PerturbedOraclePolicy(OraclePolicy):
    """The oracle with its place moved by ``shift`` and turned by ``turn``: how much error a task
    tolerates (e.g. the peg board's holes, :func:`torchrl_pp.eval.insertion.insertion_tolerance`).

    Args:
        shift: distance (m) the place moves, in a direction drawn uniformly.
        turn: turn (rad) of the place about the TCP, either way at random.
        seed: seed of :attr:`generator`, the draws' stream (the evaluation reseeds it per scene).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"oracle_grasp_pose": torch.zeros(4), "oracle_grasp_primitive": torch.tensor(0),
        ...                  "oracle_place_pose": torch.tensor([0.01, 0.02, 0.01, 0.5])}, [])
        >>> p = PerturbedOraclePolicy(shift=0.002, turn=0.1, seed=0)(td)["action", "place_pose"]
        >>> round(float(torch.hypot(p[0] - 0.01, p[1] - 0.02)), 4), round(abs(float(p[3]) - 0.5), 4)
        (0.002, 0.1)
    """

    def __init__(self, *, shift: float = 0.0, turn: float = 0.0, seed: int = 0):
        super().__init__()
        if shift < 0 or turn < 0:
            raise ValueError(f"shift and turn must be >= 0 (their direction is drawn), got {shift} and {turn}")
        self.shift, self.turn = float(shift), float(turn)
        self.generator = torch.Generator().manual_seed(int(seed))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = super().forward(tensordict)
        pose = tensordict.get(K.PLACE_POSE)
        u = torch.rand(pose.shape[:-1] + (2,), generator=self.generator, dtype=torch.float64)
        phi = 2 * math.pi * u[..., 0]
        sign = torch.where(u[..., 1] < 0.5, -1.0, 1.0)
        pose[..., 0] += (self.shift * torch.cos(phi)).to(pose.dtype)
        pose[..., 1] += (self.shift * torch.sin(phi)).to(pose.dtype)
        pose[..., 3] += (sign * self.turn).to(pose.dtype)
        return tensordict
