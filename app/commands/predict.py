"""``teelab predict``: run a checkpoint on a folder of images; write a predictions folder.

The folder holds one COCO file per task (DESIGN section 3, a ``score`` on every
annotation, masks as compressed RLE) whose ``file_name``s are relative to the folder
read, so ``teelab eval --data DATASET --predictions OUT`` scores it when SRC is
``DATASET/images`` (or DATASET itself: its ``images/`` is read then).
"""

import argparse
import json
import time
from pathlib import Path

from app.argtypes import (
    add_prediction_arguments,
    comma_list,
    image_size,
    positive_int,
    predictor_from_args,
)
from app.console import data_warnings_on_stderr
from common.errors import TeelabError
from model.data import dataset_folder as df

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, metavar="SRC", help="folder of images (or a dataset folder)")
    p.add_argument("--weights", type=Path, required=True, metavar="CKPT",
                   help="checkpoint: NAME.safetensors beside NAME.json, or NAME.onnx from export-model")
    p.add_argument("--out", type=Path, required=True,
                   help="predictions folder to write (with --grasp: a JSON-lines file)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--imgsz", type=image_size, help="inference size (default: the checkpoint's)")
    p.add_argument("--tasks", type=comma_list, help="tasks to predict (default: all of the model's)")
    p.add_argument("--batch", type=positive_int, default=4)
    add_prediction_arguments(p)
    p.add_argument("--grasp", metavar="ACTION", help="write grasp proposals for ACTION (pick-top, spread, "
                   "fold-across), one JSON line per image, instead of a predictions folder")
    p.add_argument("--grasp-profile", type=Path, metavar="FILE", help="grasp profile (default: the shipped one)")
    p.add_argument("--force", action="store_true", help="write into a non-empty OUT")
    p.add_argument("--json", action="store_true")


def image_folder(src: Path) -> Path:
    """SRC itself, or ``SRC/images`` when SRC is a dataset folder."""
    if not src.is_dir():
        raise TeelabError(f"{src}: no such folder of images")
    if (src / df.IMAGES_DIR).is_dir() and df.find_tasks(src):
        return src / df.IMAGES_DIR
    return src


def list_images(folder: Path) -> list[Path]:
    """Image files under ``folder`` (sub-folders too), sorted by their relative path."""
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise TeelabError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise TeelabError(f"{out}: folder is not empty (use --force to write into it)")


def run(args: argparse.Namespace) -> int:
    folder = image_folder(args.src)
    paths = list_images(folder)
    if not paths:
        raise TeelabError(f"{folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    if args.grasp:
        from app.commands.grasp_lines import write_grasp_lines

        return write_grasp_lines(args, folder, paths)
    check_out(args.out, args.force)
    # Only now torch and OpenCV: a mistyped folder is reported at once.
    import cv2
    from tqdm import tqdm

    from model.data.data_index import warn_skipped
    from model.eval.evaluate import PredictionCollector, write_documents
    predictor = predictor_from_args(args)
    specs = [predictor.specs[t] for t in (args.tasks or predictor.specs)]
    collector = PredictionCollector(specs, {
        "weights": str(args.weights), "imgsz": predictor.imgsz, "conf": args.conf,
        "iou": predictor.iou, "max_det": args.max_det, "parts_crops": predictor.parts_crops,
        "flip": predictor.flip,
        "state_crops": predictor.state_head is not None,
        "source": str(folder)})
    skipped, elapsed = [], 0.0
    with data_warnings_on_stderr(), tqdm(total=len(paths), desc="predict", unit="img") as bar:
        for start in range(0, len(paths), args.batch):
            images, names = [], []
            for path in paths[start:start + args.batch]:
                image = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if image is None:
                    warn_skipped(path, "cannot be decoded")
                    skipped.append(str(path))
                    continue
                images.append(image)
                names.append(path.relative_to(folder).as_posix())
            if images:
                tick = time.perf_counter()
                results = predictor.predict(images, tasks=[s.name for s in specs])
                elapsed += time.perf_counter() - tick
                for name, image, per_task in zip(names, images, results, strict=True):
                    collector.add(name, image.shape[:2], per_task)
            bar.update(len(paths[start:start + args.batch]))
    if not collector.images:
        raise TeelabError(f"{folder}: none of the {len(paths)} images could be read")
    collector.info["fps"] = len(collector.images) / elapsed if elapsed > 0 else 0.0
    write_documents(args.out, collector.documents())
    summary = {"out": str(args.out), "images": len(collector.images), "skipped": skipped,
               "instances": {name: len(anns) for name, anns in collector.annotations.items()},
               "fps": round(collector.info["fps"], 2)}
    if args.json:
        print(json.dumps(summary))
    else:
        counts = ", ".join(f"{n} {t}" for t, n in summary["instances"].items())
        print(f"predicted {summary['images']} images ({counts}) at {summary['fps']} img/s "
              f"-> {args.out}")
    return 0
