"""The training loop: one run writes a checkpoint pair, ``metrics.jsonl`` and a curves PNG.

    RUN/
      last.safetensors + last.json      the newest EMA weights: after the first and the
                                        last epoch, on Ctrl-C, and in between at most
                                        every LAST_EVERY_S seconds
      best.safetensors + best.json      the EMA weights with the best mean val mask mAP;
                                        its metrics are re-scored on the whole val split
      last.optim.safetensors + .json    raw weights and optimiser state, for --resume
      metrics.jsonl                     one line per epoch: losses and val mAP per task
      curves.png

Learning rate: the loss is the plain sum of the task losses, not multiplied by the batch
size as in YOLOv8. AdamW does not care (its steps are invariant to the scale of the
loss), so its default 1e-3 is the lr YOLOv8 itself picks for AdamW on short runs. SGD
would care, but the gradient clip at norm 10 binds on nearly every step both here
(measured norms 20-2000 per mean-loss gradient) and in YOLOv8 (whose gradient is the
batch size times larger), so the steps match at YOLOv8's own lr0 of 0.01.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from model.threads import apply_thread_policy
from model.train.curves import draw_curves
from model.train.distributed import Rank, init_from_env, pick_device, shutdown
from model.train.ema import ModelEMA
from model.train.frozen_norm import keep_norm_statistics
from model.train.interrupt import StepBoundaryInterrupt
from model.train.metrics_log import append_metrics, read_metrics
from model.train.schedule import learning_rate
from model.train.train_state import load_optimizer, save_optimizer

Progress = Callable[[dict], None]
EpochData = Callable[[int], Path]  # epoch -> the dataset folder whose train split that epoch uses
DEFAULT_LR = {"adamw": 1e-3, "sgd": 0.01}
# Writing last (EMA weights, raw weights and optimiser, each fsynced) took 0.8 s a time for
# the n-scale model on the 2-core VM: a fifth of a 2-step epoch, so short epochs save on a
# clock instead. A killed run loses at most this much training; Ctrl-C and SIGTERM lose none.
LAST_EVERY_S = 60.0


@dataclass
class TrainConfig:
    data: Path
    out: Path
    tasks: list[str] | None = None
    head: str = "hyctas"
    task_heads: dict[str, str] = field(default_factory=dict)  # per-task head variant overrides
    # Groups of segment tasks that share one instance branch (model/net/shared_geometry.py)
    shared_geometry: list[list[str]] = field(default_factory=list)
    scale: str = "n"
    imgsz: int = 640
    epochs: int = 100
    batch: int = 16  # in total; each of N DDP ranks takes batch // N
    lr: float | None = None  # None: DEFAULT_LR of the optimizer
    optimizer: str = "adamw"
    schedule: str = "cosine"
    weight_decay: float = 5e-4
    warmup_epochs: float = 1.0
    grad_clip: float = 10.0
    workers: int = 2
    seed: int = 0
    weights: Path | None = None
    resume: bool = False
    device: str | None = None
    augment: str = "default"  # default | light | off (model/train/trainer_parts.py AUGMENT_PRESETS)
    parts_crops: bool = True  # the paper's cropped mode for parts, beside the full images
    val_every: int = 1
    val_images: int | None = 64  # per-epoch check on this many val images; None: all
    threads: int | None = None  # torch and OpenCV threads of this process
    task_weights: dict[str, float] = field(default_factory=dict)
    parts_convention: str = "visual"
    max_steps: int | None = None  # stop early after this many optimiser steps (tests, DDP check)
    fresh: str | None = None  # the recipe of a fresh synthetic mix every epoch (recorded only)
    freeze_bn: bool = False  # BatchNorm keeps the start weights' statistics (model/train/frozen_norm.py)
    # The backbone keeps the start weights and statistics: only the trained tasks' own
    # branches learn, so one task can be trained on without moving the others' features.
    freeze_backbone: bool = False

    @property
    def base_lr(self) -> float:
        return self.lr if self.lr is not None else DEFAULT_LR[self.optimizer]

    def to_json(self) -> dict:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, stored: dict) -> TrainConfig:
        """The config that :meth:`to_json` wrote; a key this teelab does not know is refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(stored) - known)
        if unknown:
            raise TeelabError(f"unknown training setting {', '.join(unknown)} (known: "
                              f"{', '.join(sorted(known))})")
        paths = {key: Path(stored[key]) for key in ("data", "out", "weights")
                 if stored.get(key) is not None}
        return cls(**{**stored, **paths})

    def save(self, path: Path) -> Path:
        """Writes the config as JSON (atomically), for every process of the run to read."""
        write_json_atomic(path, self.to_json())
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> TrainConfig:
        stored = read_json(path)
        if not isinstance(stored, dict):
            raise TeelabError(f"{path}: a training config is a JSON object")
        return cls.from_json(stored)


