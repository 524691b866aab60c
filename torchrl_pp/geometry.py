"""Image geometry shared by the simulator and the learning side: one place for every convention.

Frames and units (used everywhere in torchrl-pp):

* **Bin frame**: origin at the centre of a bin's floor, x to the right and y away from the
  robot as seen in the top-down image, z up; metres. ``theta`` is the rotation about +z,
  counter-clockwise seen from above, radians. At ``theta = 0`` the gripper's fingers close
  along the bin frame's x axis.
* **Images**: top-down orthographic heightmaps of one bin, ``(C, H, W)`` with
  ``H = W = 110`` and ``PIXEL_SIZE = 3.125 mm`` (the canvas spans 34.4 cm and is centred on
  the bin). Channel 0 is the height above the bin floor in metres; invalid depth pixels are
  0. Row 0 is the image top, which is +y ("up" in the picture is away from the robot);
  column 0 is the image left, -x. Pixel centres sit at half-integer offsets, so pixel
  ``(r, c)`` covers ``x = (c + 0.5 - W/2) * s``, ``y = (H/2 - r - 0.5) * s``.
* **Windows**: a ``S x S`` (32) crop around a pose ``(x, y, theta)``, rotated with the
  gripper: window column axis = gripper x (closing direction), window rows go down = -gripper y.
  A fully-convolutional net on an image rotated by :func:`rotate_images` by ``theta`` sees
  at each valid-convolution output cell exactly the window of the pose returned by
  :func:`cell_to_pose`; that identity is what makes dense and windowed evaluation agree.

Examples:
    >>> import torch
    >>> from torchrl_pp import geometry as g
    >>> x, y = g.pixel_to_metric(torch.tensor(54.5), torch.tensor(54.5))
    >>> float(x), float(y)
    (0.0, 0.0)
    >>> img = torch.zeros(1, 1, 110, 110)
    >>> g.crop_windows(img, torch.zeros(1, 3)).shape
    torch.Size([1, 1, 32, 32])
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

PIXEL_SIZE = 0.003125  # m per pixel: the paper's 10 cm / 32 px
CANVAS = 110           # px: inference canvas side (34.4 cm)
WINDOW = 32            # px: training window side (10 cm)
GRASP_STRIDE = 2       # the Grasp NN trunk has one stride-2 conv: 6.25 mm per map cell
BIN_HALF_SIZE = 0.12   # m: half the inner side of a bin (0.24 m square)

# The parallel gripper, shared by the simulator (envs/gripper.py builds it) and the policy's
# safety masks, so both sides refuse the same poses.
OPENINGS = (0.025, 0.050, 0.070, 0.086)  # m: pre-shaped openings, one per grasp primitive
FINGER_THICKNESS = 0.008  # m: finger extent along the closing direction, outside the opening
FINGER_WIDTH = 0.020      # m: finger extent across the closing direction
# The in-hand picture (a look up at the held object from under the hand, ``PickPlaceEnv(in_hand_look=True)``,
# :mod:`torchrl_pp.envs.in_hand_alignment`): a heightmap in the hand frame (centre = TCP, row 0 = the hand's +y,
# column 0 = its -x, as a top-down picture of the held object would be), each pixel the depth of the
# lowest surface below a plane IN_HAND_PLANE above the fingertips (0: nothing below that plane).
IN_HAND_PLANE = 0.05  # m above the fingertips (the palm's underside is 5.5 cm above them)
IN_HAND_SPAN = 0.1375  # m: the in-hand picture's side (44 of the nets' pixels)


def default_rotations(n: int = 37, margin: float = 0.1) -> torch.Tensor:
    """The paper's rotation set: ``n`` angles evenly over ``[-pi/2 + margin, pi/2 - margin]``.

    Examples:
        >>> default_rotations(37).shape
        torch.Size([37])
    """
    if n == 1:
        return torch.zeros(1)
    return torch.linspace(-math.pi / 2 + margin, math.pi / 2 - margin, n)


def full_turn_rotations(n: int) -> torch.Tensor:
    """``n`` angles evenly over the full turn ``[-pi, pi)``: a place set that can turn an object
    without symmetry by any angle (the paper's half-turn set reaches only a 160 deg window of
    turns for a given grasp, since the grasp and the place angle each span 160 deg).

    Examples:
        >>> [round(float(a), 4) for a in full_turn_rotations(4)]
        [-3.1416, -1.5708, 0.0, 1.5708]
    """
    if n < 1:
        raise ValueError(f"need at least one angle, got {n}")
    return torch.arange(n, dtype=torch.float32) * (2 * math.pi / n) - math.pi


def pixel_to_metric(row, col, *, size: int = CANVAS, pixel_size: float = PIXEL_SIZE):
    """Pixel coordinates (may be fractional; pixel centres at integers) to bin-frame x, y."""
    x = (col + 0.5 - size / 2) * pixel_size
    y = (size / 2 - row - 0.5) * pixel_size
    return x, y


def metric_to_pixel(x, y, *, size: int = CANVAS, pixel_size: float = PIXEL_SIZE):
    """Bin-frame x, y to fractional pixel (row, col); the inverse of :func:`pixel_to_metric`."""
    col = x / pixel_size + size / 2 - 0.5
    row = size / 2 - 0.5 - y / pixel_size
    return row, col


def _rotation(theta: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (..., 2, 2)


def sample_points(images: torch.Tensor, points: torch.Tensor, pixel_size: float, mode: str) -> torch.Tensor:
    """Bilinear sample ``images (B, C, H, W)`` at metric ``points (B, h, w, 2)``; border replicated."""
    H, W = images.shape[-2:]
    grid = torch.stack(
        [points[..., 0] / (W * pixel_size / 2), -points[..., 1] / (H * pixel_size / 2)], -1
    )
    return F.grid_sample(images, grid.to(images.dtype), mode=mode, padding_mode="border", align_corners=False)


def _offsets(size: int, pixel_size: float, device=None) -> torch.Tensor:
    """Metric offsets of a ``size x size`` pixel grid's centres from its centre, (size, size, 2)."""
    k = (torch.arange(size, device=device, dtype=torch.float32) + 0.5 - size / 2) * pixel_size
    qx = k.view(1, size).expand(size, size)
    qy = -k.view(size, 1).expand(size, size)
    return torch.stack([qx, qy], -1)


