"""The simulated robot cell: a table, two bins side by side, a camera over each, the gripper.

World frame: z up, the table top at ``z = 0``. Bin ``i``'s frame (:mod:`torchrl_pp.geometry`)
is the world frame shifted to :data:`BIN_CENTERS` ``[i]`` (its floor is the table top), so
bin-frame poses are world poses minus the bin centre and ``theta`` is the same angle. Bins
are 24 x 24 cm inside (``BIN_HALF_SIZE``), with 1 cm thick, 5 cm high walls; their centres are
36 cm apart, so the two 34.4 cm canvases do not overlap.

Physics: PhysX on the CPU, ``timestep`` 1/250 s, one worker (bitwise deterministic per seed).
Objects are wood (600 kg/m^3, friction 0.6) or steel screws; finger pads have friction 2.0.
The scene is rebuilt on every :meth:`Cell.build`, so a seed fully determines what follows.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import sapien
import sapien.physx as physx

from torchrl_pp.geometry import BIN_HALF_SIZE, PIXEL_SIZE

from .camera import DepthNoise, InHandCamera, TopDownCamera
from .gripper import ParallelGripper
from .objects import ObjectSpec

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

__all__ = ["Cell", "SimObject", "BIN_CENTERS", "WALL_HEIGHT", "WALL_THICKNESS"]

BIN_CENTERS = ((-0.18, 0.0, 0.0), (0.18, 0.0, 0.0))
WALL_HEIGHT = 0.05
WALL_THICKNESS = 0.01
REST_TILT_MIN = math.radians(0.5)  # a type that settles tilted more than this is pictured in goals as it rests

def _yaw_tilt(q) -> tuple[float, float]:
    """Yaw about z (rad) and tilt of the body z axis from vertical (rad) of a wxyz quaternion."""
    w, x, y, z = q
    r00 = 1 - 2 * (y * y + z * z)
    r10 = 2 * (x * y + w * z)
    r22 = 1 - 2 * (x * x + y * y)
    return math.atan2(r10, r00), math.acos(max(-1.0, min(1.0, r22)))


def _planar_pose(pose: sapien.Pose, spec: ObjectSpec, origin, *, centre: bool = False) -> tuple:
    """``(x, y, z, theta, tilt)`` of an object of type ``spec`` at world ``pose``, relative to ``origin``
    (a bin centre); :meth:`Cell.bin_pose` says what ``centre`` and ``theta`` are."""
    c = origin
    yaw, tilt = _yaw_tilt(pose.q)
    if centre:  # origin + R (0, 0, h/2): R's third column
        w, qx, qy, qz = pose.q
        half = spec.height / 2
        c = (c[0] - half * 2 * (qx * qz + w * qy), c[1] - half * 2 * (qy * qz - w * qx),
             c[2] - half * (1 - 2 * (qx * qx + qy * qy)))
    if spec.roll_x:  # heading and elevation of the symmetry axis (roll about it is free)
        w, qx, qy, qz = pose.q
        ax = (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + w * qz), 2 * (qx * qz - w * qy))
        yaw, tilt = math.atan2(ax[1], ax[0]), math.asin(min(1.0, abs(ax[2])))
    return (float(pose.p[0] - c[0]), float(pose.p[1] - c[1]), float(pose.p[2] - c[2]), yaw, tilt)


class SimObject:
    """One object in the scene: its spec, catalogue index and SAPIEN entity."""

    def __init__(self, spec: ObjectSpec, catalogue_id: int, entity: sapien.Entity):
        self.spec = spec
        self.catalogue_id = catalogue_id
        self.entity = entity
        self.body = entity.find_component_by_type(physx.PhysxRigidDynamicComponent)
        self.render_body = entity.find_component_by_type(sapien.render.RenderBodyComponent)

    @property
    def name(self) -> str:
        return self.spec.name


def _quat_yaw(theta: float) -> list:
    return [math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)]


class Cell:
    """The two-bin cell (see the module docstring).

    Args:
        catalogue: object types that may appear; ``object_id`` is an index into it.
        rgb: also render colour channels.
        noise: the depth-camera noise model.
        timestep: physics timestep (s).
        fine_images: every camera also renders its height picture this many times finer
            (:meth:`fine_picture`; 1: not), its noise on a stream of its own seeded by :meth:`build`.
        in_hand_look: also build a camera under the hand (:meth:`render_in_hand`), its noise on a
            stream of its own, at the fine pictures' pixel size (ours; the paper's cell has none).

    Examples:
        >>> # doctest: +SKIP
        >>> from torchrl_pp.envs.objects import make_object_set
        >>> cell = Cell(catalogue=make_object_set("primitives"))
        >>> cell.build(seed=0)
        >>> cell.spawn(0, [0, 1, 2], np.random.default_rng(0))
        >>> cell.render(0).shape
        (1, 110, 110)
    """

    def __init__(self, *, catalogue: list, rgb: bool = False, noise: DepthNoise | None = None, timestep: float = 1 / 250,
                 fine_images: int = 1, in_hand_look: bool = False):
        self.catalogue = list(catalogue)
        self.in_hand_look = bool(in_hand_look)
        self.fine_images = int(fine_images)
        self.rgb = rgb
        self.noise = noise if noise is not None else DepthNoise()
        self.timestep = timestep
        self.scene = None
        self.put_back_count = 0
        # Static fixtures rebuilt with the scene (e.g. :class:`~torchrl_pp.envs.peg_board.PegBoard`):
        # objects with ``build(cell) -> list[sapien.Entity]``.
        self.fixtures: list = []
        self._rest: dict = {}  # catalogue id -> how the type rests (:meth:`rest_pose`); the same for every build

    # ---------------------------------------------------------------- building
    def build(self, *, seed: int = 0) -> None:
        """(Re)build the scene from scratch: table, bins, cameras, gripper; no objects."""
        self.scene = sapien.Scene([physx.PhysxCpuSystem(), sapien.render.RenderSystem()])
        self.scene.set_timestep(self.timestep)
        self.scene.set_ambient_light([0.6, 0.6, 0.6])
        self.scene.add_directional_light([0.3, 0.2, -1.0], [0.8, 0.8, 0.8])
        self.wood = physx.PhysxMaterial(0.6, 0.6, 0.0)
        self.static_entities = set()
        b = self.scene.create_actor_builder()
        b.add_box_collision(sapien.Pose([0, 0, -0.025]), [0.6, 0.45, 0.025], material=self.wood)
        b.add_box_visual(sapien.Pose([0, 0, -0.025]), [0.6, 0.45, 0.025],
                         material=sapien.render.RenderMaterial(base_color=[0.5, 0.5, 0.55, 1]))
        self.table = b.build_static(name="table")
        self.walls = []
        for i, c in enumerate(BIN_CENTERS):
            b = self.scene.create_actor_builder()
            hs, t, h = BIN_HALF_SIZE, WALL_THICKNESS, WALL_HEIGHT
            for dx, dy, sx, sy in ((hs + t / 2, 0, t / 2, hs + t), (-hs - t / 2, 0, t / 2, hs + t),
                                   (0, hs + t / 2, hs, t / 2), (0, -hs - t / 2, hs, t / 2)):
                b.add_box_collision(sapien.Pose([dx, dy, h / 2]), [sx, sy, h / 2], material=self.wood)
                b.add_box_visual(sapien.Pose([dx, dy, h / 2]), [sx, sy, h / 2],
                                 material=sapien.render.RenderMaterial(base_color=[0.3, 0.3, 0.8, 1]))
            b.set_initial_pose(sapien.Pose(list(c)))
            self.walls.append(b.build_static(name=f"bin{i}"))
        self.static_entities = set(self.walls)
        for fixture in self.fixtures:
            self.static_entities |= set(fixture.build(self))
        self.cameras = [TopDownCamera(self.scene, center=c, name=f"cam{i}", rgb=self.rgb, fine=self.fine_images)
                        for i, c in enumerate(BIN_CENTERS)]
        self.fine_rng = np.random.default_rng([int(seed), 1])  # the fine pictures' noise: the env's stream stays as it is
        self.in_hand_camera = InHandCamera(self.scene, pixel_size=PIXEL_SIZE / self.fine_images) if self.in_hand_look else None
        self.in_hand_rng = np.random.default_rng([int(seed), 2])
        self.gripper = ParallelGripper(self.scene, park=(0.0, 0.55, 0.35))
        self.objects: list[SimObject] = []
        self._ghosts: dict = {}
        self._cooked: dict = {}
        self.put_back_count = 0

    def _shapes(self, spec: ObjectSpec):
        """Convex collision shapes of a spec, and the triangles for its visual."""
        out = []
        for part in spec.parts:
            s = physx.PhysxCollisionShapeConvexMesh(np.asarray(part, np.float32), np.ones(3, np.float32), self.wood)
            s.set_density(spec.density)
            out.append(s)
        return out

    def _render_shapes(self, spec: ObjectSpec, shapes):
        mat = sapien.render.RenderMaterial(base_color=list(spec.color))
        rs = []
        for s in shapes:
            v = np.asarray(s.get_vertices(), np.float32)
            t = np.asarray(s.get_triangles(), np.uint32)
            n = np.zeros_like(v)
            rs.append(sapien.render.RenderShapeTriangleMesh(v, t, n, np.zeros((len(v), 2), np.float32), mat))
        return rs

    def add_object(self, catalogue_id: int, pose: sapien.Pose) -> SimObject:
        spec = self.catalogue[catalogue_id]
        e = sapien.Entity()
        e.set_name(f"{spec.name}_{len(self.objects)}")
        body = physx.PhysxRigidDynamicComponent()
        shapes = self._shapes(spec)
        for s in shapes:
            body.attach(s)
        e.add_component(body)
        rb = sapien.render.RenderBodyComponent()
        for r in self._render_shapes(spec, shapes):
            rb.attach(r)
        e.add_component(rb)
        e.set_pose(pose)
        self.scene.add_entity(e)
        obj = SimObject(spec, catalogue_id, e)
        self.objects.append(obj)
        return obj

    def remove_objects(self) -> None:
        """Take every object out of the scene (fixtures, bins and ghosts stay)."""
        for obj in self.objects:
            self.scene.remove_entity(obj.entity)
        self.objects = []

    def ghost(self, catalogue_id: int, k: int) -> sapien.Entity:
        """The ``k``-th render-only copy of an object type (for demonstrated goal images)."""
        key = (catalogue_id, k)
        if key not in self._ghosts:
            spec = self.catalogue[catalogue_id]
            e = sapien.Entity()
            rb = sapien.render.RenderBodyComponent()
            shapes = self._shapes(spec)
            for r in self._render_shapes(spec, shapes):
                rb.attach(r)
            e.add_component(rb)
            e.set_pose(sapien.Pose([0, 0, -5]))
            self.scene.add_entity(e)
            self._ghosts[key] = e
        return self._ghosts[key]

    def hide_ghosts(self) -> None:
        for e in self._ghosts.values():
            e.set_pose(sapien.Pose([0, 0, -5]))

    # ---------------------------------------------------------------- state
    def bin_pose(self, obj: SimObject, bin_index: int | None = None, *,
                 centre: bool = False) -> tuple[float, float, float, float, float]:
        """Object pose ``(x, y, z, theta, tilt)`` in a bin's frame (its own bin by default).

        ``centre``: the position is the object's centre (half its height along its own z axis above its
        origin) instead of its origin, which lies on the face it rests on upright. The two coincide
        while it stands upright and are half its height apart once it lies on a side (a 40 mm cube:
        20 mm): the placement error is measured at the centre, where the images see the object.
        """
        if bin_index is None:
            bin_index = self.which_bin(obj)
        return _planar_pose(obj.entity.get_pose(), obj.spec, BIN_CENTERS[max(bin_index, 0)], centre=centre)

    def which_bin(self, obj: SimObject, margin: float = 0.0) -> int:
        """Index of the bin whose inner area holds the object's origin (below 20 cm), or -1."""
        p = obj.entity.get_pose().p
        for i, c in enumerate(BIN_CENTERS):
            if abs(p[0] - c[0]) < BIN_HALF_SIZE - margin and abs(p[1] - c[1]) < BIN_HALF_SIZE - margin and -0.01 < p[2] < 0.2:
                return i
        return -1

    def objects_in(self, bin_index: int) -> list:
        return [o for o in self.objects if self.which_bin(o) == bin_index]

    def settle(self, *, max_time: float = 1.0, min_time: float = 0.05, speed: float = 0.002) -> int:
        """Step until every object is at rest (or ``max_time``)."""
        n_min = int(min_time / self.timestep)
        for i in range(int(max_time / self.timestep)):
            self.scene.step()
            if i >= n_min and i % 5 == 0:
                if all(np.linalg.norm(o.body.linear_velocity) < speed and np.linalg.norm(o.body.angular_velocity) < 0.05
                       for o in self.objects):
                    return i + 1
        return int(max_time / self.timestep)

    def _free_spot(self, bin_index, spec, rng, placed, tries=30):
        r = spec.radius
        lim = BIN_HALF_SIZE - r - 0.004
        for _ in range(tries):
            x, y = rng.uniform(-lim, lim, 2)
            if all((x - px) ** 2 + (y - py) ** 2 > (r + pr + 0.003) ** 2 for px, py, pr in placed):
                return float(x), float(y), True
        x, y = rng.uniform(-lim, lim, 2)
        return float(x), float(y), False

    def _placed_circles(self, bin_index):
        out = []
        for o in self.objects_in(bin_index):
            x, y, *_ = self.bin_pose(o, bin_index)
            out.append((x, y, o.spec.radius))
        return out

    def spawn(self, bin_index: int, catalogue_ids: Iterable[int], rng: np.random.Generator, *,
              settle: bool = True) -> list[SimObject]:
        """Add objects to a bin, resting flat with uniform random yaw; overlapping ones drop onto the pile."""
        placed = self._placed_circles(bin_index)
        c = BIN_CENTERS[bin_index]
        drop_z = 0.0
        new = []
        for cid in catalogue_ids:
            spec = self.catalogue[int(cid)]
            x, y, free = self._free_spot(bin_index, spec, rng, placed)
            yaw = float(rng.uniform(-math.pi, math.pi))
            if free:
                z = 0.0005
                placed.append((x, y, spec.radius))
            else:
                drop_z += spec.height + 0.005
                z = 0.045 + drop_z
            new.append(self.add_object(int(cid), sapien.Pose([c[0] + x, c[1] + y, c[2] + z], _quat_yaw(yaw))))
        if settle:
            self.settle(max_time=1.5 if drop_z > 0 else 0.3)
        return new

    def put_back(self, obj: SimObject, bin_index: int, rng: np.random.Generator, *, count: bool = True) -> None:
        """Put an object that left the bins (or is unstable) back, resting flat at a free spot
        (dropped onto the pile where none is free); ``count`` adds it to ``put_back_count``."""
        spec = obj.spec
        x, y, free = self._free_spot(bin_index, spec, rng, self._placed_circles(bin_index))
        c = BIN_CENTERS[bin_index]
        yaw = float(rng.uniform(-math.pi, math.pi))
        z = 0.0005 if free else 0.05 + spec.height
        obj.body.set_linear_velocity([0, 0, 0])
        obj.body.set_angular_velocity([0, 0, 0])
        obj.entity.set_pose(sapien.Pose([c[0] + x, c[1] + y, c[2] + z], _quat_yaw(yaw)))
        self.put_back_count += int(count)

    def stray_objects(self, max_tilt: float | None = None) -> list:
        """Objects to put back: outside both bins, still moving after settling, or (with
        ``max_tilt``) toppled beyond ``max_tilt`` with no other object nearby to lean on (lying
        on its side on the floor or against a wall; objects leaning on a pile are left alone)."""
        out = []
        for o in self.objects:
            b = self.which_bin(o)
            if b < 0 or np.linalg.norm(o.body.linear_velocity) > 0.05:
                out.append(o)
            elif max_tilt is not None:
                x, y, z, _, tilt = self.bin_pose(o, b)
                if tilt > max_tilt and not any(
                        o2 is not o and math.hypot(x - p2[0], y - p2[1]) < o.spec.radius + o2.spec.radius + 0.01
                        for o2 in self.objects_in(b) for p2 in [self.bin_pose(o2, b)]):
                    out.append(o)
        return out

    # ---------------------------------------------------------------- images
    def render(self, bin_index: int, *, rng: np.random.Generator, update: bool = True) -> np.ndarray:
        return self.cameras[bin_index].capture(noise=self.noise, rng=rng, update=update, fine_rng=self.fine_rng)

    def render_both(self, *, rng: np.random.Generator) -> list[np.ndarray]:
        self.scene.update_render()
        return [cam.capture(noise=self.noise, rng=rng, update=False, fine_rng=self.fine_rng) for cam in self.cameras]

    def render_in_hand(self) -> np.ndarray:
        """The in-hand picture ``(1, h, h)`` (:class:`~torchrl_pp.envs.camera.InHandCamera`) of the hand
        where it is now (its joints' positions: the world TCP pose)."""
        if self.in_hand_camera is None:
            raise RuntimeError("this cell has no camera under the hand: build it with Cell(in_hand_look=True)")
        q = self.gripper.qpos()
        return self.in_hand_camera.capture(q[:4], noise=self.noise, rng=self.in_hand_rng)

    def fine_picture(self, bin_index: int) -> np.ndarray | None:
        """The fine height picture ``(1, F H, F W)`` of the bin's last picture (``None`` with ``fine_images=1``)."""
        return self.cameras[bin_index].fine_picture

    def rest_pose(self, catalogue_id: int) -> sapien.Pose | None:
        """How an object of a type rests once set down flat at the origin, yaw 0 (``None``: it stays flat).

        Settled once per type in a physics scene of its own (a floor and the object alone), so the
        cell's simulation is not stepped. Types that settle within :data:`REST_TILT_MIN` of flat
        (every primitive and unknown shape) count as flat; a screw rests on its head and its tip,
        its axis tilted 4.8 deg and its centre 0.83 mm along it from where a flat one's would be.
        """
        if catalogue_id not in self._rest:
            scene = sapien.Scene([physx.PhysxCpuSystem()])
            scene.set_timestep(self.timestep)
            b = scene.create_actor_builder()
            b.add_box_collision(sapien.Pose([0, 0, -0.025]), [0.2, 0.2, 0.025], material=self.wood)
            b.build_static(name="floor")
            e = sapien.Entity()
            body = physx.PhysxRigidDynamicComponent()
            for shape in self._shapes(self.catalogue[catalogue_id]):
                body.attach(shape)
            e.add_component(body)
            e.set_pose(sapien.Pose([0, 0, 0.0005]))  # as :meth:`spawn` and :meth:`put_back` set one down
            scene.add_entity(e)
            for _ in range(int(1.5 / self.timestep)):
                scene.step()
            pose = e.get_pose()
            self._rest[catalogue_id] = pose if _yaw_tilt(pose.q)[1] > REST_TILT_MIN else None
        return self._rest[catalogue_id]

    def goal_copy_pose(self, catalogue_id: int, bin_index: int, x: float, y: float, theta: float) -> sapien.Pose:
        """World pose of a goal's copy of a type at slot ``(x, y, theta)`` of a bin: set down flat with
        its origin there and turned to ``theta``, then resting as the physics leaves it (:meth:`rest_pose`),
        so a goal pictures the object as an exact placement onto that slot would leave it."""
        c = BIN_CENTERS[bin_index]
        flat = sapien.Pose([c[0] + x, c[1] + y, c[2]], _quat_yaw(theta))
        rest = self.rest_pose(catalogue_id)
        return flat if rest is None else flat * rest

    def slot_centre(self, catalogue_id: int, bin_index: int, x: float, y: float, theta: float) -> tuple:
        """``(x, y, theta)`` that ``bin_pose(..., centre=True)`` reads for the goal's copy at slot ``(x, y, theta)``:
        the pose a placement onto that slot is measured against (the slot itself for a type resting flat)."""
        if self.rest_pose(catalogue_id) is None:
            return (x, y, theta)
        px, py, _, th, _ = _planar_pose(self.goal_copy_pose(catalogue_id, bin_index, x, y, theta),
                                        self.catalogue[catalogue_id], BIN_CENTERS[bin_index], centre=True)
        return (px, py, th)

    def render_layout(self, bin_index: int, layout: Iterable[Sequence[float]], *, rng: np.random.Generator,
                      keep_existing: bool = False) -> np.ndarray:
        """Demonstrate a goal: set objects at ``layout`` poses in a bin, take the image, restore the bin.

        ``layout`` is a list of ``(catalogue_id, x, y, theta)`` in the bin frame: each object's origin
        (the face it rests on upright) and yaw. The objects are render-only copies resting as the
        real ones would (:meth:`goal_copy_pose`), so the real bin state is untouched (restored exactly).
        """
        hidden = []
        if not keep_existing:
            for o in self.objects_in(bin_index):
                if o.render_body is not None and o.render_body.visibility > 0:
                    o.render_body.visibility = 0.0
                    hidden.append(o)
        counts: dict = {}
        for cid, x, y, th in layout:
            k = counts.get(cid, 0)
            counts[cid] = k + 1
            self.ghost(int(cid), k).set_pose(self.goal_copy_pose(int(cid), bin_index, x, y, th))
        img = self.render(bin_index, rng=rng)
        self.hide_ghosts()
        for o in hidden:
            o.render_body.visibility = 1.0
        return img