@dataclass
class TrainResult:
    out: Path
    best: Path
    last: Path
    epochs_done: int
    metrics: dict
    seconds: float
    interrupted: bool = False


def parameter_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on conv and linear weights only; never on BN, biases or scalars."""
    decay, no_decay = [], []
    for name, parameter in model.named_parameters():
        if not parameter.requires_grad:
            continue
        (decay if parameter.ndim > 1 and not name.endswith(".bias") else no_decay).append(parameter)
    return [{"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0}]


def make_optimizer(model: nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    groups = parameter_groups(model, config.weight_decay)
    if config.optimizer == "sgd":
        return torch.optim.SGD(groups, lr=config.base_lr, momentum=0.937, nesterov=True)
    if config.optimizer == "adamw":
        return torch.optim.AdamW(groups, lr=config.base_lr, betas=(0.937, 0.999))
    raise TeelabError(f"optimizer must be adamw or sgd, got {config.optimizer!r}")


def mean_mask_map(metrics: dict) -> float:
    """Mean mask mAP50-95 over the segment tasks (box mAP for detect-only models)."""
    tasks = metrics.get("tasks", {}).values()
    values = [task["segm"]["map"] for task in tasks if "segm" in task]
    values = values or [task["bbox"]["map"] for task in tasks if "bbox" in task]
    return sum(values) / len(values) if values else 0.0


def parameter_digest(model: nn.Module) -> str:
    """SHA-256 of every parameter's bytes, in name order: equal digests, equal weights.

    BN running statistics are left out: DDP broadcasts them from rank 0 before each
    forward, so after the last step each rank still holds its own batch's update.
    """
    digest = hashlib.sha256()
    for name, value in sorted(model.named_parameters()):
        digest.update(name.encode())
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def train(config: TrainConfig, on_progress: Progress | None = None,
          epoch_data: EpochData | None = None) -> TrainResult:
    """Trains (or fine-tunes) and returns where the checkpoints went.

    ``on_progress`` gets ``{"epoch", "epochs", "step", "steps", "loss", "eta_s"}`` after each
    step on the main rank; the retrain job uses it to keep its run row current.
    ``epoch_data``, if given, names each epoch's training folder (fresh scenes every epoch),
    trained on beside ``config.data``'s own train split; validation stays on ``config.data``'s
    val split. Every epoch's folder must hold as many images as the first, so that the
    learning-rate schedule holds.
    """
    from model.train.trainer_parts import TrainingSetup

    if config.optimizer not in DEFAULT_LR:
        raise TeelabError(f"optimizer must be adamw or sgd, got {config.optimizer!r}")
    apply_thread_policy(config.threads)
    device = pick_device(config.device)
    rank = init_from_env(device)
    if device.type == "cuda" and rank.distributed:
        device = torch.device("cuda", rank.local_rank)  # one GPU per rank
        torch.cuda.set_device(device)
    if epoch_data is not None and rank.distributed:
        raise TeelabError("fresh scenes every epoch (--fresh) are not supported under torchrun")
    try:
        first = epoch_data(_first_epoch(config)) if epoch_data is not None else None
        setup = TrainingSetup.open(config, device, rank, train_folder=first)
        return _Run(config, setup, on_progress, epoch_data, first).run()
    finally:
        shutdown(rank)


def _first_epoch(config: TrainConfig) -> int:
    """The epoch a run starts at: 0, or the one after the last saved when resuming."""
    if not config.resume:
        return 0
    from model.train.train_state import saved_epoch

    return saved_epoch(Path(config.out) / "last.optim") + 1


class _Run:
    """One call of :func:`train`: the loop's state between epochs."""

    def __init__(self, config: TrainConfig, setup, on_progress: Progress | None,
                 epoch_data: EpochData | None = None, folder: Path | None = None) -> None:
        self.config, self.setup, self.on_progress = config, setup, on_progress
        self.epoch_data, self.folder = epoch_data, folder
        self.rank: Rank = setup.rank
        self.out = Path(config.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.optimizer = make_optimizer(setup.model, config)
        self.ema = ModelEMA(setup.model, tau=max(100.0, len(setup.loader) * 2.0),
                            fixed=setup.fixed_prefixes)
        self.steps_per_epoch = len(setup.loader)
        self.total_steps = self.steps_per_epoch * config.epochs
        self.warmup = min(round(config.warmup_epochs * self.steps_per_epoch), self.total_steps // 2)
        self.use_amp = setup.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)
        self.start_epoch, self.best_score, self.metrics = 0, -1.0, {}
        self.epochs_done, self.digests = 0, []
        self.started, self.lr = time.monotonic(), 0.0
        self.last_saved: float | None = None  # monotonic time of the newest save of last
        self.best_validated = False  # best's metrics come from its own epoch's check
        self.interrupt = StepBoundaryInterrupt()
        if config.resume:
            self._resume()
        self.step = self.start_epoch * self.steps_per_epoch

    def _resume(self) -> None:
        if not (self.out / "last.optim.json").exists():
            raise TeelabError(f"{self.out}: nothing to resume (no last.optim.json)")
        extra = load_optimizer(self.optimizer, self.out / "last.optim", self.setup.core)
        self.start_epoch, self.best_score = extra["epoch"] + 1, extra["best_score"]
        self.epochs_done = self.start_epoch
        self.ema.updates = extra["ema_updates"]
        self.ema.module.load_state_dict(self.setup.load_weights(self.out / "last").state_dict())
        if self.start_epoch >= self.config.epochs:
            raise TeelabError(f"{self.out}: already trained {self.start_epoch} of "
                              f"{self.config.epochs} epochs; raise --epochs to go on")

    def run(self) -> TrainResult:
        self.started, interrupted = time.monotonic(), False
        try:
            with self.interrupt:
                self._run_epochs()
        except KeyboardInterrupt:
            interrupted = True
            if self.rank.is_main:
                self._save_last(self.epochs_done)
                tqdm.write(f"teelab: interrupted; kept {self.out / 'last.safetensors'} "
                           f"({self.epochs_done} epochs done; --resume goes on)", file=sys.stderr)
        return TrainResult(out=self.out, best=self.out / "best", last=self.out / "last",
                           epochs_done=self.epochs_done, metrics=self.metrics,
                           seconds=time.monotonic() - self.started, interrupted=interrupted)

    def _run_epochs(self) -> None:
        for epoch in range(self.start_epoch, self.config.epochs):
            losses, stop = self._train_epoch(epoch)
            self.epochs_done = epoch + 1
            final = stop or epoch + 1 == self.config.epochs
            if final and self.rank.distributed:
                self._check_ranks_agree()
            if self.rank.is_main:
                self._end_epoch(epoch, losses, final)
            self.interrupt.check()
            if stop:
                break
        if self.rank.is_main and self.config.val_images is not None:
            self._final_eval()

    def _train_epoch(self, epoch: int) -> tuple[dict, bool]:
        """One pass over the loader; returns the mean loss parts per task and whether to stop."""
        config, setup = self.config, self.setup
        if self.epoch_data is not None:
            folder = self.epoch_data(epoch)
            if folder != self.folder or epoch > 0:  # the same path holds new scenes each epoch
                setup.use_training_folder(folder)
            self.folder = folder
        setup.set_epoch(epoch)
        setup.model.train()
        if config.freeze_bn:
            keep_norm_statistics(setup.model)
        if config.freeze_backbone:
            setup.core.backbone.eval()
        sums: dict[str, dict[str, float]] = {}
        steps, stop, lr = 0, False, 0.0
        bar = tqdm(setup.loader, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch",
                   disable=not self.rank.is_main, leave=False)
        for batch in bar:
            lr = learning_rate(self.step, self.total_steps, config.base_lr, self.warmup,
                               config.schedule)
            loss_value, parts = self._step(setup.to_device(batch), lr)
            self.step, steps = self.step + 1, steps + 1
            for task, components in parts.items():
                bucket = sums.setdefault(task, {})
                for key, value in components.items():
                    bucket[key] = bucket.get(key, 0.0) + float(value)
            bar.set_postfix(loss=f"{loss_value:.3f}", lr=f"{lr:.2e}")
            self._report(epoch, loss_value)
            self.interrupt.check()
            if config.max_steps and self.step >= config.max_steps:
                stop = True
                break
        self.lr = lr
        return {t: {k: v / max(1, steps) for k, v in c.items()} for t, c in sums.items()}, stop

    def _step(self, batch: dict, lr: float) -> tuple[float, dict]:
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        with torch.autocast(self.setup.device.type, enabled=self.use_amp):
            outputs = self.setup.model(batch["images"], tasks=self.setup.tasks)
        total, parts = self.setup.loss(outputs, batch)
        loss_value = float(total.detach())
        if not math.isfinite(loss_value):
            raise TeelabError(f"the loss became {loss_value} at step {self.step + 1}; "
                              "lower --lr or check the labels")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        self.scaler.unscale_(self.optimizer)
        nn.utils.clip_grad_norm_(self.setup.model.parameters(), self.config.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.ema.update(self.setup.model)
        return loss_value, parts

    def _report(self, epoch: int, loss_value: float) -> None:
        if not (self.on_progress and self.rank.is_main):
            return
        done = self.step - self.start_epoch * self.steps_per_epoch
        eta = (time.monotonic() - self.started) / max(1, done) * (self.total_steps - self.step)
        self.on_progress({"epoch": epoch + 1, "epochs": self.config.epochs, "step": self.step,
                          "steps": self.total_steps, "loss": loss_value, "eta_s": eta})

    def _check_ranks_agree(self) -> None:
        """Every rank's parameters must be the same after the last step (DDP kept them in sync)."""
        digests: list[str | None] = [None] * self.rank.world_size
        dist.all_gather_object(digests, parameter_digest(self.setup.core))
        self.digests = digests
        if len(set(digests)) != 1:
            raise TeelabError(f"DDP ranks disagree on the weights after step {self.step}")

    def _end_epoch(self, epoch: int, losses: dict, final: bool) -> None:
        config = self.config
        row = {"epoch": epoch + 1, "loss": losses, "lr": self.lr,
               "time_s": round(time.monotonic() - self.started, 2)}
        validated = (epoch + 1) % config.val_every == 0 or final
        if validated:
            self.metrics = self.setup.validate(self.ema.module, config.val_images)
            row["val"] = {t: {"segm_map": m.get("segm", {}).get("map", 0.0),
                              "segm_map50": m.get("segm", {}).get("map50", 0.0),
                              "bbox_map": m.get("bbox", {}).get("map", 0.0),
                              "bbox_map50": m.get("bbox", {}).get("map50", 0.0)}
                          for t, m in self.metrics.get("tasks", {}).items()}
        draw_curves(read_metrics(append_metrics(self.out, row)), self.out / "curves.png")
        score = mean_mask_map(self.metrics) if validated else self.best_score
        if score > self.best_score or not (self.out / "best.json").exists():
            self.best_score = max(score, self.best_score)
            self.setup.save(self.ema.module, self.out / "best", self.metrics, epoch + 1,
                              self._run_info())
            self.best_validated = validated
        if final or self.last_saved is None or time.monotonic() - self.last_saved >= LAST_EVERY_S:
            self._save_last(epoch + 1)

    def _save_last(self, epochs_done: int) -> None:
        """The EMA weights as ``last``, then the raw weights and optimiser for ``--resume``."""
        self.setup.save(self.ema.module, self.out / "last", self.metrics, epochs_done,
                          self._run_info())
        save_optimizer(self.optimizer, self.out / "last.optim",
                       {"epoch": epochs_done - 1, "best_score": self.best_score,
                        "ema_updates": self.ema.updates, "step": self.step,
                        "config": self.config.to_json()}, model=self.setup.core)
        self.last_saved = time.monotonic()

    def _run_info(self) -> dict:
        return {"steps": self.step, "world_size": self.rank.world_size,
                "rank_digests": self.digests,
                "seconds": round(time.monotonic() - self.started, 1)}

    def _final_eval(self) -> None:
        """Scores ``best`` on the whole val split (the per-epoch check saw a part of it), unless
        that check already saw every val image: a second pass and write would only repeat it."""
        meta = json.loads((self.out / "best.json").read_text())
        if self.best_validated and self.setup.checks_whole_split(self.config.val_images):
            self.metrics = meta.get("metrics", self.metrics)
            return
        best = self.setup.load_weights(self.out / "best")
        self.metrics = self.setup.validate(best, None)
        self.setup.save(best, self.out / "best", self.metrics, meta.get("epoch", 0),
                          {**meta.get("run", {}), "val_scope": "all val images"})