def crop_windows(
    images: torch.Tensor,
    poses: torch.Tensor,
    *,
    size: int = WINDOW,
    pixel_size: float = PIXEL_SIZE,
    mode: str = "bilinear",
) -> torch.Tensor:
    """Crop rotated windows around poses.

    Args:
        images: ``(B, C, H, W)`` heightmaps.
        poses: ``(B, >=3)`` with ``x, y`` in metres and ``theta`` in radians in the last
            used column: ``(x, y, theta)`` or ``(x, y, z, theta)``.
        size: window side in pixels.
        pixel_size: metres per pixel of ``images`` (the window keeps it).
        mode: ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``(B, C, size, size)``: window pixel ``(i, j)`` is the image at
        ``(x, y) + R(theta) q_ij`` with ``q_ij`` the pixel's offset in the window.

    Examples:
        >>> import torch
        >>> crop_windows(torch.rand(2, 1, 110, 110), torch.tensor([[0., 0., 0.], [0.01, 0., 0.3]])).shape
        torch.Size([2, 1, 32, 32])
    """
    x, y = poses[:, 0], poses[:, 1]
    theta = poses[:, 3] if poses.shape[1] >= 4 else poses[:, 2]
    q = _offsets(size, pixel_size, images.device)  # (s, s, 2)
    R = _rotation(theta.float())  # (B, 2, 2)
    pts = torch.einsum("bij,hwj->bhwi", R, q) + torch.stack([x, y], -1).float()[:, None, None, :]
    return sample_points(images, pts, pixel_size, mode)


