"""``teelab export``: the store as a dataset folder or as YOLO-seg folders."""

import argparse
import json
from pathlib import Path

from app.commands.workspace_args import add_workspace_arguments


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, metavar="OUT", help="folder to write (must be empty)")
    add_workspace_arguments(p)
    p.add_argument("--format", choices=("coco", "yolo"), default="coco")
    p.add_argument("--reviewed-only", action="store_true",
                   help="keep only labels a person accepted or edited")
    p.add_argument("--force", action="store_true", help="write into a non-empty OUT")
    p.add_argument("--yolo-absolute-path", action="store_true",
                   help="give each data.yaml an absolute path: key (by default it has none, "
                        "so Ultralytics reads it from any working directory)")
    p.add_argument("--json", action="store_true", help="print counts as JSON")


def run(args: argparse.Namespace) -> int:
    from labeller.exporter import export_store
    from labeller.opening import open_workspace

    with open_workspace(args.workspace, args.db) as ws:
        report = export_store(ws, args.out, args.format, reviewed_only=args.reviewed_only,
                              force=args.force, yolo_absolute_path=args.yolo_absolute_path)
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        counts = ", ".join(f"{n} {task}" for task, n in sorted(report.annotations.items()))
        print(f"exported {report.images} images ({counts or 'no annotations'}) to {args.out} "
              f"as {args.format}")
        for old, new in report.renamed.items():
            print(f"renamed  {old} -> {new}")
    return 0
