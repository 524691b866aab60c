"""A peg board for the insertion experiment (§IV-C, Table I): a plate with five shaped holes.

The board covers the place bin's floor (``thickness`` 10 mm) and has a hole for each of the
paper's five shapes, cut to the footprint of the matching primitive plus ``clearance`` per
side (1 mm by default):

=========  ====================  =============================================
hole       object                note
=========  ====================  =============================================
circle     ``cylinder``          48-gon, as the cylinder's mesh
triangle   ``triangular_prism``  our prism rests on a rectangular face, so its
                                 hole is that 40 x 40 mm footprint
square     ``cube``
oval       ``oval``
cross      ``cross``             non-convex: the union of its two arms
=========  ====================  =============================================

The plate is static convex geometry only: each hole sits in a square cell; the plate minus
the cells and every cell minus its hole (a union of convex polygons) are cut into convex
pieces by half-plane clipping (a convex region minus a convex polygon is the disjoint union
of ``region ∩ inside(e_1..e_{i-1}) ∩ outside(e_i)`` over the polygon's edges ``e_i``), each
extruded to a convex prism. Holes go through the plate, so an inserted object rests on the
bin floor (``z = 0``), 10 mm lower than anywhere on the board: :meth:`PegBoard.in_hole`
tests exactly that, plus the hole's centre within ``clearance + 2 mm``.

A goal is demonstrated by setting the object in its hole (:meth:`PegBoard.goal_layout`, a
layout for ``PickPlaceEnv(goal_mode="layout")``); the env renders it without touching the bin.

Examples:
    >>> from torchrl_pp.envs.objects import make_object_set
    >>> board = PegBoard(make_object_set("primitives"))
    >>> [h.shape for h in board.holes]
    ['square', 'circle', 'triangle', 'oval', 'cross']
    >>> hole = board.hole("square")
    >>> board.in_hole(hole, (hole.x, hole.y, 0.0005, hole.theta, 0.0))
    True
    >>> board.in_hole(hole, (hole.x + 0.005, hole.y, 0.0005, hole.theta, 0.0))
    False
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from torchrl_pp.geometry import BIN_HALF_SIZE

from .objects import ObjectSpec, hull_2d

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    import sapien

    from .cell import Cell

__all__ = ["PegBoard", "Hole", "HOLE_OBJECTS", "HOLE_CENTERS", "convex_difference"]

# paper's shape -> our primitive
HOLE_OBJECTS = {"square": "cube", "circle": "cylinder", "triangle": "triangular_prism", "oval": "oval", "cross": "cross"}
# bin-frame hole centres (m): two rows, inside the gripper's reach for every opening
HOLE_CENTERS = {"square": (-0.060, 0.032), "circle": (0.0, 0.032), "triangle": (0.060, 0.032),
                "oval": (-0.030, -0.032), "cross": (0.030, -0.032)}
CELL_HALF = 0.029  # half side of each hole's square cell (m)


@dataclass
class Hole:
    """One hole: its shape name, the object that fits, its pose in the bin frame and outline polygons."""

    shape: str
    object_name: str
    x: float
    y: float
    theta: float
    polygons: list = field(default_factory=list)  # convex (n, 2) outlines in the bin frame, clearance included


# --------------------------------------------------------------------------------------------
# 2D convex geometry
# --------------------------------------------------------------------------------------------
def _area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _clip(poly: np.ndarray, n: np.ndarray, d: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon with ``n . p <= d``."""
    out = []
    m = len(poly)
    for i in range(m):
        a, b = poly[i], poly[(i + 1) % m]
        da, db = float(n @ a) - d, float(n @ b) - d
        if da <= 0:
            out.append(a)
        if (da < 0 < db) or (db < 0 < da):
            out.append(a + (b - a) * (da / (da - db)))
    return np.array(out) if out else np.zeros((0, 2))


def _edges(poly: np.ndarray):
    """(outward normal, offset) of each edge of a counter-clockwise convex polygon: inside is ``n.p <= d``."""
    out = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        ln = float(np.linalg.norm(e))
        if ln < 1e-12:
            continue
        n = np.array([e[1], -e[0]]) / ln
        out.append((n, float(n @ a)))
    return out


def _offset(poly: np.ndarray, c: float) -> np.ndarray:
    """A counter-clockwise convex polygon grown by ``c`` (each edge moved out, consecutive lines intersected)."""
    lines = [(n, d + c) for n, d in _edges(poly)]
    out = []
    for i in range(len(lines)):
        (n1, d1), (n2, d2) = lines[i - 1], lines[i]
        A = np.array([n1, n2])
        if abs(np.linalg.det(A)) < 1e-12:
            continue
        out.append(np.linalg.solve(A, [d1, d2]))
    return np.array(out)


def convex_difference(region: np.ndarray, poly: np.ndarray, *, min_area: float = 1e-7) -> list:
    """Convex pieces of ``region \\ poly`` (both convex, counter-clockwise), slivers below ``min_area`` dropped.

    Examples:
        >>> sq = np.array([[-1.0, -1], [1, -1], [1, 1], [-1, 1]])
        >>> pieces = convex_difference(sq, 0.5 * sq)
        >>> round(sum(_area(p) for p in pieces), 6)
        3.0
    """
    pieces, rest = [], region
    for n, d in _edges(poly):
        out = _clip(rest, -n, -d)  # outside this edge
        if len(out) >= 3 and _area(out) > min_area:
            pieces.append(out)
        rest = _clip(rest, n, d)   # inside it: what the next edges cut
        if len(rest) < 3:
            break
    return pieces


