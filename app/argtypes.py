"""Argument types that turn bad command-line values into one clear argparse error, and the
prediction arguments that ``predict``, ``eval`` and ``predict --grasp`` share."""

import argparse
from pathlib import Path

from common.errors import TeelabError


def positive_int(text: str) -> int:
    value = _int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def non_negative_int(text: str) -> int:
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be zero or more, got {text}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def image_size(text: str) -> int:
    value = positive_int(text)
    if value % 32:
        raise argparse.ArgumentTypeError(f"must be a multiple of 32, got {text}")
    return value


def unit_fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in 0..1, got {text}")
    return value


def count_range(text: str) -> tuple[int, int]:
    """``LOW-HIGH`` (or one number) as an inclusive (low, high) pair of positive integers."""
    low, _, high = text.partition("-")
    first, last = positive_int(low), positive_int(high or low)
    if last < first:
        raise argparse.ArgumentTypeError(f"must be LOW-HIGH with LOW <= HIGH, got {text}")
    return first, last


def comma_list(text: str) -> list[str]:
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise argparse.ArgumentTypeError("must name at least one item")
    return items


def task_heads(text: str) -> dict[str, str]:
    """``layer=yolov8,parts=hyctas`` -> ``{"layer": "yolov8", "parts": "hyctas"}``."""
    from model.net.heads import HEAD_VARIANTS

    heads = {}
    for item in comma_list(text):
        task, _, variant = item.partition("=")
        if not task.strip() or variant.strip() not in HEAD_VARIANTS:
            raise argparse.ArgumentTypeError(
                f"must be TASK=HEAD with HEAD one of {', '.join(HEAD_VARIANTS)}, got {item!r}")
        heads[task.strip()] = variant.strip()
    return heads


def task_weights(text: str) -> dict[str, float]:
    """``parts=0.3,layer=1`` -> ``{"parts": 0.3, "layer": 1.0}`` (each a number >= 0)."""
    weights = {}
    for item in comma_list(text):
        task, _, value = item.partition("=")
        try:
            weight = float(value)
        except ValueError:
            weight = -1.0
        if not task.strip() or not weight >= 0.0 or weight == float("inf"):
            raise argparse.ArgumentTypeError(f"must be TASK=WEIGHT with WEIGHT a number >= 0, got {item!r}")
        weights[task.strip()] = weight
    return weights


def task_source(text: str) -> tuple[str, Path]:
    """``parts=runs/parts/last`` -> ``("parts", Path("runs/parts/last"))``."""
    task, _, path = text.partition("=")
    if not task.strip() or not path.strip():
        raise argparse.ArgumentTypeError(f"must be TASK=CKPT, got {text!r}")
    return task.strip(), Path(path.strip())


def port(text: str) -> int:
    value = _int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port in 0..65535, got {text}")
    return value


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


def add_prediction_arguments(p: argparse.ArgumentParser) -> None:
    """``--conf``, ``--iou`` and ``--max-det``, shared by ``predict`` and ``eval --weights``.

    The defaults are the scoring ones (conf 0.001, the 100 best per image, as COCOeval
    counts), so a predictions folder scores as ``eval --weights`` does.
    """
    p.add_argument("--conf", type=unit_fraction, default=0.001,
                   help="score threshold (default 0.001, for mAP; 0.25 for display)")
    p.add_argument("--iou", type=unit_fraction, default=None,
                   help="NMS IoU threshold (default: the checkpoint's, else 0.7)")
    p.add_argument("--max-det", type=positive_int, default=100, help="detections kept per image")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch and OpenCV threads (default: the cores other processes leave free)")
    p.add_argument("--parts-crops", type=non_negative_int, default=None, metavar="N",
                   help="find parts on a crop of each garment at N px (0: on the whole image; "
                        "default: the checkpoint's)")
    p.add_argument("--flip", action=argparse.BooleanOptionalAction, default=None,
                   help="also predict on the mirror image and average the two views "
                        "(twice the forward passes; default: the checkpoint's)")
    p.add_argument("--state-crops", action=argparse.BooleanOptionalAction, default=None,
                   help="read each garment's state again from its crop, where the checkpoint has "
                        "a state head on crops (default: where it has one)")


def predictor_from_args(args: argparse.Namespace):
    """The Predictor that ``--weights``, ``--conf`` and the like ask for (``eval`` too);
    a task named by ``--tasks`` that the checkpoint lacks is a one-line error."""
    from model.predictor import Predictor
    from model.threads import apply_thread_policy

    apply_thread_policy(args.threads)
    predictor = Predictor(args.weights, device=args.device, imgsz=args.imgsz, conf=args.conf,
                          iou=args.iou, max_det=args.max_det, parts_crops=args.parts_crops,
                          flip=args.flip, state_crops=args.state_crops)
    missing = [t for t in (args.tasks or []) if t not in predictor.specs]
    if missing:
        raise TeelabError(f"{args.weights}: the checkpoint has no task {', '.join(missing)} "
                          f"(it has: {', '.join(predictor.specs)})")
    return predictor


def check_device(name: str) -> None:
    """Refuses a ``--device`` this machine cannot run (torch is imported here only)."""
    import torch

    try:
        device = torch.device(name)
    except RuntimeError:
        raise TeelabError(f"--device {name!r} is not a device (try cpu or cuda)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise TeelabError(f"--device {name}: CUDA is not available on this machine")
    if device.type not in ("cpu", "cuda"):
        raise TeelabError(f"--device {name}: only cpu and cuda are supported")
