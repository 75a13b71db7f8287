import cv2
import numpy as np
import pytest

from common.errors import TeelabError
from labeller.grabcut import box_to_mask, mask_polygon


def _shirt_on_wood(rng):
    image = np.full((240, 320, 3), (60, 110, 160), np.uint8)
    image += rng.integers(0, 25, image.shape, dtype=np.uint8)
    truth = np.zeros((240, 320), np.uint8)
    shape = np.array([[100, 60], [140, 50], [180, 50], [220, 60], [250, 100], [225, 115],
                      [215, 190], [105, 190], [95, 115], [70, 100]], np.int32)
    cv2.fillPoly(truth, [shape], 1)
    image[truth.astype(bool)] = (200, 60, 40)
    return image, truth.astype(bool)


def test_box_to_mask_recovers_a_shirt():
    image, truth = _shirt_on_wood(np.random.default_rng(0))
    mask = box_to_mask(image, (55, 35, 265, 205))
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.9


def test_polygon_of_mask_is_closed_and_inside():
    image, truth = _shirt_on_wood(np.random.default_rng(1))
    polygon = mask_polygon(truth)
    xs, ys = polygon[0::2], polygon[1::2]
    assert len(xs) >= 3 and min(xs) >= 0 and max(xs) < 320 and max(ys) < 240


def test_tiny_box_is_refused():
    image, _ = _shirt_on_wood(np.random.default_rng(2))
    with pytest.raises(TeelabError, match="too small"):
        box_to_mask(image, (10, 10, 12, 40))
