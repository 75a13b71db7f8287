"""The state head on crops: a garment's state read again from a crop of that garment.

The whole-image state head sees a garment of a pile at a tenth of the input's side, and
confuses the folded states (MODEL_CARD, "State on crops"). This head reads each garment a
second time, from the crop the cropped parts mode already cuts (:mod:`model.parts_crops`):
the shared backbone's features of the crop, pooled (:func:`model.state_crops.crop_features`),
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


def build_state_crops_head(spec: object) -> CropStateHead:
    """The head a checkpoint's ``state_crops`` entry describes; a malformed one fails in one
    line (the JSON is untrusted)."""
    if not isinstance(spec, dict):
        raise TeelabError("state_crops is not an object")
    in_features, hidden, imgsz = spec.get("in_features"), spec.get("hidden", 256), spec.get("imgsz", 320)
    classes = spec.get("classes")
    for name, value, low, high in (("in_features", in_features, 1, 65536), ("hidden", hidden, 1, 4096),
                                   ("imgsz", imgsz, 32, 8192)):
        if type(value) is not int or not low <= value <= high:
            raise TeelabError(f"state_crops {name} {value!r:.20} is not a whole number from {low} to {high}")
    if imgsz % 32:
        raise TeelabError(f"state_crops imgsz {imgsz} is not a multiple of 32")
    if not (isinstance(classes, list) and len(classes) >= 2
            and all(isinstance(c, str) and c for c in classes)):
        raise TeelabError("state_crops classes is not a list of class names")
    return CropStateHead(in_features=in_features, classes=tuple(classes), hidden=hidden, imgsz=imgsz)
