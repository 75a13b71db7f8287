"""``teelab eval``: mask and box mAP per task, through pycocotools."""

import argparse
import json
import sys
import tempfile
import warnings
from pathlib import Path

from app.argtypes import add_prediction_arguments, comma_list, image_size


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, metavar="DIR", help="dataset folder")
    model = p.add_mutually_exclusive_group(required=True)
    model.add_argument("--weights", type=Path, metavar="CKPT",
                       help="checkpoint to run (NAME, or NAME.onnx from export-model)")
    model.add_argument("--predictions", type=Path, metavar="DIR",
                       help="score a predictions folder without running a model")
    p.add_argument("--split", choices=("train", "val", "test", "all"), default="val")
    p.add_argument("--tasks", type=comma_list, help="tasks to score (default: all in common)")
    p.add_argument("--grasp-profile", type=Path, metavar="FILE",
                   help="grasp profile for the grasp scores (default: the shipped one)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--imgsz", type=image_size, help="inference size (default: the checkpoint's)")
    add_prediction_arguments(p)
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    from model.data import dataset_folder as df
    from model.data.data_index import DataWarning
    from model.eval.evaluate import evaluate_folders

    grasp = df.task_file(args.data, df.GRASP_TASK).is_file()
    if grasp:  # a bad profile is refused before the model runs
        from labeller.grasp import load_profile

        profile = load_profile(args.grasp_profile)
    with warnings.catch_warnings(record=True) as caught, tempfile.TemporaryDirectory() as tmp:
        warnings.simplefilter("always")
        if args.predictions is not None:
            report = evaluate_folders(args.data, args.predictions, split=args.split, tasks=args.tasks)
        else:
            report = _evaluate_weights(args, Path(tmp) if grasp else None)
        predicted = args.predictions or Path(tmp)
        # Grasp proposals are built from the predictions the mAP scored, if they have garments.
        if grasp and df.task_file(predicted, "state").is_file():
            from labeller.grasp_eval import evaluate_grasp

            report["grasp"] = evaluate_grasp(args.data, predicted, args.split, profile)
    for warning in caught:
        if issubclass(warning.category, DataWarning):
            print(f"teelab: warning: {warning.message}", file=sys.stderr)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def _evaluate_weights(args: argparse.Namespace, out: Path | None = None) -> dict:
    """Runs the checkpoint over the split, then scores it like ``--predictions`` does.

    conf 0.001 and the 100 best per image: mAP wants the low-score tail, and COCOeval
    counts 100 detections per image. ``teelab predict`` uses the same settings.
    """
    from app.argtypes import predictor_from_args
    from model.eval.evaluate import evaluate_model

    predictor = predictor_from_args(args)
    return evaluate_model(predictor.predict, list(predictor.specs.values()), args.data,
                          args.split, args.tasks, out=out)


def _garment_lines(garments: dict | None) -> list[str]:
    """The class-agnostic garment AP and the recall by hidden share, when the data has them."""
    if not garments:
        return []
    segm, bbox = garments.get("segm", {}), garments.get("bbox", {})
    lines = [f"  garments (any class): mask AP50 {segm.get('map50', 0):.4f}  AP {segm.get('map', 0):.4f}"
             f"   box AP50 {bbox.get('map50', 0):.4f}"]
    recall = garments.get("recall_by_occlusion")
    if recall:
        cells = "  ".join(f"{label} % hidden {row['recall']:.3f} ({row['garments']})"
                          for label, row in recall.items())
        lines.append(f"  recall at score >= {garments['recall_conf']:g}, IoU 0.5: {cells}")
    return lines


def format_report(report: dict) -> str:
    """The eval result as a text table: one block per task, ``all`` first, then each class."""
    lines = []
    header = f"{'class':<14}{'box mAP50':>11}{'box mAP50-95':>14}{'mask mAP50':>12}{'mask mAP50-95':>15}"
    for name, task in report["tasks"].items():
        lines.append(f"{name}: {task.get('images', 0)} images, {task.get('instances', 0)} instances")
        lines.append("  " + header)
        classes = list(task.get("bbox", {}).get("per_class", {}) or task.get("segm", {}).get("per_class", {}))
        for label in ["all", *classes]:
            cells = []
            for iou_type in ("bbox", "segm"):
                scores = task.get(iou_type)
                if scores is not None and label != "all":
                    scores = scores["per_class"].get(label)
                cells += ["-", "-"] if scores is None else [f"{scores['map50']:.4f}", f"{scores['map']:.4f}"]
            lines.append(f"  {label:<14}{cells[0]:>11}{cells[1]:>14}{cells[2]:>12}{cells[3]:>15}")
        lines += _garment_lines(task.get("garments"))
    lines.append(f"fps: {report['fps']:.1f}" if report.get("fps") else "fps: not measured (predictions folder)")
    if "grasp" in report:
        from labeller.grasp_eval import format_grasp

        lines += format_grasp(report["grasp"])
    return "\n".join(lines)
