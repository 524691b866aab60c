"""Reading and writing heightmap files for ``torchrl-pp infer`` and recorded datasets.

Formats: ``.npy`` float arrays in metres above the bin floor, ``(H, W)`` or ``(C, H, W)``;
16-bit PNG (``uint16``) heights in units of 0.1 mm (:data:`PNG_UNIT`), one channel.
Channel 0 is the height; RGBD adds three colour channels in [0, 1].

Examples:
    >>> import numpy as np, tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "h.npy")
    >>> np.save(p, np.zeros((110, 110), np.float32))
    >>> load_heightmap(p).shape
    torch.Size([1, 110, 110])
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from torchrl_pp import geometry as geo
from torchrl_pp.errors import UserError

PNG_UNIT = 1e-4  # metres per count of a 16-bit heightmap PNG


def save_heightmap_png(path, image) -> Path:
    """Write channel 0 of a ``(C, H, W)`` or ``(H, W)`` heightmap as a 16-bit PNG (0.1 mm units)."""
    import cv2

    a = np.asarray(image, dtype=np.float64)
    a = a[0] if a.ndim == 3 else a
    cv2.imwrite(str(path), np.clip(np.round(a / PNG_UNIT), 0, 65535).astype(np.uint16))
    return Path(path)


def load_heightmap(path, *, channels: int = 1, size: int | None = geo.CANVAS, what: str = "image") -> torch.Tensor:
    """Load and validate a heightmap file; ``(channels, size, size)`` float32 metres.

    Args:
        path: ``.npy`` or 16-bit ``.png``.
        channels: channels the model expects (1 depth, 4 RGBD).
        size: side the model expects (the 110 px canvas); ``None``: a fine picture, one height
            channel of side ``F * 110`` for an ``F >= 2`` (the place alignment's).
        what: name used in error messages (e.g. ``"--grasp"``).

    Raises:
        UserError: missing file, unknown format, wrong shape or dtype, non-finite values, or
            values that look like millimetres.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{what} file '{p}' does not exist.", "give a .npy heightmap in metres or a 16-bit PNG")
    if p.suffix.lower() == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise UserError(f"{what} '{p}' is not a readable .npy file ({e}).", "save it with numpy.save")
        if not np.issubdtype(a.dtype, np.floating):
            raise UserError(f"{what} '{p}' has dtype {a.dtype}, expected float heights in metres.",
                            "convert with a.astype('float32') * metres_per_unit")
    elif p.suffix.lower() == ".png":
        import cv2

        a = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if a is None:
            raise UserError(f"{what} '{p}' is not a readable PNG.", "write it with cv2.imwrite as uint16")
        if a.dtype != np.uint16 or a.ndim != 2:
            raise UserError(f"{what} '{p}' is a {a.dtype} PNG with shape {a.shape}, expected a one-channel 16-bit PNG.",
                            "save heights as uint16 in 0.1 mm units (torchrl_pp.data.images.save_heightmap_png)")
        a = a.astype(np.float32) * PNG_UNIT
    else:
        raise UserError(f"{what} '{p}' has an unknown format '{p.suffix}'.", "use .npy (metres) or a 16-bit .png (0.1 mm)")
    if a.ndim == 2:
        a = a[None]
    if size is None:  # a fine picture: the canvas's span at F times the nets' resolution
        f = a.shape[-1] // geo.CANVAS if a.ndim == 3 else 0
        if a.ndim != 3 or a.shape[0] != 1 or f < 2 or a.shape[1:] != (f * geo.CANVAS, f * geo.CANVAS):
            raise UserError(f"{what} '{p}' has shape {tuple(a.shape)}, expected (1, F*{geo.CANVAS}, F*{geo.CANVAS}) "
                            "for an F >= 2.", f"give the heights of the same {geo.CANVAS}-pixel canvas at F times its "
                            f"resolution ({geo.PIXEL_SIZE * 1000:.3f} / F mm/px)")
    elif a.ndim != 3 or a.shape[0] != channels or a.shape[1:] != (size, size):
        raise UserError(f"{what} '{p}' has shape {tuple(a.shape)}, expected ({channels}, {size}, {size}).",
                        f"crop/scale the bin to a {size}x{size} canvas at {geo.PIXEL_SIZE * 1000:.3f} mm/px"
                        + (" with RGBD channels" if channels == 4 else ""))
    if not np.isfinite(a).all():
        raise UserError(f"{what} '{p}' contains NaN or infinite values.", "set invalid pixels to 0")
    if float(np.abs(a[0]).max()) > 1.0:
        raise UserError(f"{what} '{p}' has heights up to {float(np.abs(a[0]).max()):.1f}: more than 1 m.",
                        "heights are metres above the bin floor; divide millimetres by 1000")
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
