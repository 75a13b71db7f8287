"""One retrain run, start to finish: what ``teelab train --workspace W [--from-active]`` runs.

1. Take the run's row (the launcher's queued row, or a new one), so only one run goes at
   a time.
2. Build the training set from the reviewed labels (``runs/run-N/data``), freezing splits.
3. Register the new model version as ``training``, resolve the run's
   :class:`~model.train.loop.TrainConfig` (the request's settings with the run's folders, tasks,
   input size, start weights and device) and save it once, as ``runs/run-N/config.json``.
   Fine-tune on it in this process, or under ``torchrun`` (``nproc > 1``) where every rank
   reads that file. Epoch, step, loss and ETA go to the run row as it trains.
4. Publish the best checkpoint to ``models/NAME`` (temporary name, then rename), score it
   and the active version on the same frozen validation split, and record it as a
   ``candidate`` with its metrics and the gate's decision.
5. Promote it where the gate allows, then pre-annotate the unreviewed images with it.

Any failure marks the run failed with the reason and rejects the half-made version; the
active version and its checkpoint are only ever read.
"""

from __future__ import annotations

import getpass
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from common.errors import TeelabError
from labeller import training_runs as runs
from labeller.preannotate import preannotate
from labeller.promotion import GateDecision
from labeller.retrain.gate import gate
from labeller.retrain.progress import ProgressWriter
from labeller.retrain.publish import evaluate_checkpoint, next_version_name
from labeller.retrain.settings import load_settings
from labeller.training_set import TrainingSet, build_training_set
from labeller.versions import (
    VersionRecord,
    active_model_version,
    promote,
    register_model_version,
    update_model_version,
)
from labeller.workspace import Workspace
from model.checkpoint import copy_checkpoint
from model.train.metrics_log import metrics_path

if TYPE_CHECKING:
    from model.train.loop import TrainConfig

CONFIG_FILE = "config.json"  # the run's TrainConfig, beside its data/ and train/ folders
DEFAULT_IMGSZ = 640


@dataclass(frozen=True)
class RetrainRequest:
    """What a run was asked to do. ``train`` holds the training settings; the job replaces
    its ``data`` and ``out`` by the run's own folders, and sets ``tasks``, ``imgsz``,
    ``weights`` and ``device`` from the start model where the request leaves them open."""

    train: TrainConfig
    imgsz: int | None = None                 # None: the start model's (640 without one)
    nproc: int = 1                           # > 1: train under torchrun
    from_active: bool = False                # fine-tune the active version, not train.weights
    promote_threshold: float | None = None   # None: the workspace's retrain setting
    preannotate: bool = True                 # pre-annotate the queue after a promotion


@dataclass
class JobResult:
    run_id: int
    version: str
    promoted: bool
    decision: GateDecision
    training_set: TrainingSet
    candidate_metrics: dict
    active_metrics: dict
    preannotated: int = 0

    def to_json(self) -> dict:
        return {"run": self.run_id, "version": self.version, "promoted": self.promoted,
                "reason": self.decision.reason, "gate": self.decision.to_json(),
                "training_set": self.training_set.to_json(),
                "metrics": self.candidate_metrics, "active_metrics": self.active_metrics,
                "preannotated": self.preannotated}


class RunInterrupted(KeyboardInterrupt):
    """The run was stopped (Ctrl-C, or SIGTERM where the caller maps it to Ctrl-C); its row
    says so already."""

    def __init__(self, run_id: int) -> None:
        super().__init__(run_id)
        self.run_id = run_id


def run_retrain(ws: Workspace, request: RetrainRequest, run_id: int | None = None) -> JobResult:
    """Runs one retrain: the launcher's queued run ``run_id``, or a new one. A failure marks
    the run failed with the reason before it propagates."""
    if request.from_active and not run_id and active_model_version(ws) is None:
        raise TeelabError("--from-active: this workspace has no active model version yet "
                          "(promote one with teelab models promote, or train with --weights)")
    if run_id:
        run = runs.start_run(ws, run_id)
    else:
        run = runs.claim_run(ws, requested_by=getpass.getuser(), process=runs.this_process())
    try:
        return RetrainJob(ws, run.id, request).run()
    except KeyboardInterrupt:
        runs.finish_run(ws, run.id, error=CANCELLED)
        raise RunInterrupted(run.id) from None
    except TeelabError as exc:
        runs.finish_run(ws, run.id, error=str(exc))
        raise
    except Exception as exc:
        if interrupted(exc):
            runs.finish_run(ws, run.id, error=CANCELLED)
            raise RunInterrupted(run.id) from None
        runs.finish_run(ws, run.id, error=f"{type(exc).__name__}: {exc}")
        raise


CANCELLED = "cancelled: the run was interrupted"


