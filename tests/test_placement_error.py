"""The image-based placement error (OpenCV ECC) recovers known shifts and turns, at any angle."""
import math

import numpy as np
import pytest

from torchrl_pp import geometry as geo
from torchrl_pp.placement_error import image_placement_error

cv2 = pytest.importorskip("cv2")


def screw_like(angle_deg: float, shift=(0.0, 0.0), *, size: int = 110, head: bool = True) -> np.ndarray:
    """A heightmap of a lying screw: a 10 mm shaft and (optionally) a taller head at one end,
    drawn at 8x resolution, turned by ``angle_deg`` about the image centre, shifted, then averaged down."""
    up = 8
    big = np.zeros((size * up, size * up), np.float32)
    c = size * up / 2
    px = up * 1e-3 / geo.PIXEL_SIZE  # up-sampled pixels per mm
    end = 24 if head else 27  # without its head the bar is centred: symmetric under a half turn
    big[int(c - 5 * px):int(c + 5 * px), int(c - 30 * px if head else c - end * px):int(c + end * px)] = 0.010  # shaft
    if head:
        big[int(c - 9 * px):int(c + 9 * px), int(c + 24 * px):int(c + 30 * px)] = 0.019  # hex head
    M = cv2.getRotationMatrix2D((c, c), angle_deg, 1.0)
    M[:, 2] += np.array(shift) * up
    big = cv2.warpAffine(big, M, big.shape[::-1], flags=cv2.INTER_NEAREST)
    return big.reshape(size, up, size, up).mean((1, 3))


@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0, 135.0, 180.0, -150.0])
def test_turns_are_recovered_beyond_90_degrees(angle):
    before = np.zeros((110, 110), np.float32)
    goal = screw_like(0.0)
    result = screw_like(angle, shift=(2.0, -1.0))
    mm, deg = image_placement_error(before, goal, result)
    assert deg == pytest.approx(abs(angle), abs=2.0)
    if angle == 0.0:  # a pure shift: the centroid offset is the shift (2, -1) px
        assert mm == pytest.approx(math.hypot(2.0, -1.0) * geo.PIXEL_SIZE * 1000, abs=0.5)


def test_a_half_turn_of_a_symmetric_bar_is_no_error():
    before = np.zeros((110, 110), np.float32)
    mm, deg = image_placement_error(before, screw_like(0.0, head=False), screw_like(180.0, head=False))
    assert deg < 2.0 and mm < 1.0


def test_nothing_placed_is_nan():
    before = np.zeros((110, 110), np.float32)
    mm, deg = image_placement_error(before, screw_like(0.0), before)
    assert math.isnan(mm) and math.isnan(deg)
