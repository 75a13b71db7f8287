"""``teelab predict SRC --weights CKPT --grasp ACTION --out FILE``: grasp proposals for a robot.

One JSON line per image (DESIGN section 2): ``{"image": FILE_NAME, "action": ACTION,
"proposals": [{"points": [[x, y], ...], "garment_id": int, "score": float, "rule": str}]}``,
points in the image's pixels, best proposal first; an image with nothing to grasp has an
empty list. ``garment_id`` numbers the model's garments of that image from 1, best first.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
from tqdm import tqdm

from app.argtypes import predictor_from_args
from common.errors import TeelabError
from common.files import write_text_atomic
from labeller.grasp import garments_from_predictions, load_profile, propose
from model.data.data_index import warn_skipped

GRASP_TASKS = ("state", "layer", "parts")


def _check_file(out: Path, force: bool) -> None:
    if out.is_dir():
        raise TeelabError(f"{out}: is a folder; --grasp writes one JSON-lines file")
    if out.exists() and not force:
        raise TeelabError(f"{out}: exists (use --force to replace it)")


def write_grasp_lines(args: argparse.Namespace, folder: Path, paths: list[Path]) -> int:
    profile = load_profile(args.grasp_profile)
    action = profile.action(args.grasp).name
    _check_file(args.out, args.force)
    predictor = predictor_from_args(args)
    if "state" not in predictor.specs:
        raise TeelabError(f"{args.weights}: grasp proposals need a state task (it has: {', '.join(predictor.specs)})")
    tasks = [t for t in GRASP_TASKS if t in predictor.specs]
    lines, proposals = [], 0
    for start in tqdm(range(0, len(paths), args.batch), desc="grasp", unit="batch"):
        images, names = [], []
        for path in paths[start:start + args.batch]:
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                warn_skipped(path, "cannot be decoded")
                continue
            images.append(image)
            names.append(path.relative_to(folder).as_posix())
        for name, per_task in zip(names, predictor.predict(images, tasks=tasks) if images else [], strict=True):
            found = propose(garments_from_predictions(per_task, profile.min_garment_score), profile, action)
            proposals += len(found)
            lines.append(json.dumps({"image": name, "action": action, "proposals": [p.to_json() for p in found]}))
    if not lines:
        raise TeelabError(f"{folder}: none of the {len(paths)} images could be read")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    # Atomic: a robot reading FILE never sees half of it.
    write_text_atomic(args.out, "".join(line + "\n" for line in lines))
    summary = {"out": str(args.out), "images": len(lines), "action": action, "proposals": proposals}
    print(json.dumps(summary) if args.json else
          f"{action}: {proposals} proposals on {len(lines)} images -> {args.out}")
    return 0
