"""A run's candidate: the version name it is published under (its checkpoint pair is copied
there by :func:`model.checkpoint.copy_checkpoint`), and its scores on the run's frozen
validation split."""

from __future__ import annotations

from pathlib import Path

from labeller.versions import list_model_versions
from labeller.workspace import Workspace


def next_version_name(ws: Workspace) -> str:
    """``vN``, one past the highest ``vN`` (or the count) of the workspace's versions."""
    versions = list_model_versions(ws)
    names = {v.name for v in versions}
    numbers = [int(n[1:]) for n in names if n[:1] == "v" and n[1:].isdigit()]
    index = max(numbers) + 1 if numbers else len(versions) + 1
    while f"v{index}" in names:
        index += 1
    return f"v{index}"


def evaluate_checkpoint(checkpoint: Path, data: Path, tasks: list[str], imgsz: int,
                        device: str) -> dict:
    """Mask and box mAP of a checkpoint on the val split of ``data`` (eval's JSON shape)."""
    if not tasks:
        return {}
    from model.eval.evaluate import evaluate_model
    from model.predictor import Predictor

    # Each checkpoint at its own NMS IoU (the one it proposes with; 0.7 where it names none).
    predictor = Predictor(str(checkpoint), device=device, imgsz=imgsz, conf=0.001)
    return evaluate_model(predictor.predict, list(predictor.specs.values()), data, split="val",
                          tasks=tasks)
