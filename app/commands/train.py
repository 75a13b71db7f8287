"""``teelab train``: train or fine-tune the multi-task model."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING

from app.argtypes import (
    comma_list,
    image_size,
    non_negative_int,
    positive_float,
    positive_int,
    task_heads,
    task_weights,
)
from app.console import data_warnings_on_stderr
from app.retrain_args import add_workspace_arguments
from common.errors import TeelabError

if TYPE_CHECKING:
    from labeller.retrain.settings import RetrainSettings


def add_arguments(p: argparse.ArgumentParser) -> None:
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", type=Path, metavar="DIR", help="dataset folder")
    source.add_argument("--workspace", type=Path, metavar="W",
                        help="train on the workspace's reviewed labels")
    p.add_argument("--db", default=os.environ.get("TEELAB_DB"),
                   help="SQLAlchemy URL of the store (default: the workspace's SQLite file)")
    p.add_argument("--from-active", action="store_true",
                   help="fine-tune the workspace's active model on its reviewed labels")
    p.add_argument("--tasks", type=comma_list, help="tasks to train (default: all in the data)")
    p.add_argument("--head", choices=("hyctas", "yolov8"), default="hyctas")
    p.add_argument("--task-heads", type=task_heads, default={}, metavar="TASK=HEAD,...",
                   help="per-task head variants, e.g. layer=yolov8,parts=yolov8; with "
                        "--weights the task keeps its neck and whatever head weights fit")
    p.add_argument("--task-weights", type=task_weights, default={}, metavar="TASK=WEIGHT,...",
                   help="per-task loss multipliers (default 1 each), e.g. parts=0.3: how much "
                   "a task pulls on the shared backbone")
    p.add_argument("--shared-geometry", type=comma_list, action="append", default=[],
                   metavar="TASK,TASK", help="these segment tasks (e.g. state,layer) share one "
                   "instance branch (neck, boxes, masks) and keep their own class outputs; "
                   "with --weights the branch starts from the first task's; may be repeated")
    p.add_argument("--scale", choices=("n", "s", "m", "l", "x"), default="n")
    p.add_argument("--imgsz", type=image_size, default=None,
                   help="input size (default 640; with --from-active, the active model's)")
    p.add_argument("--epochs", type=positive_int, default=100)
    p.add_argument("--batch", type=positive_int, default=16)
    p.add_argument("--lr", type=positive_float, default=None,
                   help="initial learning rate (default: 1e-3 for adamw, 0.01 for sgd)")
    p.add_argument("--optimizer", choices=("adamw", "sgd"), default=None,
                   help="default: adamw; with --workspace --from-active, the workspace's "
                        "retrain setting (sgd unless set)")
    p.add_argument("--schedule", choices=("cosine", "step"), default="cosine")
    p.add_argument("--augment", choices=("default", "light", "off"), default="default",
                   help="augmentation strength (light: small shifts and colour changes only)")
    p.add_argument("--no-parts-crops", dest="parts_crops", action="store_false",
                   help="train parts on full images only, without the per-garment crops")
    p.add_argument("--freeze-bn", action=argparse.BooleanOptionalAction, default=None,
                   help="keep BatchNorm's statistics and weights from the start weights "
                        "(default: on for --workspace --from-active, from the workspace's "
                        "retrain settings; off otherwise)")
    p.add_argument("--freeze-backbone", action="store_true",
                   help="keep the --weights backbone as it is and train only the --tasks' "
                        "own necks and heads (the other tasks stay bit for bit)")
    p.add_argument("--fresh", type=Path, metavar="RECIPE",
                   help="train on a fresh synthetic mix every epoch (a JSON recipe, see "
                        "docs/readme-train.md); --data then gives only the fixed val split")
    p.add_argument("--val-every", type=positive_int, default=1, metavar="N",
                   help="validate every N epochs (and after the last)")
    p.add_argument("--val-images", type=non_negative_int, default=64, metavar="N",
                   help="per-epoch validation on the first N val images (0: all); "
                        "best is re-scored on all of them at the end")
    p.add_argument("--workers", type=non_negative_int, default=2)
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch and OpenCV threads (default: the cores other processes leave free)")
    p.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                   help="stop after N optimiser steps (smoke tests)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--weights", type=Path, metavar="CKPT", help="fine-tune from this checkpoint")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda if present)")
    p.add_argument("--out", type=Path, metavar="RUN", help="run folder")
    p.add_argument("--json", action="store_true")
    add_workspace_arguments(p)


def config_from_args(args: argparse.Namespace, data: Path, out: Path):
    """The one place ``teelab train``'s arguments become a TrainConfig: every argument
    named like a field sets it (so a new field needs only its argument)."""
    from model.train.loop import TrainConfig

    given = {f.name: getattr(args, f.name) for f in fields(TrainConfig) if hasattr(args, f.name)}
    return TrainConfig(**{**given, "data": data, "out": out, "imgsz": args.imgsz or 640,
                          "val_images": args.val_images or None,
                          "freeze_bn": bool(args.freeze_bn),
                          "optimizer": args.optimizer or "adamw",
                          "fresh": str(args.fresh) if args.fresh else None})


# What a fine-tune of the active model takes from the workspace's retrain settings where
# the command line is silent (labeller/retrain/settings.py says why each default).
FINE_TUNE_SETTINGS = ("optimizer", "lr", "freeze_bn")


def retrain_request(args: argparse.Namespace, settings: RetrainSettings):
    """``teelab train --workspace``'s arguments as the run's request (the job gives the
    config its own data and run folders). A fine-tune of the active model takes the
    optimiser, learning rate and frozen BatchNorm that the command line leaves open from
    the workspace's retrain settings (``retrain.json``), as a run the UI starts does."""
    from labeller.retrain.job import RetrainRequest

    if args.from_active:
        args = argparse.Namespace(**{**vars(args), **{
            key: getattr(settings, key) for key in FINE_TUNE_SETTINGS if getattr(args, key) is None}})
    return RetrainRequest(train=config_from_args(args, args.workspace, args.workspace),
                          imgsz=args.imgsz, nproc=args.nproc, from_active=args.from_active,
                          promote_threshold=args.promote_threshold,
                          preannotate=not args.no_preannotate)


