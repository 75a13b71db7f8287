"""Test-time flip: each anchor is averaged with the anchor at its mirror position, the
mirror image's boxes and mask pixels come back to the original's, and a garment gets the
mean of the two views' scores."""

import numpy as np
import pytest
import torch

from model.flip_views import mean_of_views, mirror_order, mirrored_boxes
from model.net.anchors import make_anchors
from model.net.tasks import TaskSpec
from model.predictor import Predictor

IMGSZ = 64
SQUARE = (8, 16, 28, 40)  # x0, y0, x1, y1 in pixels of the 64 x 64 image (input = image)


def test_a_mirrored_box_comes_back_to_the_same_place():
    boxes = torch.tensor([[[10.0, 5.0, 30.0, 20.0]]])
    assert mirrored_boxes(boxes, 64).tolist() == [[[34.0, 5.0, 54.0, 20.0]]]
    assert mirrored_boxes(mirrored_boxes(boxes, 64), 64).tolist() == boxes.tolist()


def test_each_anchor_meets_the_anchor_at_its_mirror_position():
    order = mirror_order(64, 64)
    points, strides = make_anchors([(8, 8), (4, 4), (2, 2)])
    pixels = points * strides
    assert torch.equal(order[order], torch.arange(len(order)))  # mirroring twice: itself
    assert torch.allclose(pixels[order, 0], 64 - pixels[:, 0]) and torch.equal(pixels[order, 1], pixels[:, 1])
    assert torch.equal(strides[order], strides)


def test_the_views_are_averaged_anchor_by_anchor_masks_in_logits():
    g = torch.Generator().manual_seed(0)
    anchors = len(mirror_order(64, 64))

    def view():
        return {"boxes": torch.rand(1, anchors, 4, generator=g) * 64,
                "scores": torch.rand(1, anchors, 2, generator=g),
                "mask_coef": torch.randn(1, anchors, 32, generator=g),
                "proto": torch.randn(1, 32, 16, 16, generator=g)}

    output, mirror = view(), view()
    merged = mean_of_views(output, mirror, 64, 64)
    order = mirror_order(64, 64)
    assert merged["proto"].shape == (1, 64, 16, 16) and merged["mask_coef"].shape == (1, anchors, 64)
    logits = torch.einsum("ac,chw->ahw", merged["mask_coef"][0], merged["proto"][0])
    own = torch.einsum("ac,chw->ahw", output["mask_coef"][0], output["proto"][0])
    mirrored = torch.einsum("ac,chw->ahw", mirror["mask_coef"][0], mirror["proto"][0]).flip(-1)
    assert torch.allclose(logits, (own + mirrored[order]) / 2, atol=1e-5)
    assert torch.allclose(merged["scores"][0], (output["scores"][0] + mirror["scores"][0, order]) / 2)
    expected_boxes = (output["boxes"][0] + mirrored_boxes(mirror["boxes"][0, order], 64)) / 2
    assert torch.allclose(merged["boxes"][0], expected_boxes)
    with pytest.raises(ValueError, match="anchors"):
        mean_of_views(output, mirror, 96, 64)


def test_keypoints_keep_the_first_view():
    pose = {"boxes": torch.zeros(1, 3, 4), "scores": torch.zeros(1, 3, 1), "kpts": torch.zeros(1, 3, 2, 3)}
    assert mean_of_views(pose, {k: v + 1 for k, v in pose.items()}, 64, 64) is pose


class BrightSquareModel(torch.nn.Module):
    """Finds the bright pixels of its input, as a trained head would: one ``flat``
    detection at the stride-8 anchor under their box's centre, with their box and a mask of
    exactly them (prototype channel 0 positive there, negative elsewhere, at stride 4). It
    is surer of a square on the right half of its input (0.9, prototypes +-12) than of one
    on the left (0.6, +-10), so each view's share of the average shows."""

    def __init__(self):
        super().__init__()
        self.specs = {"state": TaskSpec("state", "segment", ("flat", "table"))}
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.inputs: list[torch.Tensor] = []

    def forward(self, images, tasks=None):
        self.inputs.append(images.clone())
        batch, _, height, width = images.shape
        anchors = sum((height // s) * (width // s) for s in (8, 16, 32))
        boxes, scores = torch.zeros(batch, anchors, 4), torch.full((batch, anchors, 2), 0.001)
        boxes[..., 2:] = 1.0
        coef = torch.zeros(batch, anchors, 32)
        proto = torch.zeros(batch, 32, height // 4, width // 4)
        for i in range(batch):
            rows, cols = torch.nonzero(images[i].float().mean(0) > images[i].float().max() / 2, as_tuple=True)
            x0, y0, x1, y1 = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)
            anchor = ((y0 + y1) // 16) * (width // 8) + (x0 + x1) // 16
            right = (x0 + x1) / 2 > width / 2
            boxes[i, anchor] = torch.tensor([x0, y0, x1, y1], dtype=torch.float32)
            scores[i, anchor, 0] = 0.9 if right else 0.6
            coef[i, anchor, 0] = 1.0
            strength = 12.0 if right else 10.0
            proto[i, 0] = -strength
            proto[i, 0, y0 // 4:y1 // 4, x0 // 4:x1 // 4] = strength
        return {"state": {"boxes": boxes, "scores": scores, "mask_coef": coef, "proto": proto}}


def _image() -> np.ndarray:
    image = np.zeros((IMGSZ, IMGSZ, 3), np.uint8)
    x0, y0, x1, y1 = SQUARE
    image[y0:y1, x0:x1] = 255
    return image


@pytest.mark.parametrize("flip", [False, True])
def test_the_mirror_views_detection_lands_on_the_square(flip):
    model = BrightSquareModel()
    predictor = Predictor(model, imgsz=IMGSZ, flip=flip)
    (result,) = predictor.predict(_image())
    assert len(predictor.model.inputs) == (2 if flip else 1)
    if flip:  # the second pass saw the mirror image: the square on the right
        assert torch.equal(predictor.model.inputs[1], predictor.model.inputs[0].flip(-1))
    (garment,) = result["state"]  # both views' square is one anchor's
    assert garment.score == pytest.approx((0.6 + 0.9) / 2 if flip else 0.6)
    assert np.allclose(garment.box, SQUARE)
    square = np.zeros((IMGSZ, IMGSZ), bool)
    square[SQUARE[1]:SQUARE[3], SQUARE[0]:SQUARE[2]] = True
    mask = garment.mask
    # Bilinear sampling of the stride-4 prototypes rounds off the square's 4 corner pixels.
    assert not (mask & ~square).any() and np.count_nonzero(mask) == square.sum() - 4
    assert mask[SQUARE[1] + 1:SQUARE[3] - 1, SQUARE[0]:SQUARE[2]].all()