def _overlaps(a: np.ndarray, b: np.ndarray) -> bool:
    for poly in (a, b):
        for n, d in _edges(poly):
            other = (a if poly is b else b) @ n
            if other.min() >= d - 1e-12:
                return False
    return True


def _subtract_all(regions: list, polys: list) -> list:
    for poly in polys:
        nxt = []
        for r in regions:
            nxt += convex_difference(r, poly) if _overlaps(r, poly) else [r]
        regions = nxt
    return regions


def _square(cx, cy, h):
    return np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]], dtype=np.float64)


def footprint_polygons(spec: ObjectSpec) -> list:
    """The object's footprint as convex counter-clockwise polygons (one per convex part), object frame."""
    polys = [hull_2d(np.asarray(p)[:, :2]) for p in spec.parts]
    return [p for p in polys if len(p) >= 3]


# --------------------------------------------------------------------------------------------
class PegBoard:
    """The insertion board (module docstring); a :class:`~torchrl_pp.envs.cell.Cell` fixture.

    Args:
        catalogue: object specs; must hold the objects of :data:`HOLE_OBJECTS` by name.
        bin_index: the bin it lies in (the place bin at reset: 1).
        clearance: gap per side between object and hole (m).
        thickness: plate thickness (m).
        shapes: which holes, in order (default all five).

    Examples:
        >>> env = PickPlaceEnv(goal_mode="layout", layouts=[board.goal_layout("cross")], spawn_ids=["cross"])  # doctest: +SKIP
        >>> env.cell.fixtures = [board]; td = env.reset()  # doctest: +SKIP
    """

    def __init__(self, catalogue: Iterable[ObjectSpec], *, bin_index: int = 1, clearance: float = 0.001,
                 thickness: float = 0.010, shapes: Sequence[str] = tuple(HOLE_OBJECTS)):
        by_name = {o.name: o for o in catalogue}
        missing = [HOLE_OBJECTS[s] for s in shapes if HOLE_OBJECTS[s] not in by_name]
        if missing:
            raise ValueError(f"the peg board needs objects {missing} in the catalogue")
        self.bin_index, self.clearance, self.thickness = int(bin_index), float(clearance), float(thickness)
        self.holes = []
        for s in shapes:
            spec = by_name[HOLE_OBJECTS[s]]
            x, y = HOLE_CENTERS[s]
            polys = [_offset(p, self.clearance) + np.array([x, y]) for p in footprint_polygons(spec)]
            if max(np.abs(np.concatenate(polys) - [x, y]).max(), 0) > CELL_HALF - 0.002:
                raise ValueError(f"object {spec.name!r} does not fit its {2 * CELL_HALF * 1000:.0f} mm hole cell")
            self.holes.append(Hole(s, spec.name, float(x), float(y), 0.0, polys))
        self.pieces = self._pieces()

    def hole(self, shape: str) -> Hole:
        for h in self.holes:
            if h.shape == shape or h.object_name == shape:
                return h
        raise KeyError(shape)

    def _pieces(self) -> list:
        half = BIN_HALF_SIZE - 0.0005
        cells = [_square(h.x, h.y, CELL_HALF) for h in self.holes]
        pieces = _subtract_all([_square(0.0, 0.0, half)], cells)
        for h, cell in zip(self.holes, cells):
            pieces += _subtract_all([cell], h.polygons)
        return pieces

    def goal_layout(self, shape: str) -> list:
        """The demonstrated goal: the shape's object set in its hole, ``[(name, x, y, theta)]``."""
        h = self.hole(shape)
        return [(h.object_name, h.x, h.y, h.theta)]

    def in_hole(self, hole: Hole, pose: Sequence[float], *, xy_tol: float | None = None,
                max_tilt: float = math.radians(10)) -> bool:
        """Whether an object at bin-frame ``pose`` ``(x, y, z, theta, tilt)`` sits inside ``hole``.

        Inside = resting below half the plate's thickness (only a hole lets it get there), upright
        within ``max_tilt``, and its centre within ``xy_tol`` (``clearance + 2 mm``) of the hole's.
        """
        x, y, z, _th, tilt = pose[:5]
        tol = self.clearance + 0.002 if xy_tol is None else xy_tol
        return bool(math.hypot(x - hole.x, y - hole.y) <= tol and z < 0.5 * self.thickness and tilt <= max_tilt)

    # ---------------------------------------------------------------- SAPIEN
    def build(self, cell: Cell) -> list[sapien.Entity]:
        """Add the board to ``cell``'s scene as one static entity; returns ``[entity]``."""
        import sapien
        import sapien.physx as physx

        from .cell import BIN_CENTERS

        c = BIN_CENTERS[self.bin_index]
        body = physx.PhysxRigidStaticComponent()
        rb = sapien.render.RenderBodyComponent()
        mat = sapien.render.RenderMaterial(base_color=[0.75, 0.6, 0.4, 1])
        for poly in self.pieces:
            v = np.concatenate([np.c_[poly, np.zeros(len(poly))], np.c_[poly, np.full(len(poly), self.thickness)]])
            s = physx.PhysxCollisionShapeConvexMesh(v.astype(np.float32), np.ones(3, np.float32), cell.wood)
            body.attach(s)
            sv = np.asarray(s.get_vertices(), np.float32)
            st = np.asarray(s.get_triangles(), np.uint32)
            rb.attach(sapien.render.RenderShapeTriangleMesh(sv, st, np.zeros_like(sv), np.zeros((len(sv), 2), np.float32), mat))
        e = sapien.Entity()
        e.set_name(f"peg_board{self.bin_index}")
        e.add_component(body)
        e.add_component(rb)
        e.set_pose(sapien.Pose(list(c)))
        cell.scene.add_entity(e)
        return [e]
