"""Top-down orthographic depth cameras and the depth-noise model.

One camera hangs :data:`CAMERA_HEIGHT` above each bin's floor centre and looks straight down;
its orthographic view spans the :data:`torchrl_pp.geometry.CANVAS` canvas at
:data:`torchrl_pp.geometry.PIXEL_SIZE`, so a rendered picture *is* the heightmap of
:mod:`torchrl_pp.geometry` (row 0 = +y, column 0 = -x, metres above the bin floor,
invalid = 0). Channel 0 is height; with ``rgb=True`` three colour channels in [0, 1] follow.

Noise model (:class:`DepthNoise`, on by default, switch off with ``DepthNoise(enabled=False)``
or ``PickPlaceEnv(noise=False)``): per-pixel Gaussian height noise (sigma 1 mm), invalid
pixels (0) at depth discontinuities (a fraction of the pixels next to a height step above
8 mm, plus a "shadow" band on the lower side of each step, as a structured-light camera with
an offset projector would give) and a small camera pose jitter (0.5 mm translation,
0.1 deg yaw, drawn per picture).

A camera made with ``fine=F`` also renders, from the same (jittered) pose, a height picture ``F``
times finer over the same span (:attr:`TopDownCamera.fine_picture`, with the same noise model on
its own random stream, its shadow band ``F`` times as many pixels wide): a real camera's image
before it is scaled to the nets' resolution, for the place alignment
(:mod:`torchrl_pp.policy.place_alignment`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import sapien

from torchrl_pp.geometry import CANVAS, IN_HAND_PLANE, IN_HAND_SPAN, PIXEL_SIZE

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = ["TopDownCamera", "InHandCamera", "DepthNoise", "CAMERA_HEIGHT"]

CAMERA_HEIGHT = 1.0  # m above the bin floor


@dataclass
class DepthNoise:
    """Depth-camera noise model (see the module docstring).

    Args:
        enabled: switch the whole model on or off (off: exact heights, no jitter).
        sigma: Gaussian height noise (m).
        edge_step: a height step (m) between neighbours that counts as a discontinuity.
        edge_dropout: probability that a pixel at a discontinuity is invalid.
        shadow_px: width (pixels) of the invalid shadow band on the lower side of a step.
        jitter_xy: camera translation jitter, standard deviation (m).
        jitter_yaw: camera yaw jitter, standard deviation (rad).
    """

    enabled: bool = True
    sigma: float = 0.001
    edge_step: float = 0.008
    edge_dropout: float = 0.5
    shadow_px: int = 1
    jitter_xy: float = 0.0005
    jitter_yaw: float = math.radians(0.1)

    def apply(self, height: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy copy of a ``(H, W)`` heightmap (m)."""
        if not self.enabled:
            return height
        h = height + rng.normal(0.0, self.sigma, height.shape).astype(np.float32)
        pad = np.pad(height, 1, mode="edge")
        # step to the neighbour on the -x side (the projector sits on the +x side: shadows fall to -x of a step up)
        right = pad[1:-1, 2:] - height
        grad = np.maximum.reduce([np.abs(pad[1:-1, 2:] - height), np.abs(pad[1:-1, :-2] - height),
                                  np.abs(pad[2:, 1:-1] - height), np.abs(pad[:-2, 1:-1] - height)])
        edge = grad > self.edge_step
        invalid = edge & (rng.random(height.shape) < self.edge_dropout)
        shadow = right > self.edge_step
        for k in range(1, self.shadow_px):
            shadow[:, :-k] |= (right > self.edge_step)[:, k:]
        invalid |= shadow
        h = np.where(invalid, 0.0, h).astype(np.float32)  # noisy heights may dip below 0; exactly 0 = invalid
        return h


# SAPIEN's shader packs: "trivial" is one unlit pass that writes the camera-space position as floats;
# the "default" pack lights the colours, and its first picture in a process builds a BRDF lookup
# table, which on a CPU (lavapipe) takes 5-20 s. Heights read the same from both, to 4 micrometres
# (the default's position passes through a second, compositing pass); only colour pictures need light.
DEPTH_SHADER, COLOUR_SHADER = "trivial", "default"


