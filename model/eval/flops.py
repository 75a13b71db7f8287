"""Parameters and GFLOPs per backbone and per task neck and head.

GFLOPs are 2 x the multiply-accumulates of every Conv2d and ConvTranspose2d, counted by
running one image through the model. A transposed conv is counted, by default, as a conv
over its *output* (the convention of YOLOv8's published table, which gives 12.6 GFLOPs for
YOLOv8n-seg at 640); ``transposed="input"`` counts its true multiply-accumulates instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from model.net.multitask import MultiTaskModel


@dataclass
class PartCost:
    params: int = 0
    gflops: float = 0.0

    def to_json(self) -> dict:
        return {"params": self.params, "gflops": round(self.gflops, 4)}


@dataclass
class ModelCost:
    """What :func:`count_model` reports; ``tasks[name]`` has ``neck`` and ``head`` parts."""

    backbone: PartCost
    tasks: dict[str, dict[str, PartCost]] = field(default_factory=dict)

    @property
    def params(self) -> int:
        return self.backbone.params + sum(self.task_total(name).params for name in self.tasks)

    @property
    def gflops(self) -> float:
        return self.backbone.gflops + sum(self.task_total(name).gflops for name in self.tasks)

    def task_total(self, name: str) -> PartCost:
        parts = self.tasks[name].values()
        return PartCost(sum(p.params for p in parts), sum(p.gflops for p in parts))

    def to_json(self) -> dict:
        """``info --json``'s shape: totals, backbone, and per task total, neck and head."""
        return {
            "params": self.params,
            "gflops": round(self.gflops, 4),
            "backbone": self.backbone.to_json(),
            "tasks": {name: {**self.task_total(name).to_json(),
                             **{part: cost.to_json() for part, cost in parts.items()}}
                      for name, parts in self.tasks.items()},
        }


def conv_macs(module: nn.Module, inputs: torch.Tensor, output: torch.Tensor,
              transposed: str = "output") -> int:
    """Multiply-accumulates of one image through a Conv2d / ConvTranspose2d call."""
    kernel = module.kernel_size[0] * module.kernel_size[1]
    if isinstance(module, nn.ConvTranspose2d) and transposed == "input":
        per_position = module.out_channels // module.groups * kernel
        return inputs[0].numel() * per_position
    c_in_per_group = module.in_channels // module.groups
    return output[0].numel() * c_in_per_group * kernel


def conv_gflops_by_module(model: nn.Module, run, transposed: str = "output") -> dict[str, float]:
    """GFLOPs of each conv module (by qualified name) during ``run()``, per image."""
    flops: dict[str, float] = {}
    hooks = []
    for name, module in model.named_modules():
        if isinstance(module, nn.Conv2d | nn.ConvTranspose2d):
            def hook(mod, args, output, name=name):
                macs = conv_macs(mod, args[0], output, transposed)
                flops[name] = flops.get(name, 0.0) + 2 * macs / 1e9
            hooks.append(module.register_forward_hook(hook))
    try:
        run()
    finally:
        for handle in hooks:
            handle.remove()
    return flops


def count_model(model: MultiTaskModel, imgsz: int = 640, transposed: str = "output") -> ModelCost:
    """Parameters (BN included, unfused) and GFLOPs at ``imgsz`` x ``imgsz``, batch 1."""
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    image = torch.zeros(1, 3, imgsz, imgsz, device=device)
    with torch.inference_mode():
        flops = conv_gflops_by_module(model, lambda: model(image), transposed)
    model.train(was_training)

    def part(module: nn.Module, prefix: str) -> PartCost:
        gflops = sum(v for k, v in flops.items() if k.startswith(prefix + "."))
        return PartCost(sum(p.numel() for p in module.parameters()), gflops)

    cost = ModelCost(backbone=part(model.backbone, "backbone"))
    for name, branch in model.tasks.items():
        cost.tasks[name] = {"neck": part(branch.neck, f"tasks.{name}.neck"),
                            "head": part(branch.head, f"tasks.{name}.head")}
    return cost
