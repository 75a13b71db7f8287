"""``teelab experiment paper|geometry``: the seed paper's comparisons, or shared garment
geometry against the paper's separate branches, on any dataset."""

import argparse
import json
from pathlib import Path

from app.argtypes import comma_list, image_size, non_negative_int, positive_float, positive_int
from app.console import data_warnings_on_stderr
from common.errors import TeelabError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=("paper", "geometry"),
                   help="paper: the seed paper's tables; geometry: separate branches against "
                        "one shared-geometry branch for --group")
    p.add_argument("--data", type=Path, required=True, metavar="DIR")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--epochs", type=positive_int, default=30)
    p.add_argument("--imgsz", type=image_size, default=320)
    p.add_argument("--batch", type=positive_int, default=8)
    p.add_argument("--scale", choices=("n", "s", "m", "l", "x"), default="n")
    p.add_argument("--tasks", type=comma_list, help="tasks to compare (default: all in the data)")
    p.add_argument("--auxiliary", default="layer", help="paper: the task added in Table V (b)")
    p.add_argument("--group", type=comma_list, default=["state", "layer"], metavar="TASK,TASK",
                   help="geometry: the segment tasks the shared arm puts on one branch")
    p.add_argument("--weights", type=Path, metavar="CKPT",
                   help="geometry: both arms fine-tune from this checkpoint (separate branches)")
    p.add_argument("--score", type=Path, action="append", default=[], metavar="DIR",
                   help="geometry: also score every image of this dataset folder (one never "
                        "trained on, e.g. the pile benchmark); may be repeated")
    p.add_argument("--lr", type=positive_float, default=None, help="geometry: learning rate")
    p.add_argument("--val-images", type=non_negative_int, default=32, metavar="N",
                   help="geometry: per-epoch validation on N val images (0: all)")
    p.add_argument("--parallel", action="store_true",
                   help="geometry: train both arms at the same time, in two processes")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--augment", choices=("default", "light", "off"), default="default")
    p.add_argument("--workers", type=non_negative_int, default=2)
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch and OpenCV threads (default: the cores other processes leave free)")
    p.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                   help="cap each training run at N optimiser steps (smoke tests)")
    p.add_argument("--device", default=None)
    p.add_argument("--force", action="store_true", help="write into a non-empty OUT")
    p.add_argument("--json", action="store_true", help="print results.json")


def _paper(args: argparse.Namespace) -> dict:
    from model.train.experiment import ExperimentConfig, run_paper

    return run_paper(ExperimentConfig(
        data=args.data, out=args.out, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
        scale=args.scale, tasks=args.tasks, auxiliary=args.auxiliary, augment=args.augment,
        workers=args.workers, threads=args.threads, device=args.device, seed=args.seed,
        max_steps=args.max_steps))


def _geometry(args: argparse.Namespace) -> dict:
    from model.train.experiment_geometry import GeometryConfig, run_geometry

    if args.weights is not None and not Path(str(args.weights) + ".json").is_file() \
            and not Path(args.weights).with_suffix(".json").is_file():
        raise TeelabError(f"{args.weights}: no such checkpoint (NAME.safetensors + NAME.json)")
    return run_geometry(GeometryConfig(
        data=args.data, out=args.out, group=args.group, weights=args.weights, score=args.score,
        tasks=args.tasks, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch, lr=args.lr,
        scale=args.scale, augment=args.augment, workers=args.workers, threads=args.threads,
        device=args.device, seed=args.seed, val_images=args.val_images or None,
        max_steps=args.max_steps, parallel=args.parallel))


def run(args: argparse.Namespace) -> int:
    if args.out.is_dir() and any(args.out.iterdir()) and not args.force:
        raise TeelabError(f"{args.out}: folder is not empty (use --force to write into it)")
    with data_warnings_on_stderr():
        results = _paper(args) if args.name == "paper" else _geometry(args)
    if args.json:
        print(json.dumps(results))
    else:
        print(f"wrote {args.out / 'report.md'} ({results['seconds']:.0f} s)")
    return 0
