"""``teelab experiment paper``: the seed paper's comparisons on any dataset."""

import argparse
import json
from pathlib import Path

from app.argtypes import comma_list, image_size, non_negative_int, positive_int
from app.console import data_warnings_on_stderr
from common.errors import TeelabError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=("paper",), help="which experiment")
    p.add_argument("--data", type=Path, required=True, metavar="DIR")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--epochs", type=positive_int, default=30)
    p.add_argument("--imgsz", type=image_size, default=320)
    p.add_argument("--batch", type=positive_int, default=8)
    p.add_argument("--scale", choices=("n", "s", "m", "l", "x"), default="n")
    p.add_argument("--tasks", type=comma_list, help="tasks to compare (default: all in the data)")
    p.add_argument("--auxiliary", default="layer", help="the task added in Table V (b)")
    p.add_argument("--augment", choices=("default", "light", "off"), default="default")
    p.add_argument("--workers", type=non_negative_int, default=2)
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch and OpenCV threads (default: the cores other processes leave free)")
    p.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                   help="cap each training run at N optimiser steps (smoke tests)")
    p.add_argument("--device", default=None)
    p.add_argument("--force", action="store_true", help="write into a non-empty OUT")
    p.add_argument("--json", action="store_true", help="print results.json")


def run(args: argparse.Namespace) -> int:
    from model.train.experiment import ExperimentConfig, run_paper

    if args.out.is_dir() and any(args.out.iterdir()) and not args.force:
        raise TeelabError(f"{args.out}: folder is not empty (use --force to write into it)")
    config = ExperimentConfig(
        data=args.data, out=args.out, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
        scale=args.scale, tasks=args.tasks, auxiliary=args.auxiliary, augment=args.augment,
        workers=args.workers, threads=args.threads, device=args.device, max_steps=args.max_steps)
    with data_warnings_on_stderr():
        results = run_paper(config)
    if args.json:
        print(json.dumps(results))
    else:
        print(f"wrote {args.out / 'report.md'} ({results['seconds']:.0f} s)")
    return 0
