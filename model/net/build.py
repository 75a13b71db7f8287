"""``build_*`` functions: a whole model from task specs, a scale and a head variant."""

from __future__ import annotations

from torch import nn

from common.errors import TeelabError
from model.net.backbone import build_backbone
from model.net.heads import HEAD_VARIANTS, build_head
from model.net.multitask import MultiTaskModel, TaskBranch
from model.net.neck import PANNeck
from model.net.scales import Scale, get_scale
from model.net.shared_geometry import SharedGeometryBranch, SharedSegment, check_groups, group_name
from model.net.tasks import TaskSpec


def _neck(scale: str | Scale, head: str, in_channels: tuple[int, int, int] | None
          ) -> tuple[Scale, PANNeck]:
    if head not in HEAD_VARIANTS:
        raise TeelabError(f"head must be one of {', '.join(HEAD_VARIANTS)}, got {head!r}")
    scale = get_scale(scale) if isinstance(scale, str) else scale
    c = scale.channels
    return scale, PANNeck(scale, in_channels or (c(256), c(512), c(1024)))


def build_branch(spec: TaskSpec, scale: str | Scale = "n", head: str = "hyctas",
                 in_channels: tuple[int, int, int] | None = None) -> TaskBranch:
    """A task's neck and head for a backbone of the same scale."""
    scale, neck = _neck(scale, head, in_channels)
    return TaskBranch(spec, neck, build_head(spec, neck.out_channels, head, scale.channels(256)))


def build_shared_branch(specs: list[TaskSpec], scale: str | Scale = "n", head: str = "hyctas",
                        in_channels: tuple[int, int, int] | None = None) -> SharedGeometryBranch:
    """One neck and one instance head (boxes, masks) for segment tasks of the same shapes,
    with a class branch per task (:mod:`model.net.shared_geometry`)."""
    scale, neck = _neck(scale, head, in_channels)
    shared = SharedSegment(task_classes={spec.name: spec.num_classes for spec in specs},
                           in_channels=neck.out_channels, variant=head,
                           proto_channels=scale.channels(256))
    return SharedGeometryBranch(specs, neck, shared)


def build_branches(specs: list[TaskSpec], scale: Scale, in_channels: tuple[int, int, int],
                   heads: dict[str, str], shared_geometry: list[list[str]] = ()) -> nn.ModuleDict:
    """The branches of a model, in the order of ``specs``: one per task, or one per group
    of ``shared_geometry`` at its first task's place. ``heads``: task -> head variant; the
    tasks of a group must agree on theirs."""
    by_name = {spec.name: spec for spec in specs}
    groups = check_groups(list(shared_geometry), by_name)
    group_of = {task: group for group in groups for task in group}
    branches = nn.ModuleDict()
    for spec in specs:
        group = group_of.get(spec.name)
        if group is None:
            branches[spec.name] = build_branch(spec, scale, heads[spec.name], in_channels)
        elif spec.name == group[0]:
            variants = {heads[task] for task in group}
            if len(variants) != 1:
                raise TeelabError(f"shared geometry {group_name(group)!r}: its tasks have the "
                                  f"head variants {sorted(variants)}; they share one head")
            branches[group_name(group)] = build_shared_branch(
                [by_name[task] for task in group], scale, variants.pop(), in_channels)
    return branches


def build_model(specs: list[TaskSpec], scale: str = "n", head: str = "hyctas", *,
                shared_geometry: list[list[str]] = ()) -> MultiTaskModel:
    """One shared backbone and one branch per spec, in the order given; each group of
    ``shared_geometry`` (e.g. ``[["state", "layer"]]``) gets one shared branch instead."""
    if not specs:
        raise TeelabError("a model needs at least one task")
    names = [spec.name for spec in specs]
    if len(set(names)) != len(names):
        raise TeelabError(f"task names must be unique, got {', '.join(names)}")
    backbone = build_backbone(scale)
    branches = build_branches(specs, backbone.scale, backbone.out_channels,
                              {name: head for name in names}, shared_geometry)
    return MultiTaskModel(backbone, branches)


def build_single_task(spec: TaskSpec, scale: str = "n", head: str = "hyctas") -> MultiTaskModel:
    return build_model([spec], scale, head)
