"""``python -m model.ship SRC DST [--predict-imgsz N] [--predict-iou X] [--parts-crops N] [--predict-flip]``: a float16
copy of a checkpoint, for shipping.

Loading turns float16 weights back into float32, so the copy predicts like the source
up to float16 rounding; its JSON keeps the source's metadata and names it as parent.
``--predict-imgsz`` records the input size the copy predicts at by default (chosen on a
tuning set; see :func:`model.checkpoint.inference_size`), ``--predict-iou`` its default NMS
IoU threshold (:func:`model.checkpoint.inference_iou`). ``--parts-crops`` records the size
at which it finds parts on crops of each garment (:mod:`model.parts_crops`; 0: on the whole
image). ``--predict-flip`` makes it average each image with its mirror image by default
(:mod:`model.flip_views`; ``--no-predict-flip`` clears that).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from common.errors import TeelabError
from model.checkpoint import (
    inference_size_problem,
    iou_problem,
    load_checkpoint,
    read_meta,
    save_checkpoint,
)

KEEP = ("imgsz", "predict_imgsz", "predict_iou", "parts_crops_imgsz", "predict_flip", "state_crops_fit",
        "parts_convention", "data", "metrics",
        "train", "epoch")


def ship(source: Path, target: Path, predict_imgsz: int | None = None,
         parts_crops: int | None = None, predict_iou: float | None = None,
         predict_flip: bool | None = None) -> Path:
    problem = predict_imgsz is not None and inference_size_problem(predict_imgsz)
    problem = problem or (bool(parts_crops) and inference_size_problem(parts_crops))
    problem = problem or (predict_iou is not None and iou_problem(predict_iou))
    if problem:  # before anything is written: a bad size must not replace a good copy
        raise TeelabError(problem)
    model, _ = load_checkpoint(source)
    meta = read_meta(source)
    extra = {key: meta[key] for key in KEEP if key in meta}
    if predict_imgsz is not None:
        extra["predict_imgsz"] = predict_imgsz
    if predict_iou is not None:
        extra["predict_iou"] = predict_iou
    if parts_crops is not None:
        extra.pop("parts_crops_imgsz", None)
        extra.update({"parts_crops_imgsz": parts_crops} if parts_crops else {})
    if predict_flip is not None:
        extra.pop("predict_flip", None)
        extra.update({"predict_flip": True} if predict_flip else {})
    weights, _ = save_checkpoint(model, target, {**extra, "parent": str(source)}, half=True)
    return weights


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.ship", description=__doc__)
    parser.add_argument("source", type=Path)
    parser.add_argument("target", type=Path)
    parser.add_argument("--predict-imgsz", type=int, default=None, metavar="N",
                        help="input size the copy predicts at by default (a multiple of 32)")
    parser.add_argument("--predict-iou", type=float, default=None, metavar="X",
                        help="NMS IoU threshold the copy predicts with by default (0 < X <= 1)")
    parser.add_argument("--parts-crops", type=int, default=None, metavar="N",
                        help="find parts on a crop of each garment at N px by default (0: on the whole image)")
    parser.add_argument("--predict-flip", action=argparse.BooleanOptionalAction, default=None,
                        help="average each image with its mirror image by default (twice the forward passes)")
    args = parser.parse_args(argv)
    try:
        weights = ship(args.source, args.target, args.predict_imgsz, args.parts_crops, args.predict_iou,
                       args.predict_flip)
    except TeelabError as exc:
        parser.error(str(exc))
    print(f"{weights} ({weights.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
