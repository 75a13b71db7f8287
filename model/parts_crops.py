"""The seed paper's cropped mode for parts, at prediction: which garments get a crop, the
window each crop takes, how a part found in a crop goes back to the image, and how the parts
of the crops and of the whole image become one list.

Training (:class:`model.data.datasets.PartsCropDataset`) and prediction
(:class:`model.predictor.Predictor` with ``parts_crops``) cut the same windows, so a
garment's parts are seen at the same scale both times. In a pile at 384 px a collar is
about 10 px across; in its garment's crop it is three to four times that. Training shows the
branch whole images beside the crops, and prediction keeps both views: on the tuning set the
crops find more collars, the whole image more sleeves and halves (MODEL_CARD, "Parts on crops").
"""

from __future__ import annotations

import dataclasses
from typing import Any

from pycocotools import mask as mask_utils

from model.data.crop_window import CROP_MARGIN, crop_window

__all__ = ["CROP_MARGIN", "crop_window", "garments_to_crop", "merge_views", "to_image"]

# A predicted instance (:class:`model.predictor.Instance`); only its ``score``,
# ``class_name``, ``class_id``, ``box``, ``rle``, ``margin`` and ``mask_crop`` are read here,
# and this module must not import the Predictor that imports it.
Instance = Any

# Garments scoring under this get no crop: the display threshold, since a crop costs a
# forward pass and scoring settings keep up to 100 garments an image.
GARMENT_FLOOR = 0.25
# Two garment proposals whose masks overlap more than this are one garment seen twice;
# only the better gets a crop (two garments of a pile show disjoint visible regions).
SAME_GARMENT_IOU = 0.5
# At most this many crops an image (the best garments first).
MAX_CROPS = 16
# Garment classes that have no parts.
NO_PARTS = ("table",)
# A part of one class whose mask overlaps a better one of that class more than this, from
# either view, is the same part found twice.
SAME_PART_IOU = 0.5


def garments_to_crop(garments: list[Instance], floor: float = GARMENT_FLOOR,
                     same_iou: float = SAME_GARMENT_IOU, limit: int = MAX_CROPS) -> list[Instance]:
    """The garments (best first, as the Predictor gives them) that get a crop: scoring at
    least ``floor``, not of a class in :data:`NO_PARTS`, and not a second view of a better one."""
    kept: list[Instance] = []
    kept_rles: list[dict] = []
    for garment in garments:
        if len(kept) >= limit:
            break
        if garment.score < floor or garment.class_name in NO_PARTS:
            continue
        rle = garment.rle
        if kept_rles and float(mask_utils.iou([rle], kept_rles, [0] * len(kept_rles)).max()) > same_iou:
            continue
        kept.append(garment)
        kept_rles.append(rle)
    return kept


def to_image(part: Instance, window: tuple[int, int, int, int], shape: tuple[int, int]) -> Instance:
    """A part found in the crop ``window`` (x0, y0, x1, y1) as an instance of the whole
    image of ``shape`` (h, w): its box moved by the window's corner, its mask placed there."""
    x0, y0 = window[0], window[1]
    x1, y1, x2, y2 = part.box
    crop = part.mask_crop
    placed = dataclasses.replace(crop, row0=crop.row0 + y0, col0=crop.col0 + x0, shape=tuple(shape))
    return type(part)(class_id=part.class_id, class_name=part.class_name, score=part.score,
                      box=(x1 + x0, y1 + y0, x2 + x0, y2 + y0), crop=placed, margin=part.margin)


def merge_views(parts: list[Instance], limit: int, same_iou: float = SAME_PART_IOU) -> list[Instance]:
    """One list from the parts of the whole image and of the crops: best first, and per class
    a part whose mask overlaps a better kept one more than ``same_iou`` left out; at most
    ``limit``."""
    ranked = sorted(parts, key=lambda part: -part.score)
    kept: list[Instance] = []
    kept_rles: dict[int, list[dict]] = {}
    for part in ranked:
        if len(kept) >= limit:
            break
        rle, same_class = part.rle, kept_rles.setdefault(part.class_id, [])
        if same_class and float(mask_utils.iou([rle], same_class, [0] * len(same_class)).max()) > same_iou:
            continue
        kept.append(part)
        same_class.append(rle)
    return kept
