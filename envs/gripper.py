"""A floating parallel gripper with Franka-hand-like jaws, driven by PD joint drives.

The gripper is one SAPIEN articulation: a fixed base, prismatic x, y, z joints, a revolute
yaw joint and two prismatic fingers. Every joint has a force-limited PD drive; nothing is
teleported while the gripper holds an object (an *empty* gripper is moved between actions
by setting its joint positions, which touches nothing). Frames: the hand frame's origin is
the TCP, the tip of the closed fingers; the fingers close along the hand's x axis, so at
``theta = 0`` they close along the bin's x axis (:mod:`torchrl_pp.geometry`).

Jaws (document of the choice): pads 8 mm thick (closing axis) x 20 mm wide x 55 mm long (longer than the 5 cm bin walls are high,
so the palm never meets a wall), below a 110 x 40 x 50 mm palm; maximum opening 86 mm. The four pre-shaped openings
(primitives) are the paper's screw model's :data:`OPENINGS` = 25, 50, 70, 86 mm.

Grasp primitive (:meth:`ParallelGripper.grasp`): pre-shape, descend from above at the
target ``(x, y, theta)`` to ``z``, stopping when the z drive meets a contact force
(~15 N) and retracting :attr:`retract` (3 mm); close under force control (~20 N grip); lift to
the travel height; success = finger width > 5 mm and unchanged within 3 mm during the lift
(the paper's test). Place primitive (:meth:`ParallelGripper.place`): travel above the target,
lower to ``z`` stopping on contact, open to the pre-shape, retract. A guarded place (ours, for
tight fits such as the peg board's holes: ``place(..., max_contact_z=Z, search_radius=R)``) lowers
the last 3 cm slowly and stops at a lighter touch, and where it stops above ``Z`` (the object met a
rim, not the surface it should rest on) it lifts and lowers again at the points of a spiral around
the target, out to ``R``, until it goes deeper than ``Z``; none does: it releases at the target.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import sapien
import sapien.physx as physx

# one jaw model for the simulator and the policy's safety masks
from torchrl_pp.geometry import FINGER_THICKNESS, FINGER_WIDTH, OPENINGS

if TYPE_CHECKING:
    from collections.abc import Collection, Iterable, Sequence

__all__ = ["ParallelGripper", "OPENINGS", "FINGER_THICKNESS", "FINGER_WIDTH", "FINGER_LENGTH", "spiral_offsets"]

FINGER_LENGTH = 0.055
PALM_HALF = (0.055, 0.020, 0.025)
MAX_OPENING = 0.086


def spiral_offsets(radius: float, *, ring_step: float = 0.0007, spacing: float = 0.001) -> list:
    """The guarded place's search points: ``(dx, dy)`` offsets (m) on rings ``ring_step`` apart out to
    ``radius``, at most ``spacing`` apart along each ring (6 at least), the innermost first; without
    ``(0, 0)``, the target itself. Why these steps: a hole with 1 mm of clearance per side takes an
    object whose centre is within 1 mm of its own, so points 0.7 mm apart miss none.

    Examples:
        >>> len(spiral_offsets(0.0028)), [round(1000 * v, 1) for v in spiral_offsets(0.0028)[0]]
        (47, [0.7, 0.0])
        >>> spiral_offsets(0.0)
        []
    """
    out, k = [], 1
    while k * ring_step <= radius + 1e-9:
        r = k * ring_step
        n = max(6, int(math.ceil(2 * math.pi * r / spacing)))
        out += [(r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n)) for i in range(n)]
        k += 1
    return out


def _quat_axis_to_x(axis: str) -> list:
    """Quaternion (wxyz) rotating a joint frame's x axis onto the given parent axis."""
    if axis == "x":
        return [1, 0, 0, 0]
    if axis == "-x":
        return [0, 0, 0, 1]  # 180 deg about z
    if axis == "y":
        return [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]
    if axis == "z":
        return [math.cos(-math.pi / 4), 0, math.sin(-math.pi / 4), 0]
    raise ValueError(axis)


