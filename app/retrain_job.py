"""``teelab train --workspace W [--from-active]``: one retrain run, start to finish.

1. Take the run's row (the launcher's queued row with ``--run-id``, or a new one), so
   only one run goes at a time.
2. Build the training set from the reviewed labels (``runs/run-N/data``), freezing splits.
3. Register the new model version as ``training`` and fine-tune the active version (or
   ``--weights``) on the set, in this process or under ``torchrun`` (``--nproc N``),
   writing epoch, step, loss and ETA to the run row as it goes.
4. Publish the best checkpoint to ``models/NAME`` (temporary name, then rename), score it
   and the active version on the same frozen validation split, and record it as a
   ``candidate`` with its metrics and the gate's decision.
5. Promote it where the gate allows, then pre-annotate the unreviewed images with it.

Any failure marks the run failed with the reason and rejects the half-made version; the
active version and its checkpoint are only ever read.
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from labeller import training_runs as runs
from labeller.promotion import GateDecision, decide
from labeller.training_set import TrainingSet, build_training_set
from labeller.versions import (
    VersionRecord,
    active_model_version,
    get_model_version,
    list_model_versions,
    promote,
    register_model_version,
    update_model_version,
)
from labeller.workspace import Workspace
from model.checkpoint import checkpoint_paths, read_meta

PROGRESS_EVERY_S = 1.0
PREANNOTATE_CHUNK = 16


# -- checkpoints -------------------------------------------------------------------------
def publish_checkpoint(src: Path, dst: Path, meta: dict) -> Path:
    """Copies checkpoint ``src`` to ``dst`` (both NAME without suffix): the weights go to a
    temporary name, are synced and renamed, then the JSON (with ``meta`` merged in) the
    same way. A reader sees the old pair, no pair, or the whole new one."""
    src_weights, src_json = checkpoint_paths(src)
    dst_weights, dst_json = checkpoint_paths(dst)
    dst_weights.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst_weights.with_name(f".{dst_weights.name}.tmp")
    shutil.copyfile(src_weights, tmp)
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, dst_weights)
    write_json_atomic(dst_json, {**read_json(src_json), **meta})
    return dst


def next_version_name(ws: Workspace) -> str:
    """``vN``, one past the highest ``vN`` (or the count) of the workspace's versions."""
    versions = list_model_versions(ws)
    names = {v.name for v in versions}
    numbers = [int(n[1:]) for n in names if n[:1] == "v" and n[1:].isdigit()]
    index = max(numbers) + 1 if numbers else len(versions) + 1
    while f"v{index}" in names:
        index += 1
    return f"v{index}"


# -- progress ----------------------------------------------------------------------------
class ProgressWriter:
    """Writes the training loop's progress to the run row, at most once a second (and at
    every new epoch, with that epoch's losses and val mAP from ``metrics.jsonl``)."""

    def __init__(self, ws: Workspace, run_id: int, metrics_file: Path) -> None:
        self.ws, self.run_id, self.metrics_file = ws, run_id, metrics_file
        self.last_write, self.last_epoch = 0.0, 0

    def __call__(self, progress: dict) -> None:
        now = time.monotonic()
        new_epoch = progress.get("epoch", 0) != self.last_epoch
        if not new_epoch and now - self.last_write < PROGRESS_EVERY_S \
                and progress.get("step") != progress.get("steps"):
            return
        update = {"phase": "training", **progress,
                  "eta_s": round(float(progress.get("eta_s", 0.0)), 1)}
        if "loss" in progress:
            update["loss"] = round(float(progress["loss"]), 5)
        if new_epoch:
            update.update(self.epoch_summary())
        if runs.update_run(self.ws, self.run_id, update, best_effort=True):
            self.last_write, self.last_epoch = now, progress.get("epoch", 0)

    def epoch_summary(self) -> dict:
        """The last finished epoch's losses and val mAP per task (from ``metrics.jsonl``)."""
        if not self.metrics_file.is_file():
            return {}
        lines = self.metrics_file.read_text(encoding="utf-8").splitlines()
        if not lines:
            return {}
        try:
            row = json.loads(lines[-1])
        except json.JSONDecodeError:  # a line being written
            return {}
        return {"epochs_done": row.get("epoch"), "losses": row.get("loss", {}),
                "val": row.get("val", {}), "epoch_time_s": row.get("time_s")}


# -- the run -----------------------------------------------------------------------------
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


