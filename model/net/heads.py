"""Task heads: YOLOv8 Detect, Segment (Proto + 32 mask coefficients) and Pose.

Each head takes the neck's three levels (strides 8, 16, 32) and comes in two variants:
``yolov8`` (plain) and ``hyctas``, which first passes every level through HyCTAS's light
self-attention cell and light conv cell (:class:`model.net.attention.HyctasRefine`).

Outputs, A = total anchors over the levels (see :mod:`model.net.anchors`):

- train mode: ``{"feats": [(B, 4*16 + nc, h_l, w_l)] * 3}``, plus for segment
  ``"mask_coef": (B, 32, A)`` and ``"proto": (B, 32, H/4, W/4)``, plus for pose
  ``"kpts": (B, K*D, A)`` raw;
- eval mode: ``{"boxes": (B, A, 4) xyxy input pixels, "scores": (B, A, nc) sigmoid}``,
  plus ``"mask_coef": (B, A, 32)``, ``"proto"`` as in training, and ``"kpts": (B, A, K, D)``
  in input pixels with sigmoid visibility.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from model.net.anchors import STRIDES, dist2bbox, make_anchors
from model.net.attention import HyctasRefine
from model.net.blocks import DFL, Conv, Proto
from model.net.tasks import TaskSpec

HEAD_VARIANTS = ("yolov8", "hyctas")
REG_MAX = 16
MASK_COEFFICIENTS = 32

# Official YOLOv8 head attribute -> ours (``model.22.cv2...`` is ``head.box...``).
HEAD_KEYS: dict[str, str] = {"cv2": "box", "cv3": "cls", "proto": "proto", "dfl": "dfl"}
EXTRA_HEAD_KEY: dict[str, str] = {"segment": "coef", "pose": "kpt"}  # official "cv4"


def branch(c_in: int, hidden: int, c_out: int) -> nn.Sequential:
    """Two 3x3 Convs and a 1x1 prediction conv: (B, c_in, h, w) -> (B, c_out, h, w)."""
    return nn.Sequential(Conv(c_in, hidden, 3), Conv(hidden, hidden, 3),
                         nn.Conv2d(hidden, c_out, 1))


def class_branches(in_channels: tuple[int, int, int], num_classes: int) -> nn.ModuleList:
    """One class-logit branch per level: (B, c_l, h, w) -> (B, num_classes, h, w)."""
    hidden = max(in_channels[0], min(num_classes, 100))
    return nn.ModuleList(branch(c, hidden, num_classes) for c in in_channels)


def box_branches(in_channels: tuple[int, int, int]) -> nn.ModuleList:
    """One DFL box branch per level: (B, c_l, h, w) -> (B, 4 * REG_MAX, h, w)."""
    hidden = max(16, in_channels[0] // 4, 4 * REG_MAX)
    return nn.ModuleList(branch(c, hidden, 4 * REG_MAX) for c in in_channels)


def refine_cells(in_channels: tuple[int, int, int], variant: str) -> nn.ModuleList | None:
    """HyCTAS's refinement of every level for the ``hyctas`` variant, None for ``yolov8``."""
    if variant not in HEAD_VARIANTS:
        raise ValueError(f"head variant must be one of {HEAD_VARIANTS}, got {variant!r}")
    return nn.ModuleList(HyctasRefine(c) for c in in_channels) if variant == "hyctas" else None


def refined(refine: nn.ModuleList | None, feats: list[torch.Tensor]) -> list[torch.Tensor]:
    """The levels through their refinement cells (unchanged without any)."""
    if refine is None:
        return feats
    return [cell(x) for cell, x in zip(refine, feats, strict=True)]