def rotate_images(
    images: torch.Tensor, angles: torch.Tensor, *, pixel_size: float = PIXEL_SIZE
) -> torch.Tensor:
    """Rotate whole images about their centre for fully-convolutional inference.

    Output ``[b, a]`` pixel at offset ``q`` shows the input at ``R(angles[a]) q`` (border
    replicated), so its valid-convolution windows are the gripper-frame windows of
    :func:`crop_windows` at the poses of :func:`cell_to_pose`.

    Args:
        images: ``(B, C, H, W)``.
        angles: ``(A,)`` radians.

    Returns:
        ``(B, A, C, H, W)``.
    """
    B, C, H, W = images.shape
    A = angles.numel()
    q = _offsets(H, pixel_size, images.device)
    if H != W:
        raise ValueError(f"rotate_images needs square images, got {H}x{W}")
    R = _rotation(angles.float().to(images.device))  # (A, 2, 2)
    pts = torch.einsum("aij,hwj->ahwi", R, q)  # (A, H, W, 2)
    rep = images[:, None].expand(B, A, C, H, W).reshape(B * A, C, H, W)
    out = sample_points(rep, pts.repeat(B, 1, 1, 1), pixel_size, "bilinear")
    return out.view(B, A, C, H, W)


def cell_to_pose(
    angle: torch.Tensor,
    row: torch.Tensor,
    col: torch.Tensor,
    *,
    stride: int = 1,
    window: int = WINDOW,
    size: int = CANVAS,
    pixel_size: float = PIXEL_SIZE,
) -> torch.Tensor:
    """Map cell ``(row, col)`` of a valid-conv output on an image rotated by ``angle`` to ``(x, y, theta)``.

    The cell's window has its top-left pixel at ``(row * stride, col * stride)`` of the
    rotated image; its centre's offset ``q0`` maps back to the bin frame as ``R(angle) q0``.
    """
    r0 = row * stride + window / 2 - 0.5
    c0 = col * stride + window / 2 - 0.5
    qx, qy = pixel_to_metric(r0, c0, size=size, pixel_size=pixel_size)
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack([c * qx - s * qy, s * qx + c * qy, angle.to(torch.float32).expand_as(qx)], -1)


def pose_to_cell(pose: torch.Tensor, *, stride: int = 1, window: int = WINDOW, size: int = CANVAS,
                 pixel_size: float = PIXEL_SIZE) -> torch.Tensor:
    """Inverse of :func:`cell_to_pose` for a pose whose theta is the image rotation: ``(row, col)`` fractional."""
    x, y, theta = pose[..., 0], pose[..., 1], pose[..., -1]
    c, s = torch.cos(theta), torch.sin(theta)
    qx, qy = c * x + s * y, -s * x + c * y
    r0, c0 = metric_to_pixel(qx, qy, size=size, pixel_size=pixel_size)
    return torch.stack([(r0 - window / 2 + 0.5) / stride, (c0 - window / 2 + 0.5) / stride], -1)


def patch_median_height(images: torch.Tensor, poses: torch.Tensor, *, radius: float,
                        pixel_size: float = PIXEL_SIZE) -> torch.Tensor:
    """Median of channel 0 within ``radius`` metres of each pose's (x, y); ``(B,)``.

    Invalid pixels (exactly 0, as the depth noise model writes them) are ignored unless the
    whole patch is invalid; noisy floor pixels may read slightly below 0 and do count.
    """
    n = max(1, int(round(2 * radius / pixel_size)))
    win = crop_windows(images[:, :1], poses, size=n, pixel_size=pixel_size, mode="nearest").flatten(1)
    valid = win != 0
    filled = torch.where(valid, win, torch.full_like(win, float("nan")))
    med = torch.nanmedian(filled, dim=1).values
    return torch.where(valid.any(1), med, torch.zeros_like(med))


