"""What one training run holds: datasets, loader, model, loss, validation and saving.

:mod:`model.train.loop` owns the loop; this module owns how a run is set up from its config.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import ConcatDataset, DataLoader, DistributedSampler

from common.errors import TeelabError
from model.checkpoint import (
    carried_inference_settings,
    checkpoint_paths,
    load_checkpoint,
    save_checkpoint,
)
from model.compose import add_task, set_head, share_geometry
from model.data.augment import AugmentConfig
from model.data.data_index import index_dataset, specs_from_folder
from model.data.dataset_folder import check_dataset_folder, task_file
from model.data.datasets import MultiTaskDataset, PartsCropDataset, make_loader
from model.eval.evaluate import evaluate_model
from model.net.build import build_model
from model.net.multitask import MultiTaskModel
from model.net.tasks import TaskSpec
from model.predictor import Predictor
from model.train.distributed import Rank
from model.train.frozen_norm import freeze_norm_weights
from model.train.multitask_loss import MultiTaskLoss

# Augmentation strengths by name. "light" keeps the colours and the flip and moves shapes
# only a little: for tiny datasets and short runs that must fit their own images.
AUGMENT_PRESETS = {
    "default": AugmentConfig(),
    "light": AugmentConfig(hsv_h=0.01, hsv_s=0.3, hsv_v=0.2, scale=0.1, translate=0.05, degrees=0.0),
    "off": AugmentConfig.off(),
}
VAL_CONF, VAL_IOU, VAL_MAX_DET = 0.001, 0.7, 100  # COCOeval counts 100 detections per image


def augment_config(name: str) -> AugmentConfig:
    if name not in AUGMENT_PRESETS:
        raise TeelabError(f"augment must be one of {', '.join(AUGMENT_PRESETS)}, got {name!r}")
    return AUGMENT_PRESETS[name]


@dataclass
class TrainingSetup:
    """What one run trains with, opened from its config: the model, loss, loader and tasks."""

    config: object
    device: torch.device
    rank: Rank
    model: nn.Module  # the module being trained (DDP-wrapped under torchrun)
    core: MultiTaskModel  # the bare model: specs, saving
    loss: MultiTaskLoss
    loader: DataLoader
    sampler: DistributedSampler | None
    parent: str | None
    tasks: list[str]  # the tasks this run trains
    # Channels-last on a single CPU process: oneDNN's convolutions, forward and backward,
    # were 6-9 % faster in that layout (CPU time of a 3-task step at 256 px batch 4 and
    # 320 px batch 8). Weights are saved contiguous whatever the layout.
    memory_format: torch.memory_format = torch.contiguous_format
    inherited: dict = field(default_factory=dict)  # JSON keys kept from the starting checkpoint
    scored: list[str] = field(default_factory=list)  # the tasks validated: those --data labels
    # State-dict prefixes of the layers this run leaves as they start (the EMA copies them)
    fixed_prefixes: tuple[str, ...] = ()

    @classmethod
    def open(cls, config, device: torch.device, rank: Rank, train_folder: Path | None = None) -> TrainingSetup:
        """``train_folder`` (default: ``config.data``) gives the training split; validation is
        always ``config.data``'s ``val`` split."""
        present = check_dataset_folder(config.data)
        # A fresh mix may label tasks that --data does not (real photos have no parts): those
        # train from the mix and are validated only where --data labels them.
        mixed = [t for t in check_dataset_folder(train_folder) if t not in present] if train_folder else []
        wanted = config.tasks or present + mixed
        missing = [t for t in wanted if t not in present + mixed]
        if missing:
            raise TeelabError(f"{config.data}: no task file for {', '.join(missing)} "
                              f"(found: {', '.join(present + mixed)})")
        torch.manual_seed(config.seed)
        folder_specs = {s.name: s for s in specs_from_folder(config.data, [t for t in wanted if t in present])}
        if mixed:
            folder_specs.update({s.name: s for s in specs_from_folder(train_folder, [t for t in wanted if t in mixed])})
        model, parent, inherited = _initial_model(config, wanted, folder_specs)
        if config.freeze_bn:
            freeze_norm_weights(model)
        fixed = _fixed_prefixes(config, model, wanted)
        specs = [model.specs[name] for name in wanted]
        train_set = (_training_set(config, specs, config.data) if train_folder is None
                     else _fresh_and_fixed(config, specs, train_folder))
        if len(train_set) == 0:
            raise TeelabError(f"{train_folder or config.data}: no readable training images")
        sampler = (DistributedSampler(train_set, num_replicas=rank.world_size, rank=rank.rank,
                                      seed=config.seed, shuffle=True) if rank.distributed else None)
        per_rank = len(train_set) // rank.world_size if rank.distributed else len(train_set)
        if per_rank == 0:
            raise TeelabError(f"{config.data}: {len(train_set)} training samples cannot feed "
                              f"{rank.world_size} ranks")
        batch = min(max(1, config.batch // rank.world_size), per_rank)
        loader = make_loader(train_set, batch_size=batch, shuffle=True, workers=config.workers,
                             seed=config.seed, sampler=sampler, drop_last=per_rank > batch)
        memory_format = (torch.channels_last if device.type == "cpu" and not rank.distributed
                         else torch.contiguous_format)
        model.to(device, memory_format=memory_format)
        trained: nn.Module = model
        if rank.distributed:
            trained = nn.parallel.DistributedDataParallel(
                model, device_ids=[rank.local_rank] if device.type == "cuda" else None,
                find_unused_parameters=True)
        loss = MultiTaskLoss(model, weights=config.task_weights or None)
        return cls(config, device, rank, trained, model, loss, loader, sampler, parent, list(wanted),
                   memory_format, inherited, [t for t in wanted if t in present], fixed)

    def use_training_folder(self, folder: Path) -> None:
        """Trains on ``folder``'s train split (a fresh mix each epoch) beside ``--data``'s own
        train split from now on; single process only."""
        if self.sampler is not None:
            raise TeelabError("fresh scenes every epoch are not supported under torchrun")
        specs = [self.core.specs[name] for name in self.tasks]
        train_set = _fresh_and_fixed(self.config, specs, folder)
        if len(train_set) == 0:
            raise TeelabError(f"{folder}: no readable training images")
        self.loader = make_loader(train_set, batch_size=self.loader.batch_size, shuffle=True,
                                  workers=self.config.workers, seed=self.config.seed,
                                  drop_last=self.loader.drop_last)

    def set_epoch(self, epoch: int) -> None:
        """Re-seeds the shuffle and augmentation for ``epoch``.

        Each epoch's order depends on (seed, epoch) alone, so a resumed run sees the very
        batches an uninterrupted one would have seen.
        """
        if self.sampler is not None:
            self.sampler.set_epoch(epoch)
        elif self.loader.generator is not None:
            self.loader.generator.manual_seed(self.config.seed * 100_003 + epoch)
        dataset = self.loader.dataset
        for part in getattr(dataset, "datasets", [dataset]):
            part.set_epoch(epoch)

    def to_device(self, batch: dict) -> dict:
        images = batch["images"].to(self.device, non_blocking=True)
        moved = {"images": images.contiguous(memory_format=self.memory_format), "meta": batch["meta"]}
        moved["tasks"] = {name: {k: v.to(self.device, non_blocking=True) for k, v in task.items()}
                          for name, task in batch["tasks"].items()}
        return moved

    def validate(self, model: MultiTaskModel, max_images: int | None = None) -> dict:
        """Mask and box mAP of ``model`` on the val split (zeros when there is none);
        ``max_images`` keeps the per-epoch check cheap (see :func:`score_model`)."""
        return score_model(model, self.scored, self.config.data, self.config.imgsz, str(self.device),
                           max_images=max_images)

    def checks_whole_split(self, max_images: int | None) -> bool:
        """Whether a check on ``max_images`` val images (see :meth:`validate`) scores them all."""
        specs = [self.core.specs[name] for name in self.scored]
        if max_images is None or not specs:
            return True
        return len(index_dataset(self.config.data, specs, "val")) <= max_images

    def save(self, model: MultiTaskModel, path: Path, metrics: dict, epoch: int,
             run: dict | None = None) -> None:
        config = self.config
        save_checkpoint(model, path, {
            **self.inherited, "imgsz": config.imgsz, "parts_convention": config.parts_convention,
            "data": {"folder": str(config.data), "tasks": self.tasks},
            "metrics": metrics, "parent": self.parent, "epoch": epoch,
            "train": config.to_json(), "run": run or {}})

    def load_weights(self, path: Path) -> MultiTaskModel:
        model, _ = load_checkpoint(path)
        return model


def score_model(model: MultiTaskModel, tasks: list[str], data: Path, imgsz: int,
                device: str = "cpu", split: str = "val", max_images: int | None = None,
                shared_shapes: bool = True) -> dict:
    """The ``eval`` report of ``model`` on ``split`` of ``data`` for ``tasks``.

    The predictor keeps the 100 best of conf >= 0.001 per image, as many as COCOeval
    counts; ``max_images`` scores only the split's first images by file name.
    """
    predictor = Predictor(model, device=device, imgsz=imgsz, conf=VAL_CONF, iou=VAL_IOU,
                          max_det=VAL_MAX_DET, shared_shapes=shared_shapes)
    return evaluate_model(predictor.predict, [model.specs[t] for t in tasks], data, split=split,
                          tasks=tasks, max_images=max_images)


def _initial_model(config, wanted: list[str], folder_specs: dict[str, TaskSpec]
                   ) -> tuple[MultiTaskModel, str | None, dict]:
    """A fresh model for the data's tasks, or the ``--weights`` one (gaining missing tasks),
    with the heads of ``config.task_heads``, then the tasks of each ``config.shared_geometry``
    group merged into one branch; ``--resume`` keeps the run's own heads and branches.
    ``folder_specs``: each wanted task's spec as its task file gives it."""
    model, parent, inherited = _starting_model(config, wanted, folder_specs)
    if not config.resume:
        for task, variant in config.task_heads.items():
            if task not in wanted:
                raise TeelabError(f"--task-heads names {task!r}, which is not trained "
                                  f"(tasks: {', '.join(wanted)})")
            set_head(model, task, variant)
        for group in config.shared_geometry:
            share_geometry(model, list(group))
    return model, parent, inherited


def _fixed_prefixes(config, model: MultiTaskModel, wanted: list[str]) -> tuple[str, ...]:
    """The backbone (with ``freeze_backbone``, its weights frozen here), the branches of tasks
    this run does not train and the state head on crops: their weights never move."""
    trained = {model.branch_name(task) for task in wanted}
    fixed = [f"tasks.{name}." for name in model.tasks if name not in trained]
    if getattr(model, "state_crops", None) is not None:
        # The state head on crops is fitted on its own (python -m model.train.state_crops),
        # never by the loop: it goes through a fine-tune as it came. On a backbone that moved
        # it still beats none (MODEL_CARD, "State on crops"); refitting it gains the rest.
        model.state_crops.requires_grad_(False)
        fixed.append("state_crops.")
    if config.freeze_backbone:
        if config.weights is None and not config.resume:
            raise TeelabError("--freeze-backbone needs --weights: a backbone that never "
                              "trains must start from a trained one")
        for parameter in model.backbone.parameters():
            parameter.requires_grad_(False)
        fixed.insert(0, "backbone.")
    return tuple(fixed)


def _starting_model(config, wanted: list[str], folder_specs: dict[str, TaskSpec]
                    ) -> tuple[MultiTaskModel, str | None, dict]:
    """The model a run starts from, its parent's path, and what the run's checkpoints keep
    of the starting checkpoint's JSON (:func:`~model.checkpoint.carried_inference_settings`)."""
    if config.resume:
        last = Path(config.out) / "last"
        if not checkpoint_paths(last)[1].exists():
            raise TeelabError(f"{config.out}: nothing to resume (no last.json)")
        model, meta = load_checkpoint(last)
        return model, meta.get("parent"), carried_inference_settings(meta, config.imgsz, config.parts_crops)
    if config.weights is None:
        return build_model([folder_specs[t] for t in wanted], scale=config.scale, head=config.head,
                           shared_geometry=config.shared_geometry), None, {}
    model, meta = load_checkpoint(config.weights)
    for name in wanted:
        if name not in model.specs:
            add_task(model, folder_specs[name])
        elif tuple(model.specs[name].classes) != tuple(folder_specs[name].classes):
            raise TeelabError(f"task {name}: the checkpoint's classes {list(model.specs[name].classes)} "
                              f"differ from the data's {list(folder_specs[name].classes)}")
    return model, str(config.weights), carried_inference_settings(meta, config.imgsz, config.parts_crops)


def _fresh_and_fixed(config, specs: list, folder: Path) -> torch.utils.data.Dataset:
    """The fresh mix in ``folder`` and whatever ``config.data`` holds in its train split
    (real photos, say), as one flat ``ConcatDataset`` (each part keeps its ``set_epoch``)."""
    parts = []
    for source in (folder, config.data):
        dataset = _training_set(config, specs, source)
        parts += getattr(dataset, "datasets", [dataset])
    return ConcatDataset([part for part in parts if len(part)])


def _training_set(config, specs: list, folder: Path) -> torch.utils.data.Dataset:
    augment = augment_config(config.augment)
    full = MultiTaskDataset(folder, specs, imgsz=config.imgsz, split="train", augment=augment,
                            seed=config.seed)
    names = {s.name for s in specs}
    if config.parts_crops and "parts" in names and task_file(folder, "state").is_file():
        crops = PartsCropDataset(folder, specs, imgsz=config.imgsz, split="train",
                                 augment=augment, seed=config.seed)
        if len(crops):
            return ConcatDataset([full, crops])
    return full
