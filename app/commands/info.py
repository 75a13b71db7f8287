"""``teelab info``: parameters and GFLOPs, in total and per part."""

import argparse
import json

from app.argtypes import comma_list, image_size
from common.errors import TeelabError
from model.net.tasks import TaskSpec, parse_task_token


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tasks", type=comma_list, default=["state", "layer", "parts"],
                   help="schema tasks, or NAME:TYPE:NCLASSES such as coco:segment:80")
    p.add_argument("--head", choices=("hyctas", "yolov8"), default="hyctas")
    p.add_argument("--scale", choices=("n", "s", "m", "l", "x"), default="n")
    p.add_argument("--shared-geometry", type=comma_list, action="append", default=[],
                   metavar="TASK,TASK", help="these segment tasks share one instance branch "
                   "(as teelab train --shared-geometry); listed as one part, e.g. state+layer")
    p.add_argument("--imgsz", type=image_size, default=640)
    p.add_argument("--json", action="store_true")


def schema_tasks() -> dict[str, TaskSpec]:
    """The default schema's tasks by name."""
    from labeller.schema import load_profile  # the labeller package is heavy to import

    return {spec.name: spec for spec in load_profile().specs()}


def resolve_tasks(tokens: list[str]) -> list[TaskSpec]:
    """``--tasks`` tokens (schema names or NAME:TYPE:NCLASSES) to specs, names unique."""
    known = schema_tasks()
    specs = [parse_task_token(token, known) for token in tokens]
    names = [spec.name for spec in specs]
    if len(set(names)) != len(names):
        raise TeelabError(f"--tasks names a task twice: {','.join(names)}")
    return specs


def run(args: argparse.Namespace) -> int:
    specs = resolve_tasks(args.tasks)  # before importing torch: a typo fails fast
    from model.eval.flops import count_model
    from model.net.build import build_model

    model = build_model(specs, args.scale, args.head, shared_geometry=args.shared_geometry)
    cost = count_model(model, args.imgsz)
    result = {**cost.to_json(), "scale": args.scale, "head": args.head, "imgsz": args.imgsz}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"scale {args.scale}, head {args.head}, input {args.imgsz}x{args.imgsz} "
          "(GFLOPs: 2 x MACs of every conv; transposed conv over its output)")
    print(f"{'part':<24}{'params':>14}{'GFLOPs':>10}")
    print(f"{'backbone':<24}{cost.backbone.params:>14,}{cost.backbone.gflops:>10.2f}")
    for name, parts in cost.tasks.items():
        for part, part_cost in parts.items():
            print(f"{name + ' ' + part:<24}{part_cost.params:>14,}{part_cost.gflops:>10.2f}")
    print(f"{'total':<24}{cost.params:>14,}{cost.gflops:>10.2f}")
    return 0
