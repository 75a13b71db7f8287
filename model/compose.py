"""Transfer between models: compose single-task checkpoints (the paper's "lw"), add tasks,
change a task's head, and merge tasks of the same shapes into one shared-geometry branch."""

from __future__ import annotations

import copy
from pathlib import Path

import torch
from torch import nn

from common.errors import TeelabError
from model.net.build import build_branch, build_shared_branch
from model.net.multitask import MultiTaskModel, TaskBranch
from model.net.shared_geometry import group_name
from model.net.tasks import TaskSpec

Source = str | Path | MultiTaskModel


def load_any(source: Source) -> MultiTaskModel:
    """A model from a teelab checkpoint, an official ``yolov8*.pt``, or a model itself."""
    if isinstance(source, MultiTaskModel):
        return source
    from model.checkpoint import load_checkpoint
    from model.ultralytics_import import is_ultralytics_checkpoint, load_ultralytics

    if is_ultralytics_checkpoint(source):
        return load_ultralytics(source)
    return load_checkpoint(source)[0]


def compose(single_task_checkpoints: list[Source], backbone_from: Source) -> MultiTaskModel:
    """One model: the backbone of ``backbone_from``, each source's tasks (neck and head).

    Every task keeps its own neck and head weights, so with the same backbone weights a
    composed task gives exactly its source's outputs. All sources must share one scale. The
    state head on crops (:mod:`model.net.state_crops`) reads the backbone's features alone,
    so ``backbone_from``'s comes along with its backbone.
    """
    if not single_task_checkpoints:
        raise TeelabError("compose needs at least one source checkpoint")
    sources = [load_any(source) for source in single_task_checkpoints]
    same = [i for i, source in enumerate(single_task_checkpoints) if _same(source, backbone_from)]
    base = sources[same[0]] if same else load_any(backbone_from)
    branches = nn.ModuleDict()
    for given, source in zip(single_task_checkpoints, sources, strict=True):
        if source.scale != base.scale:
            raise TeelabError(f"{given}: scale {source.scale} differs from the backbone's "
                              f"scale {base.scale}")
        for name, branch in source.tasks.items():
            taken = [task for task in branch.specs for other in branches.values()
                     if task in other.specs]
            if taken:
                raise TeelabError(f"task {taken[0]} comes from more than one source ({given})")
            branches[name] = copy.deepcopy(branch)
    return MultiTaskModel(copy.deepcopy(base.backbone), branches,
                          state_crops=copy.deepcopy(getattr(base, "state_crops", None))).eval()


def take_branch(model: MultiTaskModel, task: str, donor: Source) -> MultiTaskModel:
    """Puts ``donor``'s branch for ``task`` into ``model`` in place of its own.

    A branch only fits the features it was trained on, so ``donor``'s backbone must be
    ``model``'s bit for bit: a branch trained with ``--freeze-backbone`` from ``model``'s
    weights, say. The other tasks and the backbone are untouched.
    """
    given, donor = donor, load_any(donor)
    for name, which in ((task, model), (task, donor)):
        if name not in which.specs:
            raise TeelabError(f"task {name}: {'the model' if which is model else given} has no "
                              f"such task (it has {', '.join(which.specs)})")
    theirs, ours = donor.backbone.state_dict(), model.backbone.state_dict()
    if theirs.keys() != ours.keys() or any(not torch.equal(theirs[k], ours[k]) for k in ours):
        raise TeelabError(f"{given}: its backbone is not the model's; a task's branch fits only "
                          "the backbone it was trained on (train it with --freeze-backbone)")
    name = donor.branch_name(task)
    if name != model.branch_name(task):
        raise TeelabError(f"task {task}: the branch {name} of {given} is not the model's "
                          f"{model.branch_name(task)} (shared geometry differs)")
    _install(model, name, copy.deepcopy(donor.tasks[name]))
    return model


def _same(a: Source, b: Source) -> bool:
    if isinstance(a, MultiTaskModel) or isinstance(b, MultiTaskModel):
        return a is b
    return Path(a).resolve() == Path(b).resolve()


def copy_matching(target: nn.Module, source: nn.Module | dict[str, torch.Tensor]) -> list[str]:
    """Copies every tensor of ``source`` (a module or a state dict) whose name and shape
    agree; returns the names left as they were."""
    found = source if isinstance(source, dict) else source.state_dict()
    skipped = []
    with torch.no_grad():
        for name, value in target.state_dict().items():
            if name in found and found[name].shape == value.shape:
                value.copy_(found[name])
            else:
                skipped.append(name)
    return skipped


