"""``teelab compose``: a multi-task checkpoint from single-task ones (the paper's "lw")."""

import argparse
import json
from pathlib import Path

from app.argtypes import comma_list, task_source
from app.commands.info import resolve_tasks


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--from", dest="sources", type=Path, nargs="+", required=True,
                   metavar="CKPT", help="single-task checkpoints, or an official yolov8*-seg.pt")
    p.add_argument("--backbone-from", type=Path, required=True, metavar="CKPT",
                   help="the checkpoint whose backbone the composed model keeps")
    p.add_argument("--out", type=Path, required=True, metavar="NAME",
                   help="output path without extension")
    p.add_argument("--tasks", type=comma_list, default=None,
                   help="with an official .pt source: the tasks it seeds (backbone and neck; "
                        "head where shapes fit), e.g. state,layer,parts")
    p.add_argument("--head", choices=("hyctas", "yolov8"), default="hyctas",
                   help="head variant of the tasks seeded from an official .pt (with --tasks)")
    p.add_argument("--task-from", type=task_source, action="append", default=[],
                   metavar="TASK=CKPT",
                   help="then take TASK's branch from CKPT, whose backbone must be the composed "
                        "model's bit for bit (a branch trained with --freeze-backbone); repeatable")
    p.add_argument("--half", action="store_true", help="store float16 weights (for shipping)")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    from model.checkpoint import read_meta, save_checkpoint
    from model.compose import compose, take_branch
    from model.ultralytics_import import is_ultralytics_checkpoint, load_ultralytics

    specs = resolve_tasks(args.tasks) if args.tasks else None
    loaded = {}
    sources = []
    for source in args.sources:
        if is_ultralytics_checkpoint(source) and specs is not None:
            loaded[source] = load_ultralytics(source, specs, args.head)
            sources.append(loaded[source])
        else:
            sources.append(source)
    backbone_from = loaded.get(args.backbone_from, args.backbone_from)
    model = compose(sources, backbone_from)
    for task, donor in args.task_from:
        take_branch(model, task, donor)
    base = {} if is_ultralytics_checkpoint(args.backbone_from) else read_meta(args.backbone_from)
    scores = task_metrics(list(model.specs), args.sources, args.task_from)
    meta = {
        "parent": str(args.backbone_from),
        "imgsz": base.get("imgsz", 640),
        "parts_convention": base.get("parts_convention", "visual"),
        "data": {"composed_from": [str(s) for s in args.sources],
                 **({"task_from": {t: str(d) for t, d in args.task_from}} if args.task_from else {})},
    }
    if scores:
        meta["metrics"] = {"tasks": scores}
    if getattr(model, "state_crops", None) is not None and "state_crops_fit" in base:
        meta["state_crops_fit"] = base["state_crops_fit"]  # the head came with the backbone
    weights, json_path = save_checkpoint(model, args.out, meta, half=args.half)
    result = {"out": str(args.out), "weights": str(weights), "meta": str(json_path),
              "tasks": list(model.specs), "backbone_from": str(args.backbone_from),
              "scale": model.scale, "head": model.head_variant,
              "params": sum(p.numel() for p in model.parameters())}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"wrote {weights} and {json_path}: tasks {', '.join(result['tasks'])}, "
              f"backbone from {args.backbone_from}, scale {model.scale}, {result['params']:,} params")
    return 0


def task_metrics(tasks: list[str], sources: list[Path], task_from: list[tuple[str, Path]]) -> dict:
    """Each task's validation scores from the checkpoint that gave its branch, where that
    checkpoint's JSON has them: with the same backbone weights the branch gives exactly its
    source's outputs, so the scores hold for the composed model (on that source's val split)."""
    from model.checkpoint import read_meta
    from model.ultralytics_import import is_ultralytics_checkpoint

    giver: dict[str, Path] = {}
    for source in sources:
        if not is_ultralytics_checkpoint(source):
            for task in read_meta(source).get("tasks", []):
                giver.setdefault(task["name"], source)
    giver.update(dict(task_from))
    scores = {}
    for task in tasks:
        if task in giver:
            found = read_meta(giver[task]).get("metrics", {}).get("tasks", {}).get(task)
            if isinstance(found, dict):
                scores[task] = found
    return scores