def pad_floor_height(image: torch.Tensor, pose, width: float, *, pixel_size: float = PIXEL_SIZE,
                     quantile: float = 0.9) -> float:
    """How high the closed jaws' pads would stand lowered onto ``image`` at ``pose`` ``(x, y, ..., theta)``
    with ``width`` between them: the ``quantile`` (a high one, not the maximum: a noisy pixel does not stop
    a pad) of channel 0 under both pads (:data:`FINGER_THICKNESS` x :data:`FINGER_WIDTH` each, beside the
    gap), invalid pixels (exactly 0) left out. A guarded place that stops there met the surface with its
    fingers, not the held object with a rim (e.g. an object sunk into a hole no wider than itself).

    Examples:
        >>> import torch
        >>> img = torch.full((1, 110, 110), 0.01)                  # a 10 mm plate ...
        >>> img[0, 45:65, 45:65] = 1e-4                             # ... with a 62 mm square hole
        >>> round(pad_floor_height(img, (0.0, 0.0, 0.0, 0.0), 0.04), 4)   # pads beside a 40 mm object: in the hole
        0.0001
        >>> round(pad_floor_height(img, (0.0, 0.0, 0.0, 0.0), 0.07), 4)   # 70 mm apart: on the plate
        0.01
    """
    x, y, theta = float(pose[0]), float(pose[1]), float(pose[-1])
    step = pixel_size / 2
    along = torch.arange(step / 2, FINGER_THICKNESS, step) + width / 2
    across = torch.arange(-FINGER_WIDTH / 2 + step / 2, FINGER_WIDTH / 2, step)
    a, b = torch.meshgrid(torch.cat([along, -along]), across, indexing="ij")
    c, s = math.cos(theta), math.sin(theta)
    px, py = x + c * a - s * b, y + s * a + c * b
    size = image.shape[-1]
    row, col = metric_to_pixel(px, py, size=size, pixel_size=pixel_size)
    row, col = row.round().long().clamp(0, size - 1), col.round().long().clamp(0, size - 1)
    h = image[0][row, col].flatten().double()
    h = h[h != 0]
    return float(torch.quantile(h, quantile)) if len(h) else 0.0


def grasp_height(images: torch.Tensor, poses: torch.Tensor, *, offset: float = -0.012,
                 patch: float = 0.012, min_height: float = 0.004) -> torch.Tensor:
    """TCP height for a grasp: median height of a ``patch`` (12 mm) centre patch plus ``offset``.

    The TCP is the tip of the closed fingers, so a negative offset grasps below the top
    surface. The env's descent still stops on contact, so this is a target, not a promise.
    """
    return (patch_median_height(images, poses, radius=patch / 2) + offset).clamp_min(min_height)


def place_height(images: torch.Tensor, poses: torch.Tensor, *, offset: float = 0.004,
                 patch: float = 0.025) -> torch.Tensor:
    """Release height floor for a place: median height of a 25 mm patch plus ``offset``."""
    return patch_median_height(images, poses, radius=patch / 2) + offset


def jaws_inside_bin(poses: torch.Tensor, opening: float, *, jaw_thickness: float = FINGER_THICKNESS,
                    jaw_length: float = FINGER_WIDTH, bin_half_size: float = BIN_HALF_SIZE) -> torch.Tensor:
    """Whether both jaws of a gripper opened to ``opening`` at ``(x, y, ..., theta)`` lie in the bin.

    The jaws span ``±(opening/2 + jaw_thickness)`` along the gripper x (closing direction)
    and ``±jaw_length/2`` along gripper y; the bin is ``|x|, |y| <= bin_half_size``. Both are
    convex, so checking the four outer corners is exact.

    Examples:
        >>> import torch
        >>> jaws_inside_bin(torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]), 0.086).tolist()
        [True, False]
    """
    poses = torch.as_tensor(poses, dtype=torch.float64 if not torch.is_tensor(poses) else None)
    x, y, th = poses[..., 0], poses[..., 1], poses[..., -1]
    hx, hy = opening / 2 + jaw_thickness, jaw_length / 2
    c, s = torch.cos(th), torch.sin(th)
    ok = torch.ones_like(x, dtype=torch.bool)
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            px = x + c * sx * hx - s * sy * hy
            py = y + s * sx * hx + c * sy * hy
            ok &= (px.abs() <= bin_half_size) & (py.abs() <= bin_half_size)
    return ok


