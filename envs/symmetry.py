"""Rotational symmetry of a mesh about its vertical axis, found from the mesh alone.

The placement-error metric (:func:`~torchrl_pp.envs.metrics.placement_error`) takes the rotation
error modulo ``2 pi / order``, so a user mesh needs its order: a hex nut turned by 60 deg is the
same physical state, not a 60 deg error. :func:`symmetry_order` finds it with the convention of
:class:`~torchrl_pp.envs.objects.ObjectSpec`: ``1`` = no symmetry, ``k`` = order ``k`` (2 to
:data:`MAX_ORDER`), ``0`` = a body of revolution (any turn leaves it the same).

Method: the surface is sampled (area-weighted, seeded, so the answer is deterministic) into a
dense reference set ``A`` and a sparse query set ``B``, both about the vertical axis through the
surface's centroid (which lies on any rotation axis of the surface). For a turn ``R`` the
residual is ``mean_nn(R B, A) - mean_nn(B, A)``, the mean nearest-neighbour distance of the
turned query points to the surface, less that of the unturned ones (the sampling's own spacing),
divided by the largest horizontal distance of a vertex from the axis. Symmetric turns read
about 0 (within ~0.0006 for exact shapes and 32-sided cylinders); the turns of the next-nearest
order read 0.004 (a 40 mm square with a 4 mm notch in one corner, a 12-tooth gear turned by
2 pi / 11) to 0.2 (a 2:1 box turned by 90 deg). A turn passes below :data:`SYMMETRY_TOL`.
The order is ``0`` when every turn of :data:`REVOLUTION_TURNS` (fine and coarse, none a
multiple of ``2 pi / k`` for any ``k <= 12``) passes, else the largest ``k <= MAX_ORDER`` whose
turn ``2 pi / k`` passes, as do the turns of its divisors; else ``1``.

Examples:
    >>> import trimesh
    >>> m = trimesh.creation.box((0.06, 0.03, 0.02))
    >>> symmetry_order(m.vertices, m.faces)
    2
    >>> c = trimesh.creation.cylinder(radius=0.02, height=0.03)
    >>> symmetry_order(c.vertices, c.faces)
    0
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["symmetry_order", "symmetry_residual", "surface_centroid", "MAX_ORDER", "SYMMETRY_TOL", "REVOLUTION_TURNS"]

MAX_ORDER = 12
SYMMETRY_TOL = 0.002  # residual (share of the horizontal radius) below which a turn counts as a symmetry
# turns (in full turns) that only a body of revolution passes: golden-ratio steps plus two fine ones
REVOLUTION_TURNS = (0.0114, 0.0314, 0.0902, 0.2361, 0.4721, 0.6180, 0.7082, 0.8541)
_N_REF, _N_QUERY = 32000, 2000  # the dense surface sample and the turned one
_N_REF_SCREEN, _N_QUERY_SCREEN = 8000, 1000  # a cheap first look (noise <= ~0.0016) that rejects clear failures
_SCREEN_MARGIN = 0.004


def _triangles(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"a mesh needs (n, 3) vertices and (m, 3) faces, got {v.shape} and {f.shape}")
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area > 0
    if not keep.any():
        raise ValueError("the mesh has no face with area")
    return tri[keep], area[keep]


def surface_centroid(vertices: ArrayLike, faces: ArrayLike) -> np.ndarray:
    """The area-weighted centroid ``(x, y, z)`` of a mesh's surface: on every rotation axis it has.

    Examples:
        >>> import trimesh
        >>> m = trimesh.creation.box((2.0, 1.0, 1.0))
        >>> surface_centroid(m.vertices + 1.0, m.faces).round(6).tolist()
        [1.0, 1.0, 1.0]
    """
    tri, area = _triangles(vertices, faces)
    return (area[:, None] * tri.mean(1)).sum(0) / area.sum()


def _sample(tri: np.ndarray, area: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    idx = rng.choice(len(tri), n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    t = tri[idx]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + w[:, None] * (t[:, 2] - t[:, 0])


def _mean_nn(query: np.ndarray, ref: np.ndarray, chunk: int = 250) -> float:
    """Mean distance from each query point to its nearest reference point (float32, coordinates <= 1)."""
    rr = (ref * ref).sum(1)
    total = 0.0
    for i in range(0, len(query), chunk):
        x = query[i:i + chunk]
        d2 = x @ ref.T
        d2 *= -2.0
        d2 += rr[None]
        total += float(np.sqrt(np.maximum(d2.min(1) + (x * x).sum(1), 0.0)).sum())
    return total / len(query)


def _turn(p: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    q = p.copy()
    q[:, 0] = c * p[:, 0] - s * p[:, 1]
    q[:, 1] = s * p[:, 0] + c * p[:, 1]
    return q


class _Residuals:
    """Residuals of turns of one mesh (cached), with a cheap screen before the accurate measure."""

    def __init__(self, vertices, faces, seed: int):
        tri, area = _triangles(vertices, faces)
        c = (area[:, None] * tri.mean(1)).sum(0) / area.sum()
        v = np.asarray(vertices, dtype=np.float64)[np.unique(np.asarray(faces, dtype=np.int64))] - c
        self.radius = float(np.sqrt((v[:, :2] ** 2).sum(1)).max())  # horizontal: the residual's unit
        scale = float(np.sqrt((v ** 2).sum(1)).max())  # 3D: keeps every coordinate within 1 (float32)
        rng = np.random.default_rng(seed)
        ref = ((_sample(tri, area, _N_REF, rng) - c) / scale).astype(np.float32)
        query = ((_sample(tri, area, _N_QUERY, rng) - c) / scale).astype(np.float32)
        self.unit = scale / max(self.radius, 1e-300)
        self.screen = (ref[:_N_REF_SCREEN], query[:_N_QUERY_SCREEN])
        self.full = (ref, query)
        self.base_screen = _mean_nn(self.screen[1], self.screen[0])
        self.base_full: float | None = None
        self.cache: dict = {}

    def __call__(self, angle: float, tol: float) -> float:
        key = round(angle % (2 * math.pi), 12)
        if key not in self.cache:
            ref, query = self.screen
            r = (_mean_nn(_turn(query, angle), ref) - self.base_screen) * self.unit
            if r <= tol + _SCREEN_MARGIN:
                ref, query = self.full
                if self.base_full is None:
                    self.base_full = _mean_nn(query, ref)
                r = (_mean_nn(_turn(query, angle), ref) - self.base_full) * self.unit
            self.cache[key] = r
        return self.cache[key]


def symmetry_residual(vertices: ArrayLike, faces: ArrayLike, angle: float, *, seed: int = 0) -> float:
    """The residual of turning a mesh by ``angle`` (rad) about its vertical axis (see the module).

    Returns about 0 for a turn that maps the surface onto itself, and a positive share of the
    horizontal radius otherwise.

    Examples:
        >>> import math, trimesh
        >>> m = trimesh.creation.box((0.04, 0.04, 0.02))
        >>> symmetry_residual(m.vertices, m.faces, math.pi / 2) < SYMMETRY_TOL < symmetry_residual(m.vertices, m.faces, math.pi / 4)
        True
    """
    return _Residuals(vertices, faces, seed)(float(angle), math.inf)


def symmetry_order(vertices: ArrayLike, faces: ArrayLike, *, max_order: int = MAX_ORDER, tol: float = SYMMETRY_TOL,
                   seed: int = 0) -> int:
    """The order of rotational symmetry of a mesh about the vertical (z) axis through its surface centroid.

    Args:
        vertices: ``(n, 3)`` vertex positions (any unit; z is the vertical axis).
        faces: ``(m, 3)`` vertex indices of the triangles.
        max_order: the highest finite order tried (a 24-tooth gear reads 12).
        tol: the residual below which a turn counts as a symmetry (see the module).
        seed: the surface sampling's seed (the same mesh and seed give the same answer).

    Returns:
        ``0`` for a body of revolution, else the order ``k`` in ``1..max_order`` (``1``: none).

    Examples:
        >>> import trimesh
        >>> m = trimesh.creation.box((0.04, 0.04, 0.02))
        >>> symmetry_order(m.vertices, m.faces)
        4
    """
    if int(max_order) < 1:
        raise ValueError(f"max_order must be >= 1, got {max_order!r}")
    res = _Residuals(vertices, faces, seed)
    if res.radius <= 0:
        return 0  # every point on the axis: a needle standing up turns onto itself
    passes = lambda k: res(2 * math.pi / k, tol) <= tol  # noqa: E731
    if all(res(2 * math.pi * t, tol) <= tol for t in REVOLUTION_TURNS):
        return 0
    for k in range(int(max_order), 1, -1):
        if passes(k) and all(passes(d) for d in range(2, k) if k % d == 0):
            return k
    return 1
