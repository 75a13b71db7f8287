"""Mask decoding inside the boxes against the per-instance grid_sample decoder it replaced.

The reference below is the decoder of 69fe63f, kept here to compare with: one
``grid_sample`` per instance over its box's pixels. Both run on the shipped model's
detections of the demo photos (real photos with hand-drawn masks), and are scored by
pycocotools through ``evaluate_model``.
"""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from pycocotools import mask as mask_utils

import model.predictor as predictor_module
from model.eval.evaluate import evaluate_model
from model.mask_crops import MaskCrop, largest_outline
from model.postprocess import decode_mask_crops
from model.predictor import Predictor

STATIC = Path(__file__).resolve().parents[2] / "static"
DEMO = STATIC / "demo"
SHIPPED = STATIC / "models" / "teelab-tshirt-n"


def reference_decode(proto, coef, boxes, input_shape, orig_shape, ratio, pad, threshold=0.5):
    """69fe63f's ``decode_masks``: (n, h, w) bool, one grid_sample per instance."""
    height, width = orig_shape
    masks = torch.zeros((coef.shape[0], height, width), dtype=torch.bool)
    if coef.shape[0] == 0:
        return masks
    num_protos, mask_h, mask_w = proto.shape
    probs = (coef.float() @ proto.float().view(num_protos, -1)).sigmoid().view(-1, 1, mask_h, mask_w)
    scale_x, scale_y = mask_w / input_shape[1], mask_h / input_shape[0]
    for k, (x1, y1, x2, y2) in enumerate(boxes.tolist()):
        col0, col1 = max(0, int(np.ceil(x1 - 0.5))), min(width, int(np.ceil(x2 - 0.5)))
        row0, row1 = max(0, int(np.ceil(y1 - 0.5))), min(height, int(np.ceil(y2 - 0.5)))
        if col1 <= col0 or row1 <= row0:
            continue
        cols = torch.arange(col0, col1, dtype=torch.float32) + 0.5
        rows = torch.arange(row0, row1, dtype=torch.float32) + 0.5
        grid_x = ((cols * ratio + pad[0]) * scale_x) * (2.0 / mask_w) - 1.0
        grid_y = ((rows * ratio + pad[1]) * scale_y) * (2.0 / mask_h) - 1.0
        grid = torch.stack(torch.meshgrid(grid_x, grid_y, indexing="xy"), dim=-1)[None]
        sampled = F.grid_sample(probs[k:k + 1], grid, mode="bilinear", padding_mode="border",
                                align_corners=False)[0, 0]
        masks[k, row0:row1, col0:col1] = sampled > threshold
    return masks


def reference_crops(*args, **kwargs) -> list[MaskCrop]:
    masks = reference_decode(*args, **kwargs).numpy()
    return [MaskCrop(mask, 0, 0, mask.shape) for mask in masks]


def _scores(report: dict) -> dict:
    task = report["tasks"]["state"]
    return {kind: (task[kind]["map50"], task[kind]["map"]) for kind in ("segm", "bbox")}


