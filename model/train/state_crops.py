"""``python -m model.train.state_crops --data DIR[,DIR...] --weights CKPT --out CKPT``: fits the
state head on crops (:mod:`model.net.state_crops`) to a checkpoint's frozen backbone.

Each true garment of the data's ``train`` split (the table aside) is cut out as the Predictor
cuts it (:func:`model.parts_crops.crop_window` around its box, moved by ``--jitter`` of its size
so that a predicted box's slack is seen too), and read through the backbone once; the head
then trains on those features alone, so a fit takes minutes on one core. The ``val`` split
is read the same way, without jitter, and its accuracy is printed and recorded in the JSON
(``state_crops_fit``). The copy keeps the source's weights and settings; float16 where the
source is.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch
from pycocotools import mask as mask_utils
from torch import nn
from tqdm import tqdm

from common.errors import TeelabError
from common.files import read_json
from model.checkpoint import load_checkpoint, read_meta, save_checkpoint
from model.data.crop_window import CROP_MARGIN, crop_window
from model.data.dataset_folder import check_dataset_folder, image_split, safe_image_path, task_file
from model.data.letterbox import letterbox
from model.eval.evaluate import segmentation_rle
from model.net.fuse import inference_input, inference_model
from model.net.state_crops import CropStateHead
from model.parts_crops import NO_PARTS
from model.ship import KEEP
from model.state_crops import pooled_features, shape_features

TASK = "state"
BATCH = 16  # crops per backbone pass


def read_crops(model: nn.Module, folders: list[Path], split: str, classes: tuple[str, ...], size: int,
               jitter: float, seed: int, required: bool = True) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(features (n, F), labels (n,)) of every true garment of ``classes`` in ``split``; None
    where there is none and it is not ``required``."""
    rng = np.random.default_rng(seed)
    jobs = []
    for folder in folders:
        doc = read_json(task_file(folder, TASK))
        names = {c["id"]: c["name"] for c in doc.get("categories", [])}
        by_image: dict[int, list[dict]] = {}
        for ann in doc.get("annotations", []):
            if names.get(ann.get("category_id")) in classes:
                by_image.setdefault(ann["image_id"], []).append(ann)
        for image in doc.get("images", []):
            if image_split(image) == split and image["id"] in by_image:
                jobs.append((folder, image, by_image[image["id"]], names))
    features, labels = [], []
    for folder, image, anns, names in tqdm(jobs, desc=f"state crops ({split})", unit="img"):
        pixels = cv2.imread(str(safe_image_path(folder, image["file_name"])))
        if pixels is None:
            raise TeelabError(f"{folder}: cannot read image {image['file_name']!r}")
        height, width = pixels.shape[:2]
        crops = []
        for ann in anns:
            x, y, w, h = (float(v) for v in ann["bbox"])
            box = np.array([x, y, x + w, y + h])
            if jitter:
                box = box + rng.normal(0.0, jitter, 4) * np.array([w, h, w, h])
            window = crop_window(box, CROP_MARGIN, width, height)
            if window is None:
                continue
            mask = mask_utils.decode(segmentation_rle(ann["segmentation"], height, width)).astype(bool)
            x0, y0, x1, y1 = window
            crops.append((window, shape_features(mask[y0:y1, x0:x1], tuple(box), (height, width)),
                          classes.index(names[ann["category_id"]])))
        for start in range(0, len(crops), BATCH):
            chunk = crops[start:start + BATCH]
            batch = np.stack([letterbox(pixels[y0:y1, x0:x1], size)[0] for (x0, y0, x1, y1), _, _ in chunk])
            with torch.inference_mode():
                pooled = pooled_features(model.backbone(inference_input(torch.from_numpy(batch), torch.device("cpu"))))
            shapes = torch.from_numpy(np.stack([shape for _, shape, _ in chunk]))
            features.append(torch.cat([pooled, shapes], 1))
            labels += [label for _, _, label in chunk]
    if not labels and not required:
        return None
    if not labels:
        raise TeelabError(f"no {split} garments of {', '.join(classes)} in {', '.join(map(str, folders))}")
    return torch.cat(features), torch.tensor(labels)