def coefficient_branches(in_channels: tuple[int, int, int]) -> nn.ModuleList:
    """One mask-coefficient branch per level: (B, c_l, h, w) -> (B, 32, h, w)."""
    hidden = max(in_channels[0] // 4, MASK_COEFFICIENTS)
    return nn.ModuleList(branch(c, hidden, MASK_COEFFICIENTS) for c in in_channels)


@torch.no_grad()
def init_head_biases(box: nn.ModuleList, cls: nn.ModuleList, num_classes: int,
                     strides: tuple[int, ...], image_size: int = 640) -> None:
    """Box logits start at 1; class logits at the log of a small object prior.

    The prior assumes about 5 objects per image spread over the (image/stride)^2 cells
    of a level, so early training is not swamped by confident false positives.
    """
    for box_level, cls_level, stride in zip(box, cls, strides, strict=True):
        box_level[-1].bias.fill_(1.0)
        cls_level[-1].bias.fill_(math.log(5 / num_classes / (image_size / stride) ** 2))


def decode_box_logits(dfl: DFL, box_logits: torch.Tensor, points: torch.Tensor,
                      stride: torch.Tensor) -> torch.Tensor:
    """DFL logits (B, 4 * REG_MAX, A) -> boxes (B, A, 4) xyxy in input pixels."""
    distances = dfl(box_logits).transpose(1, 2)  # (B, A, 4) in grid units
    return dist2bbox(distances, points) * stride


class Detect(nn.Module):
    """Boxes (DFL, reg_max 16) and class scores per anchor."""

    task_type = "detect"

    def __init__(self, num_classes: int, in_channels: tuple[int, int, int],
                 variant: str = "yolov8", strides: tuple[int, ...] = STRIDES) -> None:
        super().__init__()
        self.num_classes, self.variant, self.strides = num_classes, variant, tuple(strides)
        self.reg_max = REG_MAX
        self.refine = refine_cells(in_channels, variant)
        self.box = box_branches(in_channels)
        self.cls = class_branches(in_channels, num_classes)
        self.dfl = DFL(REG_MAX)
        self.init_biases()

    def init_biases(self, image_size: int = 640) -> None:
        init_head_biases(self.box, self.cls, self.num_classes, self.strides, image_size)

    def forward(self, feats: list[torch.Tensor]) -> dict:
        feats = refined(self.refine, feats)
        raw = [torch.cat((box(x), cls(x)), 1)
               for box, cls, x in zip(self.box, self.cls, feats, strict=True)]
        extra = self.extra_outputs(feats)
        if self.training:
            return {"feats": raw, **extra}
        points, stride = make_anchors([x.shape[-2:] for x in raw], self.strides,
                                      device=raw[0].device, dtype=raw[0].dtype)
        return {**self.decode_boxes(raw, points, stride),
                **self.decode_extra(extra, points, stride)}

    def extra_outputs(self, feats: list[torch.Tensor]) -> dict:
        """Per-type raw outputs beside the box and class maps (none for detect)."""
        return {}

    def decode_extra(self, extra: dict, points: torch.Tensor, stride: torch.Tensor) -> dict:
        return {}

    def decode_boxes(self, raw: list[torch.Tensor], points: torch.Tensor,
                     stride: torch.Tensor) -> dict:
        """(B, 64 + nc, h, w) per level -> boxes (B, A, 4) xyxy pixels, scores (B, A, nc)."""
        flat = torch.cat([x.flatten(2) for x in raw], 2)  # (B, 64 + nc, A)
        box_logits, cls_logits = flat.split((4 * self.reg_max, self.num_classes), 1)
        return {"boxes": decode_box_logits(self.dfl, box_logits, points, stride),
                "scores": cls_logits.sigmoid().transpose(1, 2)}


class Segment(Detect):
    """Detect plus 32 mask coefficients per anchor and 32 prototypes at 1/4 resolution."""

    task_type = "segment"

    def __init__(self, num_classes: int, in_channels: tuple[int, int, int],
                 variant: str = "yolov8", proto_channels: int = 256,
                 strides: tuple[int, ...] = STRIDES) -> None:
        super().__init__(num_classes, in_channels, variant, strides)
        self.coef = coefficient_branches(in_channels)
        self.proto = Proto(in_channels[0], proto_channels, MASK_COEFFICIENTS)

    def extra_outputs(self, feats: list[torch.Tensor]) -> dict:
        coef = torch.cat([head(x).flatten(2) for head, x in zip(self.coef, feats, strict=True)], 2)
        return {"mask_coef": coef, "proto": self.proto(feats[0])}

    def decode_extra(self, extra: dict, points: torch.Tensor, stride: torch.Tensor) -> dict:
        return {"mask_coef": extra["mask_coef"].transpose(1, 2), "proto": extra["proto"]}


class Pose(Detect):
    """Detect plus K keypoints per anchor, each (x, y) or (x, y, visibility)."""

    task_type = "pose"

    def __init__(self, num_classes: int, in_channels: tuple[int, int, int],
                 variant: str = "yolov8", kpt_shape: tuple[int, int] = (17, 3),
                 strides: tuple[int, ...] = STRIDES) -> None:
        super().__init__(num_classes, in_channels, variant, strides)
        self.kpt_shape = tuple(kpt_shape)
        values = self.kpt_shape[0] * self.kpt_shape[1]
        c_kpt = max(in_channels[0] // 4, values)
        self.kpt = nn.ModuleList(branch(c, c_kpt, values) for c in in_channels)

    def extra_outputs(self, feats: list[torch.Tensor]) -> dict:
        kpts = torch.cat([head(x).flatten(2) for head, x in zip(self.kpt, feats, strict=True)], 2)
        return {"kpts": kpts}

    def decode_extra(self, extra: dict, points: torch.Tensor, stride: torch.Tensor) -> dict:
        """Raw (B, K*D, A) -> (B, A, K, D): x = (2 raw_x + anchor_x - 0.5) * stride, etc."""
        count, dims = self.kpt_shape
        raw = extra["kpts"].transpose(1, 2).reshape(-1, points.shape[0], count, dims)
        xy = (raw[..., :2] * 2.0 + (points[:, None, :] - 0.5)) * stride[:, None, :]
        if dims == 3:
            return {"kpts": torch.cat((xy, raw[..., 2:3].sigmoid()), -1)}
        return {"kpts": xy}


def build_head(spec: TaskSpec, in_channels: tuple[int, int, int], variant: str,
               proto_channels: int) -> Detect:
    """The head for a :class:`model.net.tasks.TaskSpec`."""
    if spec.type == "segment":
        return Segment(spec.num_classes, in_channels, variant, proto_channels)
    if spec.type == "pose":
        return Pose(spec.num_classes, in_channels, variant, spec.kpt_shape)
    return Detect(spec.num_classes, in_channels, variant)