def _ortho_camera(scene: sapien.Scene, name: str, pixels: int, span: float, near: float = 0.05,
                  far: float = CAMERA_HEIGHT + 0.5, *, colour: bool = False):
    """A square orthographic camera of ``pixels`` side over ``span`` metres, seeing from ``near`` to
    ``far`` ahead (by default from 5 cm to half a metre below the bin floor); ``colour``: lit colour
    pictures too (the slower shader pack)."""
    shaders = Path(sapien.__file__).parent / "vulkan_shader"  # the packs SAPIEN ships
    cam = sapien.render.RenderCameraComponent(pixels, pixels, str(shaders / (COLOUR_SHADER if colour else DEPTH_SHADER)))
    cam.set_fovy(1.0, compute_x=True)
    cam.near, cam.far = near, far
    mount = sapien.Entity()
    mount.add_component(cam)
    scene.add_entity(mount)
    mount.name = cam.name = name
    cam.set_orthographic_parameters(near, far, span / 2)
    return cam


def _camera_pose(position, forward, up) -> sapien.Pose:
    """A camera's pose from where it is and where it looks (SAPIEN: x forward, y left, z up)."""
    forward, up = np.asarray(forward, np.float64), np.asarray(up, np.float64)
    T = np.eye(4)
    T[:3, :3] = np.stack([forward, np.cross(up, forward), up], 1)
    T[:3, 3] = position
    return sapien.Pose(T)


def _heights(cam) -> np.ndarray:
    """A camera's picture as heights above the bin floor, ``(H, W)`` float32 (no reading: 0)."""
    cam.take_picture()
    z = cam.get_picture("Position")[..., 2]  # (H, W) camera space, OpenGL (-z forward)
    return np.clip(np.where(z < 0, CAMERA_HEIGHT + z, 0.0), 0.0, None).astype(np.float32)


class TopDownCamera:
    """An orthographic depth camera looking down at a bin.

    Args:
        scene: SAPIEN scene with a render system.
        center: world ``(x, y, z)`` of the bin floor's centre.
        name: camera name.
        size: image side (px), :data:`CANVAS` by default.
        pixel_size: metres per pixel.
        rgb: also return colour channels.
        fine: also render the height picture ``fine`` times finer (1: not), kept in
            :attr:`fine_picture` after every :meth:`capture`.

    Examples:
        >>> # doctest: +SKIP
        >>> cam = TopDownCamera(scene, center=(0.18, 0, 0))
        >>> cam.capture(noise=DepthNoise(enabled=False), rng=np.random.default_rng(0)).shape
        (1, 110, 110)
    """

    def __init__(self, scene: sapien.Scene, *, center: Sequence[float] | np.ndarray, name: str = "cam",
                 size: int = CANVAS, pixel_size: float = PIXEL_SIZE, rgb: bool = False, fine: int = 1):
        if int(fine) < 1:
            raise ValueError(f"fine must be a factor >= 1 (1: no fine picture), got {fine!r}")
        self.scene = scene
        self.center = np.asarray(center, dtype=np.float64)
        self.size = size
        self.pixel_size = pixel_size
        self.rgb = rgb
        self.cam = _ortho_camera(scene, name, size, size * pixel_size, colour=rgb)
        self.fine = int(fine)
        self.fine_camera = None
        self.fine_picture: np.ndarray | None = None  # (1, fine * size, fine * size) heights of the last capture
        if self.fine > 1:
            self.fine_camera = _ortho_camera(scene, f"{name}_fine", self.fine * size, size * pixel_size)
        self.set_jitter(0.0, 0.0, 0.0)

    def set_jitter(self, dx: float, dy: float, dyaw: float) -> None:
        # look down (-z world); image up = +y world
        pose = _camera_pose(self.center + np.array([dx, dy, CAMERA_HEIGHT]), (0.0, 0.0, -1.0),
                            (-math.sin(dyaw), math.cos(dyaw), 0.0))
        self.cam.entity.set_pose(pose)
        if self.fine_camera is not None:
            self.fine_camera.entity.set_pose(pose)

    def capture(self, *, noise: DepthNoise, rng: np.random.Generator, update: bool = True,
                fine_rng: np.random.Generator | None = None) -> np.ndarray:
        """Render the bin: ``(C, H, W)`` float32 heightmap (+ RGB), row 0 = +y.

        With ``fine > 1`` the fine picture is rendered too, its noise drawn from ``fine_rng``, so that
        ``rng``'s stream (and every coarse picture) is the same with or without it.
        """
        if noise.enabled and (noise.jitter_xy > 0 or noise.jitter_yaw > 0):
            j = rng.normal(0.0, 1.0, 3)
            self.set_jitter(j[0] * noise.jitter_xy, j[1] * noise.jitter_xy, j[2] * noise.jitter_yaw)
        if update:
            self.scene.update_render()
        height = noise.apply(_heights(self.cam), rng)
        if self.fine_camera is not None:
            if fine_rng is None:
                raise ValueError("a camera with fine > 1 needs fine_rng, the fine picture's noise stream")
            fine_noise = dataclasses.replace(noise, shadow_px=noise.shadow_px * self.fine)  # the same band in metres
            self.fine_picture = fine_noise.apply(_heights(self.fine_camera), fine_rng)[None]
        chans = [height[None]]
        if self.rgb:
            col = self.cam.get_picture("Color")[..., :3]
            chans.append(np.ascontiguousarray(np.transpose(col, (2, 0, 1))).astype(np.float32))
        return np.concatenate(chans, 0)