@pytest.mark.slow
# Scoring settings on a few photos (the reference decoder is slow there), display on all.
@pytest.mark.parametrize("conf, max_det, photos", [(0.001, 100, 6), (0.25, 300, 24)])
def test_map_and_masks_equal_the_grid_sample_decoder(monkeypatch, conf, max_det, photos):
    predictor = Predictor(str(SHIPPED), conf=conf, max_det=max_det)
    spec = [predictor.specs["state"]]
    kept: dict[str, list] = {"new": [], "reference": []}

    def recording(name):
        def predict(images):
            results = predictor.predict(images, tasks=["state"])
            kept[name] += [inst.mask.copy() for r in results for inst in r["state"]]
            return results
        return predict

    new = evaluate_model(recording("new"), spec, DEMO, split=None, tasks=["state"],
                         max_images=photos)
    monkeypatch.setattr(predictor_module, "decode_mask_crops", reference_crops)
    reference = evaluate_model(recording("reference"), spec, DEMO, split=None, tasks=["state"],
                               max_images=photos)
    print(f"conf {conf}: new {_scores(new)}, reference {_scores(reference)}")
    assert len(kept["new"]) == len(kept["reference"]) >= photos
    assert _scores(reference)["segm"][0] > 0.1  # the shipped model finds the shirts
    assert _scores(new)["bbox"] == _scores(reference)["bbox"]
    assert _scores(new)["segm"] == pytest.approx(_scores(reference)["segm"], abs=1e-3)
    flipped = sum(int((a != b).sum()) for a, b in zip(kept["new"], kept["reference"], strict=True))
    total = sum(int(b.sum()) for b in kept["reference"])
    ious = [np.logical_and(a, b).sum() / np.logical_or(a, b).sum()
            for a, b in zip(kept["new"], kept["reference"], strict=True) if b.any()]
    assert flipped <= 1e-4 * total and min(ious) > 0.99


def test_decoder_equals_reference_on_random_prototypes_and_letterbox():
    generator = torch.Generator().manual_seed(0)
    proto = torch.randn(32, 16, 16, generator=generator) * 3
    coef = torch.randn(40, 32, generator=generator) * 0.5
    # A 50 x 90 original in a 64 px input: ratio 64/90, pad 14 rows on top.
    corners = torch.rand(40, 2, generator=generator) * torch.tensor([90.0, 50.0])
    sizes = torch.rand(40, 2, generator=generator) * 60
    boxes = torch.cat((corners - 5, corners + sizes), dim=1)  # some leave the image
    args = (proto, coef, boxes, (64, 64), (50, 90), 64 / 90, (0, 14))
    expected = reference_decode(*args).numpy()
    crops = decode_mask_crops(*args)
    got = np.stack([crop.full() for crop in crops])
    assert got.shape == expected.shape and expected.any()
    assert (got != expected).sum() <= 1e-4 * expected.size


def _crop(window: np.ndarray, row0: int, col0: int, shape) -> MaskCrop:
    return MaskCrop(window.astype(bool), row0, col0, shape)


@pytest.mark.parametrize("seed", range(6))
def test_window_rle_equals_pycocotools_on_the_full_mask(seed):
    rng = np.random.default_rng(seed)
    height, width = 37, 23
    cases = [
        _crop(rng.random((10, 8)) > 0.5, 5, 3, (height, width)),
        _crop(rng.random((height, 6)) > 0.4, 0, 4, (height, width)),       # full height
        _crop(rng.random((height, width)) > 0.3, 0, 0, (height, width)),  # the whole image
        _crop(np.ones((4, 5)), height - 4, width - 5, (height, width)),    # ends at the last pixel
        _crop(np.zeros((6, 6)), 2, 2, (height, width)),
        MaskCrop.empty((height, width)),
    ]
    for crop in cases:
        full = crop.full()
        expected = mask_utils.encode(np.asfortranarray(full.astype(np.uint8)))
        got = crop.rle()
        assert got["counts"] == expected["counts"] and list(got["size"]) == [height, width]
        assert crop.area() == int(mask_utils.area(expected))
        assert np.array_equal(crop.polygon(), largest_outline(full))


def test_instances_make_polygon_and_full_mask_only_when_asked():
    photo = cv2.imread(str(sorted((DEMO / "images").glob("*.jpg"))[0]))
    (result,) = Predictor(str(SHIPPED), conf=0.001, max_det=100).predict(photo)
    instances = result["state"]
    assert len(instances) > 10
    rles = [inst.rle for inst in instances]
    assert all(inst._polygon is None and inst._mask is None for inst in instances)
    for inst, rle in zip(instances[:5], rles, strict=False):
        assert inst.mask.shape == photo.shape[:2]
        assert np.array_equal(mask_utils.decode(rle).astype(bool), inst.mask)
        assert np.array_equal(inst.polygon, largest_outline(inst.mask))
