"""A dataset folder of single-garment photos, each masked by GrabCut from a near-full box.

This made the demo's ground truth (``static/demo/``, looked over by a person) and the
copy-paste source the shipped model trained on.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
from tqdm import tqdm

from common.files import write_json_atomic
from labeller.grabcut import box_to_mask, mask_polygon
from model.data import dataset_folder as df

MARGIN = 0.04  # the photos are framed on the shirt; a 4 % border is background


def build_photo_dataset(photos: list[Path], out: Path, state: str = "flat") -> int:
    """Writes ``out/images`` + state.json and layer.json (one ``top`` garment per photo)."""
    state_classes = ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"]
    (out / df.IMAGES_DIR).mkdir(parents=True, exist_ok=True)
    images, states, layers = [], [], []
    for image_id, photo in enumerate(tqdm(photos, desc="grabcut", unit="img"), start=1):
        image = cv2.imread(str(photo))
        if image is None:
            continue
        h, w = image.shape[:2]
        mask = box_to_mask(image, (w * MARGIN, h * MARGIN, w * (1 - MARGIN), h * (1 - MARGIN)))
        polygon = mask_polygon(mask)
        shutil.copyfile(photo, out / df.IMAGES_DIR / photo.name)
        images.append({"id": image_id, "file_name": photo.name, "width": w, "height": h})
        xs, ys = polygon[0::2], polygon[1::2]
        box = [min(xs), min(ys), max(xs) - min(xs), max(ys) - min(ys)]
        garment = {"id": image_id, "image_id": image_id, "segmentation": [polygon],
                   "area": float(mask.sum()), "bbox": box, "iscrowd": 0}
        states.append({**garment, "category_id": state_classes.index(state) + 1})
        layers.append({**garment, "category_id": 1})
    write_json_atomic(df.task_file(out, "state"), df.coco_document(images, states, state_classes))
    write_json_atomic(df.task_file(out, "layer"),
                         df.coco_document(images, layers, ["top", "occluded"]))
    return len(images)


def main(argv: list[str] | None = None) -> int:
    """``python -m labeller.photo_masks SRC OUT [--exclude DIR]``: mask every photo in SRC."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m labeller.photo_masks", description=main.__doc__)
    parser.add_argument("src", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--exclude", type=Path, action="append", default=[],
                        help="a folder whose file names are left out (e.g. static/demo/images)")
    args = parser.parse_args(argv)
    left_out = {p.name for folder in args.exclude for p in folder.iterdir()}
    photos = sorted(p for p in args.src.iterdir()
                    if p.suffix.lower() in (".jpg", ".jpeg", ".png") and p.name not in left_out)
    print(f"{build_photo_dataset(photos, args.out)} photos masked into {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