class InHandCamera:
    """An orthographic depth camera under the hand, looking up at what it holds (ours: the paper's
    cell has none; a real cell's would sit at a station between the bins).

    Its picture is the in-hand picture of :data:`torchrl_pp.geometry.IN_HAND_PLANE`: in the hand
    frame, centred on the TCP, :data:`~torchrl_pp.geometry.IN_HAND_SPAN` wide, each pixel how deep
    the lowest surface lies below a plane that far above the fingertips (0 where nothing is below
    it: the palm's underside, or nothing at all), with the depth-noise model of the bins' cameras
    (its pose jitter in the hand frame). Everything more than ``hang`` below the fingertips is
    clipped away, so the bin under the hand does not show: lift the hand that far above it first.

    Args:
        scene: SAPIEN scene with a render system.
        pixel_size: metres per pixel (the fine pictures', for the place refinement).
        name: camera name.
        hang: how far below the fingertips (m) a held object may reach and still be seen.

    Examples:
        >>> # doctest: +SKIP
        >>> look = InHandCamera(scene, pixel_size=PIXEL_SIZE / 3)
        >>> look.capture((0.18, 0.0, 0.25, 0.3), noise=DepthNoise(), rng=np.random.default_rng(0)).shape
        (1, 132, 132)
    """

    below = 0.30  # m: the camera sits this far under the TCP (any distance: it is orthographic)

    def __init__(self, scene: sapien.Scene, *, pixel_size: float, name: str = "in_hand", hang: float = 0.08):
        self.scene = scene
        self.pixel_size = float(pixel_size)
        self.size = int(round(IN_HAND_SPAN / self.pixel_size))
        self.cam = _ortho_camera(scene, name, self.size, self.size * self.pixel_size, near=self.below - hang,
                                 far=self.below + IN_HAND_PLANE + 0.1)

    def capture(self, tcp: Sequence[float] | np.ndarray, *, noise: DepthNoise, rng: np.random.Generator) -> np.ndarray:
        """The in-hand picture ``(1, size, size)`` float32 of the hand at world TCP pose ``(x, y, z, yaw)``."""
        x, y, z, yaw = (float(v) for v in tcp)
        dx = dy = dyaw = 0.0
        if noise.enabled and (noise.jitter_xy > 0 or noise.jitter_yaw > 0):
            j = rng.normal(0.0, 1.0, 3)
            dx, dy, dyaw = j[0] * noise.jitter_xy, j[1] * noise.jitter_xy, j[2] * noise.jitter_yaw
        c, s = math.cos(yaw), math.sin(yaw)
        at = np.array([x + c * dx - s * dy, y + s * dx + c * dy, z - self.below])
        # look up (+z); image up = the hand's +y. Seen from below the hand's +x is on the image's left:
        # the columns are flipped so the picture reads as one taken from above
        self.cam.entity.set_pose(_camera_pose(at, (0.0, 0.0, 1.0), (-math.sin(yaw + dyaw), math.cos(yaw + dyaw), 0.0)))
        self.scene.update_render()
        self.cam.take_picture()
        d = -self.cam.get_picture("Position")[..., 2]  # distance ahead, 0 where nothing was hit
        depth = np.where(d > 0, self.below + IN_HAND_PLANE - d, 0.0)
        depth = np.ascontiguousarray(np.clip(depth, 0.0, None)[:, ::-1]).astype(np.float32)
        return noise.apply(depth, rng)[None]
