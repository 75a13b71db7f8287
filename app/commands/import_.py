"""``teelab import``: add images or labelled datasets to the store."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from app.commands.workspace_args import add_workspace_arguments
from common.errors import TeelabError

if TYPE_CHECKING:
    from labeller.importer import ImportReport


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, metavar="SRC",
                   help="a folder of images, a dataset folder, or a YOLO-seg folder")
    add_workspace_arguments(p)
    p.add_argument("--format", choices=("auto", "images", "coco", "yolo"), default="auto")
    p.add_argument("--task", help="the task a YOLO-seg folder's classes belong to")
    p.add_argument("--split", choices=("train", "val", "test"),
                   help="the split of a folder of plain images (default: from the file name)")
    p.add_argument("--json", action="store_true", help="print counts as JSON")


def run(args: argparse.Namespace) -> int:
    from labeller.importer import import_source
    from labeller.opening import open_workspace

    if not args.src.is_dir():
        raise TeelabError(f"{args.src}: no such folder")
    with open_workspace(args.workspace, args.db, create=True) as ws:
        report = import_source(ws, args.src, args.format, task=args.task, split=args.split)
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        for name, reason in report.skipped:
            print(f"skipped  {name}: {reason}")
        for name, reason in report.refused:
            print(f"refused  {name}: {reason}")
        counts = ", ".join(f"{n} {task}" for task, n in sorted(report.annotations.items()))
        attached = (f", labels added to {len(report.attached)} stored images"
                    if report.attached else "")
        print(f"imported {len(report.added)} images{attached} ({counts or 'no annotations'}) "
              f"into {args.workspace}; skipped {len(report.skipped)}, "
              f"refused {len(report.refused)}")
        if not report.added and not report.attached:
            print(f"nothing added to {args.workspace}: {_why_nothing(report)}")
    if report.refused:
        first_name, first_reason = report.refused[0]
        more = f" and {len(report.refused) - 1} more" if len(report.refused) > 1 else ""
        raise TeelabError(f"refused {first_name} ({first_reason}){more}; the rest was imported")
    return 0


def _why_nothing(report: ImportReport) -> str:
    if report.skipped and not report.refused:
        return "every image found is in the store already (see skipped above)"
    if report.refused:
        return "every image found was refused (see above)"
    return "no jpg or png images found"