def _raise_interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def train_workspace(args: argparse.Namespace) -> int:
    """The ``--workspace`` branch of ``teelab train``."""
    with Workspace.open(args.workspace, args.db) as ws:
        if args.from_active and not args.run_id and active_model_version(ws) is None:
            raise TeelabError("--from-active: this workspace has no active model version yet "
                              "(promote one with teelab models promote, or train with --weights)")
        # Cancelling (SIGTERM) is Ctrl-C: the loop keeps its last checkpoint, the row says why.
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        if args.run_id:
            run = runs.start_run(ws, args.run_id)
        else:
            run = runs.claim_run(ws, requested_by=getpass.getuser(), process=runs.this_process())
        try:
            result = RetrainJob(ws, run.id, args).run()
        except KeyboardInterrupt:
            runs.finish_run(ws, run.id, error="cancelled: the run was interrupted")
            sys.stderr.write(f"teelab: run {run.id} interrupted\n")
            return 130
        except TeelabError as exc:
            runs.finish_run(ws, run.id, error=str(exc))
            raise
        except Exception as exc:
            runs.finish_run(ws, run.id, error=f"{type(exc).__name__}: {exc}")
            raise
        finally:
            signal.signal(signal.SIGTERM, previous)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(f"run {result.run_id}: {result.version} trained on "
              f"{result.training_set.splits.get('train', 0)} images; {result.decision.reason}")
        for comparison in result.decision.tasks:
            print(f"  {comparison.task:10s} {comparison.metric} mAP50-95 "
                  f"{comparison.active:.4f} -> {comparison.candidate:.4f}")
    return 0


