"""A run's candidate: its checkpoint published under the next version name, and its scores
on the run's frozen validation split."""

from __future__ import annotations

from pathlib import Path

from common.files import copy_atomic, read_json, write_json_atomic
from labeller.versions import list_model_versions
from labeller.workspace import Workspace
from model.checkpoint import checkpoint_paths


def publish_checkpoint(src: Path, dst: Path, meta: dict) -> Path:
    """Copies checkpoint ``src`` to ``dst`` (both NAME without suffix): the weights go to a
    temporary name, are synced and renamed, then the JSON (with ``meta`` merged in) the
    same way. A reader sees the old pair, no pair, or the whole new one."""
    src_weights, src_json = checkpoint_paths(src)
    dst_weights, dst_json = checkpoint_paths(dst)
    dst_weights.parent.mkdir(parents=True, exist_ok=True)
    copy_atomic(src_weights, dst_weights)
    write_json_atomic(dst_json, {**read_json(src_json), **meta})
    return dst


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

    predictor = Predictor(str(checkpoint), device=device, imgsz=imgsz, conf=0.001, iou=0.7)
    return evaluate_model(predictor.predict, list(predictor.specs.values()), data, split="val",
                          tasks=tasks)
