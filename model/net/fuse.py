"""Batch norm folded into the convolution before it, for inference.

At inference a BatchNorm2d is a per-channel affine map, y = (x - mean) / sqrt(var + eps)
* weight + bias, so it can be folded into the preceding Conv2d's weights and bias: one
op less per layer and one pass over the activations less. :func:`fold_batch_norms` does
that for every ``Conv`` block (``conv`` then ``bn``) and for every ``nn.Sequential``
where a BatchNorm2d follows a Conv2d directly; a BatchNorm2d with no convolution right
before it (the one after HyCTAS's attention) stays.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


@torch.no_grad()
def folded_conv(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A Conv2d with bias that computes ``bn(conv(x))`` with ``bn``'s running statistics."""
    fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                      conv.padding, conv.dilation, conv.groups, bias=True,
                      padding_mode=conv.padding_mode, device=conv.weight.device,
                      dtype=conv.weight.dtype)
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    fused.bias.copy_((bias - bn.running_mean) * scale + bn.bias)
    return fused


def _foldable(first: nn.Module, second: nn.Module) -> bool:
    return (type(first) is nn.Conv2d and type(second) is nn.BatchNorm2d
            and second.track_running_stats and second.affine)


def fold_batch_norms(model: nn.Module, in_place: bool = False) -> nn.Module:
    """``model`` (a copy of it unless ``in_place``) in eval mode with its batch norms
    folded; each folded BatchNorm2d becomes an ``nn.Identity``. Training the result
    would train no batch norm, so it is for inference only."""
    model = model if in_place else copy.deepcopy(model)
    model.eval()
    count = 0
    for module in model.modules():
        conv, bn = getattr(module, "conv", None), getattr(module, "bn", None)
        if conv is not None and bn is not None and _foldable(conv, bn):
            module.conv, module.bn = folded_conv(conv, bn), nn.Identity()
            count += 1
        if isinstance(module, nn.Sequential):
            for i in range(len(module) - 1):
                if _foldable(module[i], module[i + 1]):
                    module[i], module[i + 1] = folded_conv(module[i], module[i + 1]), nn.Identity()
                    count += 1
    model.folded_batch_norms = count
    return model


def inference_model(model: nn.Module, device: torch.device, in_place: bool = False) -> nn.Module:
    """``model`` as the Predictor runs it: on ``device``, eval mode, batch norms folded,
    and channels-last on CPU, where the bench measured it faster (oneDNN's convolutions
    prefer NHWC there). A copy unless ``in_place``, so a model still being trained is
    left as it is."""
    model = fold_batch_norms(model.to(device), in_place=in_place)
    if device.type == "cpu":
        model = model.to(memory_format=torch.channels_last)
    return model


def inference_input(images: torch.Tensor, device: torch.device) -> torch.Tensor:
    """A (B, 3, H, W) batch in the memory format :func:`inference_model` chose."""
    images = images.to(device)
    return images.contiguous(memory_format=torch.channels_last) if device.type == "cpu" else images
