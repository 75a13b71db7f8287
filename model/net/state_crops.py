"""The state head on crops: a garment's state read again from a crop of that garment.

The whole-image state head sees a garment of a pile at a tenth of the input's side, and
confuses the folded states (MODEL_CARD, "State on crops"). This head reads each garment a
second time, from the crop the cropped parts mode already cuts (:mod:`model.parts_crops`):
the shared backbone's features of the crop, pooled (:func:`model.state_crops.pooled_features`),
beside the garment's predicted mask at a small fixed size and its box's shape. It is two
linear layers; it has no neck of its own, so it costs one small matrix product per garment
on top of the crop's backbone pass.

The features are standardised by the training set's mean and spread, kept as buffers so
that they travel with the weights.
"""

from __future__ import annotations

import torch
from torch import nn

from common.errors import TeelabError


class CropStateHead(nn.Module):
    """``head(features (n, in_features)) -> logits (n, len(classes))`` over garment states."""

    def __init__(self, *, in_features: int, classes: tuple[str, ...], hidden: int = 256,
                 imgsz: int = 320) -> None:
        super().__init__()
        if in_features < 1 or hidden < 1 or len(classes) < 2:
            raise TeelabError(f"state crops head: in_features {in_features}, hidden {hidden} "
                              f"and {len(classes)} classes do not make a classifier")
        self.classes, self.hidden, self.imgsz = tuple(classes), hidden, imgsz
        self.register_buffer("mean", torch.zeros(in_features))
        self.register_buffer("std", torch.ones(in_features))
        self.layers = nn.Sequential(
            nn.Dropout(0.2), nn.Linear(in_features, hidden), nn.ReLU(), nn.Dropout(0.3),
            nn.Linear(hidden, len(classes)))

    @property
    def in_features(self) -> int:
        return int(self.mean.numel())

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.layers((features - self.mean) / self.std)

    def to_json(self) -> dict:
        return {"in_features": self.in_features, "classes": list(self.classes),
                "hidden": self.hidden, "imgsz": self.imgsz}


# Bounds for an entry read from a checkpoint's JSON (untrusted): the shipped head reads 2,179
# numbers through 128 units; these keep a tampered entry from allocating more than 64 MB.
MAX_IN_FEATURES, MAX_HIDDEN, MAX_CLASSES = 16384, 1024, 64


def state_crops_problem(spec: object) -> str | None:
    """What is wrong with a checkpoint's ``state_crops`` entry, or None; checked before any
    layer is allocated."""
    if not isinstance(spec, dict):
        return "state_crops is not an object"
    imgsz = spec.get("imgsz", 320)
    for name, value, low, high in (("in_features", spec.get("in_features"), 1, MAX_IN_FEATURES),
                                   ("hidden", spec.get("hidden", 256), 1, MAX_HIDDEN),
                                   ("imgsz", imgsz, 32, 8192)):
        if type(value) is not int or not low <= value <= high:
            return f"state_crops {name} {value!r:.20} is not a whole number from {low} to {high}"
    if imgsz % 32:
        return f"state_crops imgsz {imgsz} is not a multiple of 32"
    classes = spec.get("classes")
    if not (isinstance(classes, list) and 2 <= len(classes) <= MAX_CLASSES
            and all(isinstance(c, str) and c for c in classes)):
        return f"state_crops classes is not a list of 2 to {MAX_CLASSES} class names"
    return None


def build_state_crops_head(spec: object) -> CropStateHead:
    """The head a checkpoint's ``state_crops`` entry describes; a malformed one fails in one
    line (:func:`state_crops_problem`)."""
    problem = state_crops_problem(spec)
    if problem:
        raise TeelabError(problem)
    return CropStateHead(in_features=spec["in_features"], classes=tuple(spec["classes"]),
                         hidden=spec.get("hidden", 256), imgsz=spec.get("imgsz", 320))