def fit_head(features: torch.Tensor, labels: torch.Tensor, classes: tuple[str, ...], *, hidden: int,
             epochs: int, imgsz: int, seed: int, lr: float = 1e-3) -> CropStateHead:
    """A head trained on ``features`` (AdamW, label smoothing), its inputs standardised by them."""
    torch.manual_seed(seed)
    head = CropStateHead(in_features=features.shape[1], classes=classes, hidden=hidden, imgsz=imgsz)
    head.mean.copy_(features.mean(0))
    head.std.copy_(features.std(0) + 1e-4)
    optimiser = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=1e-2)
    head.train()
    for _ in tqdm(range(epochs), desc="state crops head", unit="epoch"):
        order = torch.randperm(len(labels))
        for start in range(0, len(order), 128):
            batch = order[start:start + 128]
            loss = nn.functional.cross_entropy(head(features[batch]), labels[batch], label_smoothing=0.05)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    return head.eval()


def accuracy(head: CropStateHead, features: torch.Tensor, labels: torch.Tensor) -> dict[str, float]:
    with torch.no_grad():
        predicted = head(features).argmax(1)
    per_class = {name: float((predicted[labels == k] == k).float().mean())
                 for k, name in enumerate(head.classes) if bool((labels == k).any())}
    return {"all": float((predicted == labels).float().mean()), **per_class}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.train.state_crops", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset folders, comma-separated")
    parser.add_argument("--weights", required=True, type=Path, help="checkpoint whose backbone reads the crops")
    parser.add_argument("--out", required=True, type=Path, help="checkpoint to write (may be --weights)")
    parser.add_argument("--imgsz", type=int, default=320, help="crop input size (default 320, the parts crops')")
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--jitter", type=float, default=0.05, help="box jitter, a share of its size")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        folders = [Path(part) for part in args.data.split(",") if part]
        for folder in folders:
            if TASK not in check_dataset_folder(folder):
                raise TeelabError(f"{folder}: no {TASK}.json")
        if args.imgsz % 32 or not 32 <= args.imgsz <= 2048:
            raise TeelabError(f"--imgsz {args.imgsz} is not a multiple of 32 from 32 to 2048")
        if args.epochs < 1 or args.hidden < 1 or not 0 <= args.jitter < 0.5:
            raise TeelabError("--epochs and --hidden must be positive, --jitter from 0 to 0.5")
        model, _ = load_checkpoint(args.weights)
        meta = read_meta(args.weights)
        classes = tuple(c for c in model.specs[TASK].classes if c not in NO_PARTS) if TASK in model.specs else ()
        if len(classes) < 2:
            raise TeelabError(f"{args.weights}: no {TASK} task with two garment classes")
        reader = inference_model(model, torch.device("cpu"))
        train = read_crops(reader, folders, "train", classes, args.imgsz, args.jitter, args.seed)
        val = read_crops(reader, folders, "val", classes, args.imgsz, 0.0, args.seed, required=False)
        head = fit_head(*train, classes, hidden=args.hidden, epochs=args.epochs, imgsz=args.imgsz,
                        seed=args.seed)
        scores = accuracy(head, *val) if val is not None else {}
        model.state_crops = head
        extra = {key: meta[key] for key in KEEP if key in meta}
        fit = {"data": [str(f) for f in folders], "train_crops": len(train[1]),
               "val_crops": len(val[1]) if val is not None else 0,
               "val_accuracy": {k: round(v, 4) for k, v in scores.items()}, "epochs": args.epochs,
               "jitter": args.jitter, "seed": args.seed}
        weights, _ = save_checkpoint(model, args.out, {**extra, "parent": str(args.weights),
                                                       "state_crops_fit": fit},
                                     half=meta.get("dtype") == "float16")
    except TeelabError as exc:
        parser.error(str(exc))
    measured = (f"val accuracy {scores['all']:.3f} ({', '.join(f'{k} {v:.2f}' for k, v in scores.items() if k != 'all')})"
                if scores else "no val split, accuracy not measured")
    print(f"state crops head: {fit['train_crops']} train crops, {measured} -> {weights}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