class ParallelGripper:
    """The floating gripper of the cell.

    Args:
        scene: the SAPIEN scene to build it in.
        park: world ``(x, y, z)`` where the empty gripper waits, outside both cameras' views.
        material: physical material of the finger pads (friction 2.0 by default).
        grip_force: closing force per finger (N).

    Examples:
        >>> # doctest: +SKIP
        >>> g = ParallelGripper(scene, park=(0, 0.5, 0.3))
        >>> g.teleport(0, 0, 0.2, 0.0, opening=0.05)
    """

    travel_z = 0.14        # m above the table while travelling
    approach_z = 0.10      # m: start of the descent above the target
    speed = 0.6            # m/s free-space speed
    descent_speed = 0.25   # m/s during approach
    contact_error = 0.0008  # m of z tracking error that means "contact" (~16 N with the default stiffness)
    retract = 0.003        # m retracted after a contact stop
    # The guarded place (place(..., max_contact_z=...)): a rim met at 8 cm/s and 16 N turns the held
    # object in the jaws by up to 7 deg (measured on the peg board), after which no hole takes it;
    # at 2 cm/s and 6 N it turns about 1 deg.
    guarded_speed = 0.02          # m/s over the last 3 cm
    guarded_contact_error = 0.0003  # m (~6 N)
    search_lift = 0.003           # m lifted above the contact before moving to the next search point

    def __init__(self, scene: sapien.Scene, *, park: Sequence[float] = (0.0, 0.5, 0.3),
                 material: physx.PhysxMaterial | None = None, grip_force: float = 20.0):
        self.scene = scene
        self.dt = scene.timestep
        self.park = tuple(float(v) for v in park)
        self.grip_force = float(grip_force)
        material = material or physx.PhysxMaterial(2.0, 2.0, 0.0)
        ab = scene.create_articulation_builder()
        base = ab.create_link_builder()
        base.set_name("gripper_base")
        chain = base
        self._stiff = {"x": 2e4, "y": 2e4, "z": 2e4, "yaw": 500.0}
        self._damp = {"x": 250.0, "y": 250.0, "z": 200.0, "yaw": 2.0}
        for name, axis, jtype, lim in (("x", "x", "prismatic", (-0.6, 0.6)), ("y", "y", "prismatic", (-0.4, 0.8)),
                                       ("z", "z", "prismatic", (-0.05, 0.8)), ("yaw", "z", "revolute", (-7.0, 7.0))):
            lb = ab.create_link_builder(chain)
            lb.set_name(f"gripper_{name}")
            q = _quat_axis_to_x(axis)
            lb.set_joint_properties(jtype, limits=[list(lim)], pose_in_parent=sapien.Pose(q=q), pose_in_child=sapien.Pose(q=q))
            lb.set_joint_name(f"joint_{name}")
            if name != "yaw":
                lb.set_mass_and_inertia(0.3, sapien.Pose(), [1e-3, 1e-3, 1e-3])
            chain = lb
        hand = chain  # the yaw link is the hand; its frame is the TCP
        hand.add_box_collision(sapien.Pose([0, 0, FINGER_LENGTH + PALM_HALF[2]]), PALM_HALF, material=material, density=300)
        hand.add_box_visual(sapien.Pose([0, 0, FINGER_LENGTH + PALM_HALF[2]]), PALM_HALF,
                            material=sapien.render.RenderMaterial(base_color=[0.9, 0.9, 0.9, 1]))
        self._finger_builders = []
        for side, axis in (("left", "-x"), ("right", "x")):
            fb = ab.create_link_builder(hand)
            fb.set_name(f"finger_{side}")
            q = _quat_axis_to_x(axis)
            fb.set_joint_properties("prismatic", limits=[[0.0, MAX_OPENING / 2]], pose_in_parent=sapien.Pose(q=q),
                                    pose_in_child=sapien.Pose(q=q))
            fb.set_joint_name(f"joint_finger_{side}")
            sign = -1.0 if side == "left" else 1.0
            half = (FINGER_THICKNESS / 2, FINGER_WIDTH / 2, FINGER_LENGTH / 2)
            fb.add_box_collision(sapien.Pose([sign * FINGER_THICKNESS / 2, 0, FINGER_LENGTH / 2]), half, material=material,
                                 density=1000)
            fb.add_box_visual(sapien.Pose([sign * FINGER_THICKNESS / 2, 0, FINGER_LENGTH / 2]), half,
                              material=sapien.render.RenderMaterial(base_color=[0.2, 0.2, 0.2, 1]))
        self.articulation = ab.build(fix_root_link=True)
        self.articulation.set_name("gripper")
        self.links = self.articulation.get_links()
        for link in self.links:
            link.disable_gravity = True
        self.link_entities = {link.entity for link in self.links}
        self.finger_links = [link for link in self.links if link.name.startswith("finger")]
        self.joints = {j.name: j for j in self.articulation.get_active_joints()}
        for key in ("x", "y", "z", "yaw"):
            self.joints[f"joint_{key}"].set_drive_properties(self._stiff[key], self._damp[key], 1e4 if key != "yaw" else 100.0)
        self.finger_stiffness = 2000.0
        for side in ("left", "right"):
            self.joints[f"joint_finger_{side}"].set_drive_properties(self.finger_stiffness, 40.0, 2.0 * self.grip_force)
        self._order = [j.name for j in self.articulation.get_active_joints()]
        self.teleport(*self.park, 0.0, opening=OPENINGS[-1])

    # ---------------------------------------------------------------- low level
    def _set_targets(self, x, y, z, yaw, vel=(0.0, 0.0, 0.0, 0.0)):
        for key, val, v in zip(("x", "y", "z", "yaw"), (x, y, z, yaw), vel):
            j = self.joints[f"joint_{key}"]
            j.set_drive_target(float(val))
            j.set_drive_velocity_target(float(v))

    def _set_fingers(self, half):
        for side in ("left", "right"):
            self.joints[f"joint_finger_{side}"].set_drive_target(float(half))

    def qpos(self) -> np.ndarray:
        return np.asarray(self.articulation.get_qpos(), dtype=np.float64)

    @property
    def width(self) -> float:
        """Current distance between the finger pads (m)."""
        q = self.qpos()
        return float(q[4] + q[5])

    def teleport(self, x: float, y: float, z: float, yaw: float, *, opening: float) -> None:
        """Set the *empty* gripper's joints directly (used only between actions)."""
        q = np.array([x, y, z, yaw, opening / 2, opening / 2], dtype=np.float32)
        self.articulation.set_qpos(q)
        self.articulation.set_qvel(np.zeros(6, dtype=np.float32))
        self._set_targets(x, y, z, yaw)
        self._set_fingers(opening / 2)
        self._target = np.array([x, y, z, yaw], dtype=np.float64)

    def _step(self, n=1):
        for _ in range(n):
            self.scene.step()

    def move(self, goal: Sequence[float] | np.ndarray, *, speed: float | None = None, stop_on_contact: bool = False,
             settle: float = 0.02, retract: float | None = None, contact_error: float | None = None) -> bool:
        """Drive the TCP along a straight line to ``goal = (x, y, z, yaw)`` (world).

        Returns ``True`` if it stopped on a contact (the z axis lagging more than ``contact_error``,
        default :attr:`contact_error`, behind its target going down), else ``False``.
        """
        speed = speed or self.speed
        contact_error = self.contact_error if contact_error is None else contact_error
        start = self._target.copy()
        goal = np.asarray(goal, dtype=np.float64)
        d = goal - start
        dist = max(float(np.linalg.norm(d[:3])), abs(float(d[3])) * 0.08)
        n = max(1, int(math.ceil(dist / (speed * self.dt))))
        vel = d / (n * self.dt)
        zi = 2
        for i in range(1, n + 1):
            tgt = start + d * (i / n)
            self._set_targets(*tgt, vel=vel)
            self._target = tgt
            self.scene.step()
            if stop_on_contact:
                q = self.articulation.get_qpos()
                if tgt[zi] - q[zi] < -contact_error:  # the hand lags behind going down: pushed up
                    self.last_contacts = self.touching()
                    self._hold_at(q, self.retract if retract is None else retract)
                    return True
        self._set_targets(*self._target)
        self._step(max(1, int(settle / self.dt)))
        return False

    def _hold_at(self, q, retract):
        tgt = np.array([self._target[0], self._target[1], q[2] + retract, self._target[3]], dtype=np.float64)
        self._target = tgt
        self._set_targets(*tgt)
        self._step(max(1, int(0.03 / self.dt)))

    def close(self, *, speed: float = 0.1, max_time: float = 0.6) -> float:
        """Close under force control; returns the finger width once the grip force is reached.

        Both finger targets ramp inwards at ``speed`` until the drive spring force reaches
        :attr:`grip_force` (the fingers are blocked by the object) or the fingers shut; the
        fingers are then held by springs around the contact (centred, coupled by symmetry).
        """
        q = self.qpos()
        half = 0.5 * (q[4] + q[5])
        lag = self.grip_force / self.finger_stiffness
        for _ in range(int(max_time / self.dt)):
            half -= speed * self.dt
            for side in ("left", "right"):
                j = self.joints[f"joint_finger_{side}"]
                j.set_drive_target(float(half))
                j.set_drive_velocity_target(-speed)
            self.scene.step()
            q = self.articulation.get_qpos()
            qm = 0.5 * (q[4] + q[5])
            if qm - half >= lag or qm < 5e-4:
                break
        qm = 0.5 * self.width
        for side in ("left", "right"):
            j = self.joints[f"joint_finger_{side}"]
            j.set_drive_target(float(qm - lag))
            j.set_drive_velocity_target(0.0)
        self._step(5)
        return self.width

    def open(self, opening: float, *, max_time: float = 0.15) -> None:
        self._set_fingers(opening / 2)
        self._step(int(max_time / self.dt))

    def touching(self) -> set:
        """Entities (other than the gripper) in contact with a gripper link right now."""
        out = set()
        for c in self.scene.get_contacts():
            e0, e1 = c.bodies[0].entity, c.bodies[1].entity
            if (e0 in self.link_entities) == (e1 in self.link_entities):
                continue
            if any(p.separation < 1e-3 for p in c.points):
                out.add(e1 if e0 in self.link_entities else e0)
        return out

    def held_entity(self, candidates: Collection[sapien.Entity]) -> sapien.Entity | None:
        """The candidate entity touched by both fingers, or ``None``."""
        touched = {0: set(), 1: set()}
        fl = [f.entity for f in self.finger_links]
        for c in self.scene.get_contacts():
            e0, e1 = c.bodies[0].entity, c.bodies[1].entity
            for k, f in enumerate(fl):
                if e0 is f and e1 in candidates:
                    touched[k].add(e1)
                elif e1 is f and e0 in candidates:
                    touched[k].add(e0)
        both = touched[0] & touched[1]
        if both:
            return next(iter(both))
        one = touched[0] | touched[1]
        return next(iter(one)) if one else None

    # ---------------------------------------------------------------- primitives
    def grasp(self, x: float, y: float, z: float, yaw: float, opening: float, *,
              obstacles: Iterable[sapien.Entity] = ()) -> dict:
        """Grasp primitive at world TCP pose ``(x, y, z, yaw)`` with a pre-shaped ``opening``.

        Returns a dict with ``success``, ``width``, ``collided`` (the approach touched an obstacle
        such as a bin wall: the action is aborted and reported unsafe) and ``contact_z``.
        """
        self.teleport(x, y, z + self.approach_z, yaw, opening=opening)
        self.last_contacts = set()
        stopped = self.move((x, y, z, yaw), speed=self.descent_speed, stop_on_contact=True)
        if stopped and obstacles and self.last_contacts & set(obstacles):
            self.move((x, y, self.travel_z, yaw))
            return {"success": False, "width": self.width, "collided": True, "contact_z": float(self.qpos()[2])}
        contact_z = float(self.qpos()[2])
        w_closed = self.close()
        self.move((x, y, self.travel_z, yaw), speed=0.4)
        w_lift = self.width
        success = w_lift > 0.005 and abs(w_lift - w_closed) < 0.003
        return {"success": bool(success), "width": w_lift, "collided": False, "contact_z": contact_z}

    def place(self, x: float, y: float, z: float, yaw: float, opening: float, *, max_contact_z: float | None = None,
              search_radius: float = 0.0) -> dict:
        """Place primitive: travel to above ``(x, y)``, lower to ``z`` (stop on contact), open, retract.

        Guarded (``max_contact_z`` given; ours): the last 3 cm at :attr:`guarded_speed`, stopping at
        :attr:`guarded_contact_error`; a stop above ``max_contact_z`` (world TCP height) starts the
        search over :func:`spiral_offsets` out to ``search_radius``, each point lifted
        :attr:`search_lift` above the last contact, moved to and lowered at; the first that stops
        below ``max_contact_z`` (or reaches ``z``) is where it releases, else it goes back to ``(x, y)``.

        Returns a dict with ``contact`` (the last descent stopped on a contact), ``contact_z`` (the
        first descent's TCP height at its end), ``probes`` (search points tried) and ``found``
        (``None`` without a search, else whether a point went deeper).
        """
        q = self._target
        self.move((q[0], q[1], self.travel_z, q[3]))
        self.move((x, y, self.travel_z, yaw))
        self.move((x, y, z + 0.03, yaw), speed=0.3, settle=0.0)
        guarded = max_contact_z is not None
        descend = dict(speed=self.guarded_speed if guarded else 0.08, stop_on_contact=True, settle=0.02, retract=0.0,
                       contact_error=self.guarded_contact_error if guarded else None)
        stopped = self.move((x, y, z, yaw), **descend)
        contact_z, probes, found, at = float(self.qpos()[2]), 0, None, (x, y)
        if guarded and stopped and contact_z > max_contact_z:
            found = False
            for off in spiral_offsets(search_radius) + [None]:  # None: back to the target
                lift = float(self.qpos()[2]) + self.search_lift
                self.move((*at, lift, yaw), speed=self.guarded_speed, settle=0.0)
                at = (x, y) if off is None else (x + off[0], y + off[1])
                self.move((*at, lift, yaw), speed=self.guarded_speed, settle=0.0)
                stopped = self.move((*at, z, yaw), **descend)
                if off is None:
                    break
                probes += 1
                if not stopped or float(self.qpos()[2]) <= max_contact_z:
                    found = True
                    break
        self.open(max(opening, self.width + 0.01))
        self.move((*at, z + 0.06, yaw), speed=0.3, settle=0.0)
        return {"contact": bool(stopped), "contact_z": contact_z, "probes": probes, "found": found}

    def raise_to(self, z: float) -> None:
        """Move the TCP straight up (or down) to height ``z`` (world), keeping ``x, y`` and yaw."""
        x, y, _, yaw = self._target
        self.move((x, y, z, yaw), speed=0.4)

    def go_park(self) -> None:
        self.teleport(*self.park, 0.0, opening=OPENINGS[-1])
