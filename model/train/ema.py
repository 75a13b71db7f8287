"""Exponential moving average of the weights, the copy that gets evaluated and saved."""

from __future__ import annotations

import copy
import math

import torch
from torch import nn


class ModelEMA:
    """Keeps ``ema = d * ema + (1 - d) * weights`` with a decay that ramps up from 0.

    The ramp ``d = decay * (1 - exp(-updates / tau))`` lets the average follow the fast
    early changes instead of dragging the random initialisation along. Entries whose
    names start with one of ``fixed`` (layers the run does not train) are copied, not
    averaged, so that they stay bit for bit what they were.
    """

    def __init__(self, model: nn.Module, decay: float = 0.9999, tau: float = 2000.0,
                 updates: int = 0, fixed: tuple[str, ...] = ()) -> None:
        self.fixed = tuple(fixed)
        self.module = copy.deepcopy(_unwrap(model)).eval()
        for parameter in self.module.parameters():
            parameter.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, updates

    def current_decay(self) -> float:
        return self.decay * (1 - math.exp(-self.updates / self.tau))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.current_decay()
        source = _unwrap(model).state_dict()
        for name, value in self.module.state_dict().items():
            if value.dtype.is_floating_point and not name.startswith(self.fixed):
                value.mul_(d).add_(source[name].detach(), alpha=1 - d)
            else:
                value.copy_(source[name])


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if hasattr(model, "module") and isinstance(model.module, nn.Module) else model
