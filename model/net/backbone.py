"""The shared YOLOv8 backbone (CSPDarknet with C2f and SPPF), layers 0..9 of YOLOv8."""

from __future__ import annotations

import torch
from torch import nn

from model.net.blocks import SPPF, C2f, Conv
from model.net.scales import Scale, get_scale

# Official layer index -> our attribute name. Inside each layer the names are YOLOv8's,
# so ``model.{i}.<rest>`` in an official state dict is ``backbone.{name}.<rest>`` here.
BACKBONE_LAYERS: dict[int, str] = {
    0: "stem", 1: "down_p2", 2: "stage_p2", 3: "down_p3", 4: "stage_p3",
    5: "down_p4", 6: "stage_p4", 7: "down_p5", 8: "stage_p5", 9: "sppf",
}


class Backbone(nn.Module):
    """(B, 3, H, W) -> P3 (B, c3, H/8, W/8), P4 (B, c4, H/16, W/16), P5 (B, c5, H/32, W/32).

    ``out_channels`` is ``(c3, c4, c5)``; P5 is the SPPF output.
    """

    def __init__(self, scale: Scale) -> None:
        super().__init__()
        self.scale = scale
        c = scale.channels
        n = scale.repeats
        self.stem = Conv(3, c(64), 3, 2)
        self.down_p2 = Conv(c(64), c(128), 3, 2)
        self.stage_p2 = C2f(c(128), c(128), n(3), shortcut=True)
        self.down_p3 = Conv(c(128), c(256), 3, 2)
        self.stage_p3 = C2f(c(256), c(256), n(6), shortcut=True)
        self.down_p4 = Conv(c(256), c(512), 3, 2)
        self.stage_p4 = C2f(c(512), c(512), n(6), shortcut=True)
        self.down_p5 = Conv(c(512), c(1024), 3, 2)
        self.stage_p5 = C2f(c(1024), c(1024), n(3), shortcut=True)
        self.sppf = SPPF(c(1024), c(1024), 5)
        self.out_channels = (c(256), c(512), c(1024))

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.stage_p2(self.down_p2(self.stem(images)))
        p3 = self.stage_p3(self.down_p3(x))
        p4 = self.stage_p4(self.down_p4(p3))
        p5 = self.sppf(self.stage_p5(self.down_p5(p4)))
        return p3, p4, p5


def build_backbone(scale: str | Scale = "n") -> Backbone:
    return Backbone(get_scale(scale) if isinstance(scale, str) else scale)
