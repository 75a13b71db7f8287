"""One task's YOLOv8 PAN neck (layers 10..21 of YOLOv8-seg): top-down, then bottom-up."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.net.blocks import C2f, Conv
from model.net.scales import Scale

# Official layer index -> our attribute name (layers 10, 11, 13, 14, 17 and 20 are the
# parameter-free up-samplings and concatenations).
NECK_LAYERS: dict[int, str] = {
    12: "top_down_p4", 15: "top_down_p3", 16: "down_p3",
    18: "bottom_up_p4", 19: "down_p4", 21: "bottom_up_p5",
}


class PANNeck(nn.Module):
    """(P3, P4, P5) from the backbone -> fused (N3, N4, N5) at strides 8, 16, 32.

    ``out_channels`` is ``(c(256), c(512), c(1024))`` of the scale.
    """

    def __init__(self, scale: Scale, in_channels: tuple[int, int, int]) -> None:
        super().__init__()
        c, n = scale.channels, scale.repeats
        c3, c4, c5 = in_channels
        self.top_down_p4 = C2f(c5 + c4, c(512), n(3))
        self.top_down_p3 = C2f(c(512) + c3, c(256), n(3))
        self.down_p3 = Conv(c(256), c(256), 3, 2)
        self.bottom_up_p4 = C2f(c(256) + c(512), c(512), n(3))
        self.down_p4 = Conv(c(512), c(512), 3, 2)
        self.bottom_up_p5 = C2f(c(512) + c5, c(1024), n(3))
        self.out_channels = (c(256), c(512), c(1024))

    def forward(self, features: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
                ) -> list[torch.Tensor]:
        p3, p4, p5 = features
        t4 = self.top_down_p4(torch.cat((_up2(p5), p4), 1))
        n3 = self.top_down_p3(torch.cat((_up2(t4), p3), 1))
        n4 = self.bottom_up_p4(torch.cat((self.down_p3(n3), t4), 1))
        n5 = self.bottom_up_p5(torch.cat((self.down_p4(n4), p5), 1))
        return [n3, n4, n5]


def _up2(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="nearest")