def interrupted(exc: BaseException) -> bool:
    """Whether a Ctrl-C (or SIGTERM mapped to it) lies under ``exc``. Python 3.11 wraps an
    exception raised while a class body is set up (``__set_name__``) in a RuntimeError, so
    a cancel that lands during a lazy import arrives as one (CI, 2026-12-23)."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


class RetrainJob:
    def __init__(self, ws: Workspace, run_id: int, request: RetrainRequest) -> None:
        self.ws, self.run_id, self.request = ws, run_id, request
        self.folder = runs.run_folder(ws, run_id)
        self.config_file = (self.folder / CONFIG_FILE).resolve()

    def phase(self, name: str, **extra) -> None:
        runs.update_run(self.ws, self.run_id, {"phase": name, **extra}, best_effort=True)

    def run(self) -> JobResult:
        ws, request = self.ws, self.request
        base = self.base_version()
        base_meta = _read_meta(base.checkpoint_path(ws)) if base else None
        tasks = request.train.tasks or self.default_tasks(base_meta)
        self.phase("building the training set")
        self.folder.mkdir(parents=True, exist_ok=True)
        train_set = build_training_set(ws, tasks, out=self.folder / "data")
        if not train_set.splits.get("train"):
            raise TeelabError("none of the reviewed images is in the train split yet: "
                              "review more images")
        name = next_version_name(ws)
        register_model_version(ws, name, parent=base.name if base else None, status="training",
                               meta={"run_id": self.run_id,
                                     "run_dir": ws.to_stored(self.folder / "train"),
                                     "training_set": train_set.to_json()})
        runs.update_run(ws, self.run_id, run_dir=ws.to_stored(self.folder), result_version=name,
                        base_version=base.name if base else None,
                        progress={"version": name, "training_set": train_set.to_json()})
        config = self.config(train_set, base, base_meta, tasks)
        best = self.train(config)
        checkpoint = ws.models_dir / name
        copy_checkpoint(best, checkpoint, {"parent": base.name if base else None, "version": name})
        self.phase("evaluating")
        candidate_metrics = evaluate_checkpoint(checkpoint, train_set.folder, tasks,
                                                config.imgsz, config.device)
        active_metrics = (evaluate_checkpoint(config.weights, train_set.folder,
                                              [t for t in tasks if t in _meta_tasks(base_meta)],
                                              config.imgsz, config.device) if base else {})
        threshold = request.promote_threshold
        if threshold is None:
            threshold = load_settings(ws).threshold
        decision = gate(ws, base.name if base else None, candidate_metrics, active_metrics,
                        tasks, threshold)
        update_model_version(ws, name, status="candidate", checkpoint=checkpoint,
                             metrics=candidate_metrics,
                             meta={"gate": decision.to_json(), "reason": decision.reason,
                                   "active_metrics": active_metrics})
        result = JobResult(self.run_id, name, False, decision, train_set, candidate_metrics,
                           active_metrics)
        ending: dict = {}
        if decision.promote:
            promote(ws, name)
            result.promoted = True
            if request.preannotate:
                try:
                    result.preannotated = self.preannotate(name, config.device)
                except TeelabError as exc:  # the promotion stands; the queue waits
                    ending["preannotate_error"] = str(exc)
        runs.finish_run(ws, self.run_id, progress={"promoted": result.promoted,
                                                   "reason": decision.reason, "version": name,
                                                   "preannotated": result.preannotated,
                                                   **ending})
        return result

    def base_version(self) -> VersionRecord | None:
        if not self.request.from_active:
            return None
        active = active_model_version(self.ws)
        if active is None:
            raise TeelabError("--from-active: this workspace has no active model version yet "
                              "(register one, or train with --weights)")
        path = active.checkpoint_path(self.ws)
        if path is None:
            raise TeelabError(f"--from-active: the active version {active.name} has no checkpoint")
        return active

    def default_tasks(self, base_meta: dict | None) -> list[str]:
        names = self.ws.schema.names
        if base_meta is None:
            return list(names)
        return [t for t in _meta_tasks(base_meta) if t in names] or list(names)

    def config(self, train_set: TrainingSet, base: VersionRecord | None,
               base_meta: dict | None, tasks: list[str]) -> TrainConfig:
        """The run's TrainConfig, resolved once and saved beside the run."""
        from model.train.distributed import pick_device

        template = self.request.train
        weights = base.checkpoint_path(self.ws) if base else template.weights
        imgsz = self.request.imgsz or (base_meta or {}).get("imgsz") or DEFAULT_IMGSZ
        # Absolute paths: the file means the same to every process, whatever its directory.
        config = replace(template, data=train_set.folder.resolve(),
                         out=(self.folder / "train").resolve(), tasks=list(tasks),
                         imgsz=int(imgsz), weights=Path(weights).resolve() if weights else None,
                         device=str(pick_device(template.device)))
        config.save(self.config_file)
        return config

    def train(self, config: TrainConfig) -> Path:
        """Runs the training loop; returns the best checkpoint (NAME without suffix)."""
        self.phase("training", epoch=0, epochs=config.epochs, step=0)
        writer = ProgressWriter(self.ws, self.run_id, metrics_path(config.out))
        if self.request.nproc > 1:
            from labeller.retrain.distributed import train_distributed

            best = train_distributed(config, self.config_file, self.request.nproc,
                                     self.folder / "torchrun.log", writer)
        else:
            from model.train.loop import train

            result = train(config, on_progress=writer)
            if result.interrupted:
                raise KeyboardInterrupt
            best = Path(result.best)
        runs.update_run(self.ws, self.run_id, writer.epoch_summary(), best_effort=True)
        return best

    def preannotate(self, name: str, device: str) -> int:
        """Pre-annotates the unreviewed images with ``name``, the progress on the run row;
        images someone holds are skipped (their proposals wait for the next run)."""
        def progress(done: int, total: int) -> None:
            self.phase("pre-annotating", preannotated=done, to_preannotate=total)
        return preannotate(self.ws, name, device=device, on_progress=progress).stored


def _read_meta(checkpoint: Path) -> dict:
    from model.checkpoint import read_meta

    return read_meta(checkpoint)


def _meta_tasks(meta: dict | None) -> list[str]:
    return [t["name"] for t in (meta or {}).get("tasks", [])]
