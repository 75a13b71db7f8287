"""The state head on crops at prediction and training: what a garment's crop gives the head
(:class:`model.net.state_crops.CropStateHead`), and how its reading becomes the garment's state.

The features of one garment, side by side:

- the shared backbone's three feature maps of the crop (:func:`model.parts_crops.crop_window`
  letterboxed to the head's ``imgsz``), each averaged and maxed over its pixels, and the
  deepest one averaged over a 2 x 2 grid (where the cloth lies in the crop);
- the garment's mask in that window, shrunk to :data:`MASK_SIDE` squared (its outline: a
  fold-4 is a small square, a strip a long band);
- its box's log aspect ratio, its side relative to the image's, and the share of the box its
  mask fills.

Training (``python -m model.train.state_crops``) reads true masks and boxes, prediction the
predicted ones; both go through :func:`shape_features`, so the two see the same numbers.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

# Side of the mask thumbnail the head reads.
MASK_SIDE = 16
# The deepest feature map is also averaged over a grid of this side.
POOL_GRID = 2
# What :func:`shape_features` gives: the thumbnail's pixels and three numbers of the box.
SHAPE_FEATURES = MASK_SIDE * MASK_SIDE + 3
# A state the head gives less than this probability is not proposed at all.
ALTERNATIVE_FLOOR = 0.02
# The other states a garment may be in are proposed too, at this share of their
# probability times the garment's score: always under the display threshold and under the
# garment's own reading, so an annotator sees one state per garment and mAP still counts
# the second guess.
ALTERNATIVE_SHARE = 0.25

# A predicted instance (:class:`model.predictor.Instance`); this module must not import the
# Predictor that imports it.
Instance = Any


def feature_count(out_channels: tuple[int, ...]) -> int:
    """How many numbers the head reads of one garment, for a backbone of ``out_channels``."""
    return 2 * sum(out_channels) + out_channels[-1] * POOL_GRID * POOL_GRID + SHAPE_FEATURES


def pooled_features(features: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """Backbone feature maps (B, C_i, H_i, W_i) -> (B, 2 * sum C_i + C_last * POOL_GRID**2)."""
    pooled = []
    for level in features:
        level = level.float()
        pooled += [level.mean(dim=(2, 3)), level.amax(dim=(2, 3))]
    pooled.append(F.adaptive_avg_pool2d(features[-1].float(), POOL_GRID).flatten(1))
    return torch.cat(pooled, 1)


def shape_features(window_mask: np.ndarray, box: tuple[float, float, float, float],
                   image_shape: tuple[int, int]) -> np.ndarray:
    """The mask thumbnail and box shape of one garment: ``window_mask`` its mask in the crop
    window, ``box`` (x1, y1, x2, y2) in image pixels, ``image_shape`` (h, w)."""
    if window_mask.size:
        thumb = cv2.resize(window_mask.astype(np.float32), (MASK_SIDE, MASK_SIDE), interpolation=cv2.INTER_AREA)
    else:
        thumb = np.zeros((MASK_SIDE, MASK_SIDE), np.float32)
    width, height = max(box[2] - box[0], 1.0), max(box[3] - box[1], 1.0)
    area = float(np.count_nonzero(window_mask))
    shape = [np.log(width / height), np.sqrt(width * height / (image_shape[0] * image_shape[1])),
             area / (width * height)]
    return np.concatenate([thumb.ravel(), np.asarray(shape, np.float32)]).astype(np.float32)


def relabel(garment: Instance, probabilities: np.ndarray, head_classes: tuple[str, ...],
            task_classes: tuple[str, ...], conf: float) -> list[Instance]:
    """Gives ``garment`` the state the head reads most likely (its score stays: how sure the
    model is that a garment is there) and returns the other states as alternatives scoring at
    least ``conf`` (:data:`ALTERNATIVE_SHARE`). States the task does not have are skipped."""
    ids = {name: i for i, name in enumerate(task_classes)}
    order = [k for k in np.argsort(-probabilities) if head_classes[k] in ids]
    if not order:
        return []
    best = order[0]
    second = float(probabilities[order[1]]) if len(order) > 1 else 0.0
    score = float(garment.score)
    garment.class_name = head_classes[best]
    garment.class_id = ids[garment.class_name]
    garment.margin = score * (float(probabilities[best]) - second)
    alternatives = []
    for k in order[1:]:
        alt_score = score * float(probabilities[k]) * ALTERNATIVE_SHARE
        if probabilities[k] < ALTERNATIVE_FLOOR or alt_score < conf:
            continue
        alternatives.append(type(garment)(class_id=ids[head_classes[k]], class_name=head_classes[k],
                                          score=alt_score, box=garment.box, crop=garment.mask_crop,
                                          margin=0.0))
    return alternatives