def wrap_angle(theta):
    """Wrap radians to ``[-pi, pi)``."""
    return (theta + math.pi) % (2 * math.pi) - math.pi


def rotation_error(theta: float, goal_theta: float, *, symmetry: int = 1) -> float:
    """Absolute rotation error in radians, modulo ``2 pi / symmetry`` (``symmetry=0``: always 0).

    Examples:
        >>> round(rotation_error(math.pi, 0.0, symmetry=2), 6)
        0.0
    """
    if symmetry == 0:
        return 0.0
    period = 2 * math.pi / max(1, int(symmetry))
    d = (theta - goal_theta) % period
    return min(d, period - d)


def chance_rotation_error(symmetry: int = 1) -> float:
    """Mean :func:`rotation_error` (radians) of a uniformly random orientation: what a blind choice scores.

    The error is uniform on ``[0, pi / symmetry]``, so its mean is ``pi / (2 symmetry)``
    (90° without symmetry, 22.5° for a cube, 0 for a cylinder).

    Examples:
        >>> round(math.degrees(chance_rotation_error(4)), 1), chance_rotation_error(0)
        (22.5, 0.0)
    """
    if symmetry == 0:
        return 0.0
    return math.pi / (2 * max(1, int(symmetry)))


# --- what a heightmap shows (the same test on the simulator's pictures and a real cell's) ---------

#: m: a pixel this high above the bin floor shows an object (six times the cameras' 1 mm noise).
OBJECT_MIN_HEIGHT = 0.006
#: pixels of a picture that must pass :data:`OBJECT_MIN_HEIGHT` before it counts as showing an object.
OBJECT_MIN_PIXELS = 3


def bin_interior(size: int = CANVAS, *, margin: float = 0.005, pixel_size: float | None = None) -> torch.Tensor:
    """``(size, size)`` bool: the pixels inside a bin's walls, ``margin`` metres clear of them.

    The canvas (34.4 cm) is wider than the bin (24 cm): its border shows the walls' tops.
    """
    ps = PIXEL_SIZE * CANVAS / size if pixel_size is None else pixel_size
    idx = torch.arange(size, dtype=torch.float32)
    x, y = pixel_to_metric(idx.view(-1, 1).expand(size, size), idx.view(1, -1).expand(size, size),
                           size=size, pixel_size=ps)
    lim = BIN_HALF_SIZE - margin
    return (x.abs() < lim) & (y.abs() < lim)


def shows_object(image, *, min_height: float = OBJECT_MIN_HEIGHT, min_pixels: int = OBJECT_MIN_PIXELS):
    """Whether bin heightmaps show an object: at least ``min_pixels`` of channel 0 above ``min_height``
    inside the bin's walls (:func:`bin_interior`; the walls themselves do not count).

    Args:
        image: ``(C, H, W)`` or ``(B, C, H, W)`` heightmaps of a whole bin (numpy or torch), metres.
        min_height: m above the bin floor.
        min_pixels: pixels needed (a stray noisy pixel is no object).

    Returns:
        a bool for one image, a ``(B,)`` bool tensor for a batch.

    Examples:
        >>> import torch
        >>> img = torch.zeros(1, 110, 110)
        >>> img[0, :, :8] = 0.05  # a wall
        >>> shows_object(img)
        False
        >>> img[0, 50:55, 50:55] = 0.02
        >>> shows_object(img)
        True
    """
    t = torch.as_tensor(image)
    single = t.dim() == 3
    t = t.reshape(1, *t.shape) if single else t
    inside = bin_interior(t.shape[-1])
    count = ((t[:, 0] > min_height) & inside).flatten(1).sum(1)
    out = count >= int(min_pixels)
    return bool(out[0]) if single else out
