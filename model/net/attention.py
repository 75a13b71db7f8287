"""HyCTAS's light self-attention block and light convolution block (DESIGN section 4).

Both keep the shape: (B, C, H, W) -> (B, C_out, H, W), and both do their heavy work at
half resolution. The HyCTAS head puts one attention block, then one light conv block, in
front of every level's branches (:class:`HyctasRefine`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def conv_bn(c_in: int, c_out: int, kernel: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, kernel, 1, kernel // 2, bias=False),
                         nn.BatchNorm2d(c_out))


def _half(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=0.5, mode="bilinear", align_corners=False)


def _resize_to(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    # Explicit size, so odd feature maps come back to exactly their own size.
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)


class SAGANAttention(nn.Module):
    """Single-head self-attention over all positions: (B, C, h, w) -> (B, C, h, w).

    q and k are 1x1 convs to C/8, v a 1x1 conv to C; the scores are plain dot products
    (no 1/sqrt(d), as in SAGAN), softmaxed over the N = h*w tokens; ``gamma * out + x``
    with ``gamma`` starting at 0, so a fresh block is the identity.

    It runs through ``scaled_dot_product_attention`` with q and k zero-padded from C/8 to
    C channels: the scores are unchanged (the zeros add nothing), and with equal head
    sizes torch picks its fused flash kernel, which tiles the N x N scores instead of
    holding them (on a 2-core CPU it is also 2-4x faster than the unfused path).
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        inner = max(channels // 8, 1)
        self.query = nn.Conv2d(channels, inner, 1)
        self.key = nn.Conv2d(channels, inner, 1)
        self.value = nn.Conv2d(channels, channels, 1)
        self.gamma = nn.Parameter(torch.zeros(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, channels, h, w = x.shape
        pad = (0, channels - self.query.out_channels)
        q = F.pad(self.query(x).flatten(2).transpose(1, 2), pad)  # (B, N, C), C/8 used
        k = F.pad(self.key(x).flatten(2).transpose(1, 2), pad)  # (B, N, C), C/8 used
        v = self.value(x).flatten(2).transpose(1, 2)  # (B, N, C)
        out = F.scaled_dot_product_attention(q[:, None], k[:, None], v[:, None], scale=1.0)
        out = out[:, 0].transpose(1, 2).reshape(batch, channels, h, w)
        return self.gamma * out + x


class LightSelfAttention(nn.Module):
    """HyCTAS's self-attention cell: (B, c_in, H, W) -> (B, c_out, H, W).

    net1 (1x1 conv-BN-ReLU) -> half size -> SAGAN attention -> BN, ReLU -> full size ->
    net3 (1x1 conv, BN with weight 0) -> ReLU(net3 + shortcut). With net3's BN weight at
    zero a fresh block passes its input through the shortcut (then a ReLU).
    """

    def __init__(self, c_in: int, c_out: int | None = None) -> None:
        super().__init__()
        c_out = c_out or c_in
        self.net1 = nn.Sequential(*conv_bn(c_in, c_out), nn.ReLU(inplace=True))
        self.attention = SAGANAttention(c_out)
        self.post = nn.Sequential(nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))
        self.net3 = conv_bn(c_out, c_out)
        nn.init.zeros_(self.net3[1].weight)
        self.shortcut = nn.Identity() if c_in == c_out else conv_bn(c_in, c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.post(self.attention(_half(self.net1(x))))
        return F.relu(self.net3(_resize_to(y, x)) + self.shortcut(x))


class LightConvBlock(nn.Module):
    """HyCTAS's light conv cell: (B, c_in, H, W) -> (B, c_out, H, W).

    half size -> 3x3 conv-BN -> ReLU -> 3x3 conv-BN -> full size, plus a 1x1 conv-BN
    shortcut at full size, then ReLU.
    """

    def __init__(self, c_in: int, c_out: int | None = None) -> None:
        super().__init__()
        c_out = c_out or c_in
        self.body = nn.Sequential(*conv_bn(c_in, c_out, 3), nn.ReLU(inplace=True),
                                  *conv_bn(c_out, c_out, 3))
        self.shortcut = conv_bn(c_in, c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(_resize_to(self.body(_half(x)), x) + self.shortcut(x))


class HyctasRefine(nn.Sequential):
    """The HyCTAS head's per-level prefix: attention cell, then light conv cell."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.attention = LightSelfAttention(channels)
        self.conv = LightConvBlock(channels)