def _raise_interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def train_workspace(args: argparse.Namespace) -> int:
    """The ``--workspace`` branch: one retrain run (``labeller.retrain.job``)."""
    from labeller.opening import open_workspace
    from labeller.retrain.job import RunInterrupted, run_retrain
    from labeller.retrain.settings import load_settings

    with open_workspace(args.workspace, args.db) as ws:
        request = retrain_request(args, load_settings(ws))
        # Cancelling (SIGTERM) is Ctrl-C: the loop keeps its last checkpoint, the row says why.
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            result = run_retrain(ws, request, run_id=args.run_id)
        except RunInterrupted as stopped:
            sys.stderr.write(f"teelab: run {stopped.run_id} interrupted\n")
            return 130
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


def default_run_folder(root: Path) -> Path:
    """``runs/train``, ``runs/train2``, ... : never reuse a run folder by accident."""
    index = 1
    while True:
        folder = root / ("train" if index == 1 else f"train{index}")
        if not folder.exists():
            return folder
        index += 1


def is_main_process() -> bool:
    """False on the other ranks of a ``torchrun`` job, which print nothing."""
    return os.environ.get("RANK", "0") == "0"


def run(args: argparse.Namespace) -> int:
    if args.workspace is not None and args.fresh is not None:
        raise TeelabError("--fresh trains on synthetic scenes; it does not go with --workspace")
    if args.workspace is not None:
        return train_workspace(args)
    if args.from_active:
        raise TeelabError("--from-active needs --workspace W (the workspace's active model)")
    if args.weights is not None and not Path(args.weights).with_suffix(".json").exists() \
            and not Path(str(args.weights) + ".json").exists():
        raise TeelabError(f"{args.weights}: no such checkpoint (NAME.safetensors + NAME.json)")
    if args.resume and args.out is None:
        raise TeelabError("--resume needs --out RUN, the run to continue")
    from model.train.loop import train

    out = args.out or default_run_folder(Path("runs"))
    epoch_data = None
    if args.fresh is not None:
        from labeller.synthetic.recipe import FreshScenes, load_recipe

        recipe = load_recipe(args.fresh, imgsz=args.imgsz)
        epoch_data = FreshScenes(recipe, Path(out) / "fresh", seed=args.seed).folder_for
    with data_warnings_on_stderr():
        result = train(config_from_args(args, args.data, out), epoch_data=epoch_data)
    summary = {"out": str(result.out), "best": str(result.best), "last": str(result.last),
               "epochs": result.epochs_done, "seconds": round(result.seconds, 1),
               "interrupted": result.interrupted, "metrics": result.metrics}
    if not is_main_process():
        return 130 if result.interrupted else 0
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"trained {result.epochs_done} epochs in {result.seconds:.0f} s -> {result.best}")
        for task, scores in result.metrics.get("tasks", {}).items():
            segm, bbox = scores.get("segm", {}), scores.get("bbox", {})
            print(f"  {task:10s} mask mAP50 {segm.get('map50', 0):.3f}  mAP50-95 "
                  f"{segm.get('map', 0):.3f}   box mAP50 {bbox.get('map50', 0):.3f}")
    return 130 if result.interrupted else 0
