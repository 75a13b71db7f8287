"""The pile tools' geometry rules, on masks drawn here: split, merge, brush and eraser,
separate by click, and the layer order that reshapes visible masks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from labeller import geometry, layers, mask_ops, separate

W, H = 200, 120
SQUARE = [[20.0, 20.0, 100.0, 20.0, 100.0, 100.0, 20.0, 100.0]]


def area(rings) -> float:
    return geometry.area(rings, W, H)


def raster(rings) -> np.ndarray:
    return geometry.rasterize(rings, H, W)


def test_a_line_across_splits_a_shape_in_two_and_a_line_beside_it_does_not():
    left, right = mask_ops.split(SQUARE, [(60, 30), (60, 90)], W, H)  # ends inside: extended
    assert abs(area(left) - area(right)) < 0.05 * area(SQUARE)
    assert raster(left)[60, 40] and not raster(left)[60, 80]
    assert raster(right)[60, 80] and not raster(right)[60, 40]
    # Nothing of the square is lost but the knife's seam.
    assert area(left) + area(right) >= 0.97 * area(SQUARE)
    three = mask_ops.split(SQUARE, [(40, 0), (40, 110), (80, 110), (80, 0)], W, H)
    assert len(three) == 3
    with pytest.raises(geometry.PolygonError, match="does not cut"):
        mask_ops.split(SQUARE, [(150, 0), (150, 110)], W, H)


def test_merge_covers_both_shapes():
    other = [[90.0, 40.0, 160.0, 40.0, 160.0, 70.0, 90.0, 70.0]]
    merged = mask_ops.merge(SQUARE, other, W, H)
    assert len(merged) == 1  # they overlap: one outline
    union = raster(SQUARE) | raster(other)
    assert geometry.mask_iou(raster(merged), union) > 0.98
    apart = mask_ops.merge(SQUARE, [[150.0, 20.0, 190.0, 20.0, 190.0, 60.0]], W, H)
    assert len(apart) == 2  # one shape in two pieces


def test_brush_adds_and_eraser_cuts_a_hole_that_survives_as_one_ring():
    grown = mask_ops.paint(SQUARE, [(100, 60), (140, 60)], 6, False, W, H)
    assert raster(grown)[60, 130] and area(grown) > area(SQUARE) + 300
    holed = mask_ops.paint(SQUARE, [(60, 60)], 15, True, W, H)
    assert len(holed) == 1  # the hole is cut into the outer ring: COCO has no hole rings
    mask = raster(holed)
    assert not mask[60, 60] and mask[60, 30] and mask[30, 60]
    expected = 81 * 81 - np.pi * 15 ** 2
    assert abs(int(mask.sum()) - expected) < 0.03 * expected
    # pycocotools (the exporter's and evaluator's rasteriser) sees the hole too.
    rle = mask_utils.merge(mask_utils.frPyObjects(holed, H, W))
    assert not mask_utils.decode(rle)[60, 60]
    with pytest.raises(geometry.PolygonError, match="leave nothing"):
        mask_ops.paint(SQUARE, [(60, 60)], 80, True, W, H)


def _two_touching_shirts(colour=(40, 90, 200)):
    """Two same-coloured blobs (a body with two sleeves each) touching sleeve to sleeve,
    on a grey table."""
    photo = np.full((H, W, 3), 170, np.uint8)
    masks = []
    for cx in (55, 145):
        mask = np.zeros((H, W), np.uint8)
        cv2.rectangle(mask, (cx - 25, 35), (cx + 25, 105), 1, -1)
        cv2.rectangle(mask, (cx - 45, 35), (cx + 45, 55), 1, -1)
        masks.append(mask.astype(bool))
    photo[masks[0] | masks[1]] = colour
    noise = np.random.default_rng(0).normal(0, 6, photo.shape)
    return np.clip(photo + noise, 0, 255).astype(np.uint8), masks


def test_separate_cuts_the_clicked_garment_out_of_two_touching_same_coloured_ones():
    photo, (left, right) = _two_touching_shirts()
    blob = mask_ops.Frame(0, 0, W, H).rings(left | right)
    assert len(blob) == 1, "the two shirts should touch"
    result = separate.separate(photo, blob, (55.0, 80.0), W, H)
    assert geometry.mask_iou(raster(result.cut), left) >= 0.85
    assert geometry.mask_iou(raster(result.rest), right) >= 0.85
    other = separate.separate(photo, blob, (145.0, 80.0), W, H)
    assert geometry.mask_iou(raster(other.cut), right) >= 0.85
    with pytest.raises(separate.SeparateError, match="inside"):
        separate.separate(photo, blob, (100.0, 110.0), W, H)


def test_separate_refuses_a_blob_that_is_one_garment():
    photo = np.full((H, W, 3), 170, np.uint8)
    disc = np.zeros((H, W), np.uint8)
    cv2.circle(disc, (100, 60), 40, 1, -1)
    photo[disc.astype(bool)] = (200, 40, 40)
    with pytest.raises(separate.SeparateError, match="only one garment"):
        separate.separate(photo, mask_ops.Frame(0, 0, W, H).rings(disc > 0), (100, 60), W, H)


# -- layer order ------------------------------------------------------------------------
LOWER_FULL = [[20.0, 20.0, 120.0, 20.0, 120.0, 100.0, 20.0, 100.0]]
UPPER_FULL = [[80.0, 30.0, 180.0, 30.0, 180.0, 90.0, 80.0, 90.0]]


def _visible(full, cover):
    frame = mask_ops.Frame(0, 0, W, H)
    return frame.rings(frame.mask(full) & ~frame.mask(cover))


def test_bring_to_top_is_exact_where_full_outlines_are_known():
    # As drawn: "upper" lies on "lower"; the person says lower is on top after all.
    shapes = [layers.PileShape(1, _visible(LOWER_FULL, UPPER_FULL), LOWER_FULL),
              layers.PileShape(2, UPPER_FULL, UPPER_FULL)]
    lower, upper = layers.restack(shapes, [2, 1], [1, 2], W, H)
    assert (lower.id, upper.id) == (1, 2)
    assert lower.changed and upper.changed
    assert geometry.mask_iou(raster(lower.visible), raster(LOWER_FULL)) > 0.97
    assert geometry.mask_iou(raster(upper.visible),
                             raster(_visible(UPPER_FULL, LOWER_FULL))) > 0.95
    assert not lower.covered and upper.covered
    # And back: sending it down again restores the first masks.
    back = layers.restack([layers.PileShape(r.id, r.visible, r.full) for r in (lower, upper)],
                          [1, 2], [2, 1], W, H)
    assert geometry.mask_iou(raster(back[0].visible), raster(UPPER_FULL)) > 0.97
    assert geometry.mask_iou(raster(back[1].visible), raster(shapes[0].visible)) > 0.95


def test_unknown_full_outlines_lose_the_overlap_and_keep_what_they_had():
    # Two drawn outlines that overlap; no full outline known.
    shapes = [layers.PileShape(1, LOWER_FULL), layers.PileShape(2, UPPER_FULL)]
    top, below = layers.restack(shapes, [1, 2], [2, 1], W, H)
    assert top.id == 2 and not top.changed and top.visible == UPPER_FULL
    assert below.changed and below.covered and below.full == LOWER_FULL
    assert geometry.mask_iou(raster(below.visible),
                             raster(_visible(LOWER_FULL, UPPER_FULL))) > 0.95
    # Pairs that keep their order are left alone; touching-only garments count as covered
    # where no full outline is known (the rule before full outlines).
    side = [[120.0, 20.0, 160.0, 20.0, 160.0, 60.0, 120.0, 60.0]]
    kept = layers.restack([layers.PileShape(1, SQUARE), layers.PileShape(3, side)], [1, 3],
                          [1, 3], W, H)
    assert not any(r.changed for r in kept) and not kept[1].covered
    with pytest.raises(geometry.PolygonError, match="hides garment"):
        layers.restack([layers.PileShape(1, SQUARE), layers.PileShape(2, [[0.0, 0.0, 150.0, 0.0,
                                                                          150.0, 110.0, 0.0,
                                                                          110.0]])],
                       [1, 2], [2, 1], W, H)


def test_top_first_puts_set_orders_then_top_before_occluded():
    assert layers.top_first([(1, None, "occluded"), (2, None, "top"), (3, 0, None),
                             (4, 1, "occluded")]) == [3, 4, 2, 1]