def add_task(model: MultiTaskModel, spec: TaskSpec, init_from: str | Path | TaskBranch |
             MultiTaskModel | None = None, head: str | None = None) -> MultiTaskModel:
    """Adds a branch for ``spec`` in place; the other tasks and the backbone are untouched.

    ``init_from`` seeds the new neck and head wherever names and shapes agree (the class
    layer of a head with another class count stays fresh): a task name of ``model``, a
    branch, a model or a checkpoint path (its task of the same name, else its first).
    """
    if spec.name in model.specs:
        raise TeelabError(f"model already has a task {spec.name}")
    variant = head or (model.head_variant if model.head_variant != "mixed" else "hyctas")
    branch = build_branch(spec, model.backbone.scale, variant, model.backbone.out_channels)
    if init_from is not None:
        copy_matching(branch, _seed_branch(model, spec, init_from))
    _install(model, spec.name, branch)
    return model


def _install(model: MultiTaskModel, name: str, branch: nn.Module) -> None:
    """Puts ``branch`` into ``model`` as ``name``, on the model's device, dtype and mode."""
    reference = next(model.parameters())
    branch.to(device=reference.device, dtype=reference.dtype).train(model.training)
    model.tasks[name] = branch


def _seed_branch(model: MultiTaskModel, spec: TaskSpec, init_from) -> nn.Module:
    """The branch to seed from; a shared-geometry one seeds the neck, boxes and masks."""
    if isinstance(init_from, TaskBranch):
        return init_from
    if isinstance(init_from, str) and init_from in model.specs:
        return model.branch_of(init_from)
    seed = load_any(init_from)
    if seed.scale != model.scale:
        raise TeelabError(f"{init_from}: scale {seed.scale} differs from the model's {model.scale}")
    return seed.branch_of(spec.name) if spec.name in seed.specs else next(iter(seed.tasks.values()))


def set_head(model: MultiTaskModel, task: str, variant: str) -> list[str]:
    """Gives ``task`` a head of ``variant`` in place, keeping its neck.

    The new head starts from the old one wherever names and shapes agree: going from
    ``hyctas`` to ``yolov8`` keeps the convolutions and drops the attention block. Returns
    the names of the branch's tensors that start fresh.
    """
    if task not in model.specs:
        raise TeelabError(f"the model has no task {task!r} (it has {', '.join(model.specs)})")
    old = model.branch_of(task)
    if old.head.variant == variant:
        return []
    if len(old.specs) > 1:
        raise TeelabError(f"task {task} shares its branch with {', '.join(t for t in old.specs if t != task)} "
                          f"(shared geometry); the group keeps its {old.head.variant} head")
    branch = build_branch(old.spec, model.backbone.scale, variant, model.backbone.out_channels)
    fresh = copy_matching(branch, old)
    _install(model, task, branch)
    return fresh


def share_geometry(model: MultiTaskModel, tasks: list[str]) -> MultiTaskModel:
    """Replaces the separate branches of ``tasks`` by one shared-geometry branch, in place.

    The shared branch takes the first task's neck, boxes, mask coefficients, Proto and
    head variant, and each task keeps its own class branch, wherever names and shapes
    agree; the other tasks and the backbone are untouched. A model whose branch already
    shares exactly ``tasks`` is returned as it is.
    """
    specs = model.specs
    missing = [task for task in tasks if task not in specs]
    if missing:
        raise TeelabError(f"the model has no task {', '.join(missing)} (it has {', '.join(specs)})")
    if list(tasks) in model.shared_geometry:
        return model
    sources = {task: model.branch_of(task) for task in tasks}
    already = [task for task, source in sources.items() if len(source.specs) > 1]
    if already:
        raise TeelabError(f"task {already[0]} already shares geometry with "
                          f"{', '.join(t for t in sources[already[0]].specs if t != already[0])}")
    first = sources[tasks[0]]
    shared = build_shared_branch([specs[task] for task in tasks], model.backbone.scale,
                                 first.head.variant, model.backbone.out_channels)
    found = {name: value for name, value in first.state_dict().items()
             if not name.startswith("head.cls.")}
    for task, source in sources.items():
        found.update({f"head.cls.{task}.{name[len('head.cls.'):]}": value
                      for name, value in source.state_dict().items() if name.startswith("head.cls.")})
    copy_matching(shared, found)
    # The group takes its first task's place among the branches.
    branches: list[tuple[str, nn.Module]] = []
    for name, branch in model.tasks.items():
        if tasks[0] in branch.specs:
            branches.append((group_name(tasks), shared))
        elif not set(branch.specs) & set(tasks):
            branches.append((name, branch))
    model.tasks = nn.ModuleDict(branches)
    _install(model, group_name(tasks), shared)
    return model
