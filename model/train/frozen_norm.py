"""Frozen BatchNorm for fine-tuning: the start model's statistics and affine weights stay.

A retrain fine-tunes on a few reviewed images a batch of eight at a time. In training mode
every BatchNorm layer moves its running statistics toward those few batches (3 % a step);
with no weight change at all (lr 1e-8) that alone cost the layer task 2.6 mAP50-95 points
of its validation score in six steps (``teelab bench loop``'s round 3, README). Frozen,
the layers normalise with what the start model learned on thousands of scenes.
"""

from __future__ import annotations

from torch import nn


def norm_layers(model: nn.Module) -> list[nn.modules.batchnorm._BatchNorm]:
    return [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


def freeze_norm_weights(model: nn.Module) -> int:
    """Stops the optimiser from training BatchNorm's scale and shift; returns the count."""
    layers = norm_layers(model)
    for layer in layers:
        for parameter in layer.parameters(recurse=False):
            parameter.requires_grad_(False)
    return len(layers)


def keep_norm_statistics(model: nn.Module) -> None:
    """Puts every BatchNorm in eval mode (after ``model.train()``): the running mean and
    variance are used, not updated."""
    for layer in norm_layers(model):
        layer.eval()