class RetrainJob:
    def __init__(self, ws: Workspace, run_id: int, args: argparse.Namespace) -> None:
        self.ws, self.run_id, self.args = ws, run_id, args
        self.folder = ws.runs_dir / f"run-{run_id}"

    def phase(self, name: str, **extra) -> None:
        runs.update_run(self.ws, self.run_id, {"phase": name, **extra}, best_effort=True)

    def run(self) -> JobResult:
        args, ws = self.args, self.ws
        base = self.base_version()
        base_meta = read_meta(base.checkpoint_path(ws)) if base else None
        weights = base.checkpoint_path(ws) if base else args.weights
        tasks = args.tasks or self.default_tasks(base_meta)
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
        imgsz = args.imgsz or (base_meta or {}).get("imgsz") or 640
        config = self.config(train_set, weights, tasks, imgsz)
        best = self.train(config)
        checkpoint = publish_checkpoint(best, ws.models_dir / name,
                                        {"parent": base.name if base else None, "version": name})
        self.phase("evaluating")
        candidate_metrics = evaluate_checkpoint(checkpoint, train_set.folder, tasks, imgsz,
                                                config.device)
        active_metrics = (evaluate_checkpoint(weights, train_set.folder,
                                              [t for t in tasks if t in _meta_tasks(base_meta)],
                                              imgsz, config.device) if base else {})
        decision = self.gate(base, candidate_metrics, active_metrics, tasks)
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
            if not args.no_preannotate:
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
        if not self.args.from_active:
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

    def config(self, train_set: TrainingSet, weights, tasks: list[str], imgsz: int):
        from app.commands.train import config_from_args
        from model.train.distributed import pick_device

        config = config_from_args(self.args, train_set.folder, self.folder / "train")
        config.tasks, config.imgsz = tasks, int(imgsz)
        config.weights = Path(weights) if weights else None
        config.device = str(pick_device(self.args.device))
        return config

    def train(self, config) -> Path:
        """Runs the training loop; returns the best checkpoint (NAME without suffix)."""
        self.phase("training", epoch=0, epochs=config.epochs, step=0)
        if self.args.nproc > 1:
            return self.train_distributed(config)
        from model.train.loop import train

        writer = ProgressWriter(self.ws, self.run_id, Path(config.out) / "metrics.jsonl")
        result = train(config, on_progress=writer)
        if result.interrupted:
            raise KeyboardInterrupt
        runs.update_run(self.ws, self.run_id, writer.epoch_summary(), best_effort=True)
        return Path(result.best)

    def train_distributed(self, config) -> Path:
        """``teelab train --data`` under torchrun; progress per epoch from ``metrics.jsonl``."""
        command = [sys.executable, "-m", "torch.distributed.run", "--standalone",
                   f"--nproc-per-node={self.args.nproc}", "-m", "app.cli", "train",
                   "--data", str(config.data), "--out", str(config.out),
                   "--tasks", ",".join(config.tasks), "--imgsz", str(config.imgsz),
                   "--epochs", str(config.epochs), "--batch", str(config.batch),
                   "--lr", repr(config.lr), "--optimizer", config.optimizer,
                   "--schedule", config.schedule, "--workers", str(config.workers),
                   "--seed", str(config.seed), "--device", config.device]
        if config.weights:
            command += ["--weights", str(config.weights)]
        log = open(self.folder / "torchrun.log", "ab")  # noqa: SIM115 (the child holds it)
        child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                 preexec_fn=_die_with_parent)
        metrics = Path(config.out) / "metrics.jsonl"
        writer, started = ProgressWriter(self.ws, self.run_id, metrics), time.monotonic()
        try:
            while child.poll() is None:
                time.sleep(2.0)
                done = len(metrics.read_text().splitlines()) if metrics.is_file() else 0
                elapsed = time.monotonic() - started
                eta = elapsed / done * (config.epochs - done) if done else 0.0
                # Steps count epochs here: the ranks report nothing finer to this process.
                writer({"epoch": done, "epochs": config.epochs, "step": done,
                        "steps": config.epochs, "eta_s": eta})
        except BaseException:
            child.terminate()
            child.wait(timeout=60)
            raise
        finally:
            log.close()
        if child.returncode:
            raise TeelabError(f"training under torchrun failed (exit {child.returncode}); "
                              f"see {self.folder / 'torchrun.log'}")
        runs.update_run(self.ws, self.run_id, writer.epoch_summary(), best_effort=True)
        return Path(config.out) / "best"

    def gate(self, base: VersionRecord | None, candidate: dict, active: dict,
             tasks: list[str]) -> GateDecision:
        threshold = self.args.promote_threshold
        if threshold is None:
            from app.retrain import load_settings

            threshold = load_settings(self.ws).threshold
        if base is None:
            if active_model_version(self.ws) is None:
                return GateDecision(True, "promoted: the workspace had no active version",
                                    threshold)
            return GateDecision(False, "kept as candidate: trained without --from-active, "
                                "so it was not compared with the active version", threshold)
        decision = decide(candidate, active, tasks, threshold)
        now_active = active_model_version(self.ws)
        if decision.promote and (now_active is None or now_active.name != base.name):
            moved = now_active.name if now_active else "none"
            return GateDecision(False, f"kept as candidate: the active version changed from "
                                f"{base.name} to {moved} while this run trained", threshold,
                                decision.tasks)
        return decision

    def preannotate(self, name: str, device: str) -> int:
        """Pre-annotates the unreviewed images with ``name``, in chunks so the progress
        shows; images someone holds are skipped (their proposals wait for the next run)."""
        from labeller.diversity import rank_queue
        from labeller.preannotate import images_to_preannotate, preannotate
        from model.predictor import Predictor

        version = get_model_version(self.ws, name)
        predictor = Predictor(str(version.checkpoint_path(self.ws)), device=device)
        todo = images_to_preannotate(self.ws)
        stored = 0
        for start in range(0, len(todo), PREANNOTATE_CHUNK):
            self.phase("pre-annotating", preannotated=start, to_preannotate=len(todo))
            report = preannotate(self.ws, name, images=todo[start:start + PREANNOTATE_CHUNK],
                                 predictor=predictor, rank=False)
            stored += report.stored
        if stored:
            rank_queue(self.ws)  # once, after every chunk
        return stored


def _meta_tasks(meta: dict | None) -> list[str]:
    return [t["name"] for t in (meta or {}).get("tasks", [])]


def evaluate_checkpoint(checkpoint: Path, data: Path, tasks: list[str], imgsz: int,
                        device: str) -> dict:
    """Mask and box mAP of a checkpoint on the val split of ``data`` (eval's JSON shape)."""
    if not tasks:
        return {}
    from model.eval.evaluate import evaluate_model
    from model.predictor import Predictor

    predictor = Predictor(str(checkpoint), device=device, imgsz=imgsz, conf=0.001, iou=0.7)
    return evaluate_model(predictor.predict, list(predictor.specs.values()), data, split="val",
                          tasks=tasks)


def _die_with_parent() -> None:
    """In the torchrun child: get SIGTERM when the run's process dies (Linux), so a killed
    run never leaves workers training."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
