"""``build_*`` functions: a whole model from task specs, a scale and a head variant."""

from __future__ import annotations

from torch import nn

from common.errors import TeelabError
from model.net.backbone import build_backbone
from model.net.heads import HEAD_VARIANTS, build_head
from model.net.multitask import MultiTaskModel, TaskBranch
from model.net.neck import PANNeck
from model.net.scales import Scale, get_scale
from model.net.tasks import TaskSpec


def build_branch(spec: TaskSpec, scale: str | Scale = "n", head: str = "hyctas",
                 in_channels: tuple[int, int, int] | None = None) -> TaskBranch:
    """A task's neck and head for a backbone of the same scale."""
    if head not in HEAD_VARIANTS:
        raise TeelabError(f"head must be one of {', '.join(HEAD_VARIANTS)}, got {head!r}")
    scale = get_scale(scale) if isinstance(scale, str) else scale
    c = scale.channels
    neck = PANNeck(scale, in_channels or (c(256), c(512), c(1024)))
    return TaskBranch(spec, neck, build_head(spec, neck.out_channels, head, c(256)))


def build_model(specs: list[TaskSpec], scale: str = "n", head: str = "hyctas") -> MultiTaskModel:
    """One shared backbone and one branch per spec, in the order given."""
    if not specs:
        raise TeelabError("a model needs at least one task")
    names = [spec.name for spec in specs]
    if len(set(names)) != len(names):
        raise TeelabError(f"task names must be unique, got {', '.join(names)}")
    backbone = build_backbone(scale)
    branches = nn.ModuleDict({spec.name: build_branch(spec, backbone.scale, head,
                                                      backbone.out_channels)
                              for spec in specs})
    return MultiTaskModel(backbone, branches)


def build_single_task(spec: TaskSpec, scale: str = "n", head: str = "hyctas") -> MultiTaskModel:
    return build_model([spec], scale, head)
