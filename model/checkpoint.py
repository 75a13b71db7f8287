"""Pickle-free checkpoints: ``NAME.safetensors`` (weights) beside ``NAME.json`` (what they are).

The JSON holds ``tasks`` (TaskSpec JSON, each with its ``head`` variant), ``scale``,
``head``, ``shared_geometry`` (the groups of tasks that share one instance branch, e.g.
``[["state", "layer"]]``; none when absent), ``imgsz`` (the size it trained at),
``predict_imgsz`` (optional: the size it predicts best at, see :func:`inference_size`),
``parts_convention``, ``data``, ``metrics``, ``parent`` and ``created``, and ``state_crops``
where the model has a state head on crops (:mod:`model.net.state_crops`); :func:`load_checkpoint`
rebuilds the model from it and refuses weights whose names or shapes do not fit, naming them.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from common.errors import TeelabError
from common.files import atomic_path, copy_atomic, read_json, write_json_atomic
from model.net.backbone import build_backbone
from model.net.build import build_branches
from model.net.multitask import MultiTaskModel
from model.net.shared_geometry import check_groups
from model.net.state_crops import build_state_crops_head, state_crops_problem
from model.net.tasks import TaskSpec
from model.state_crops import feature_count

FORMAT = "teelab-checkpoint/1"
_LISTED = 5  # how many mismatching names an error spells out


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """``NAME``, ``NAME.safetensors`` or ``NAME.json`` -> (weights path, JSON path)."""
    path = Path(path)
    if path.suffix in (".safetensors", ".json"):
        path = path.with_suffix("")
    return path.with_name(path.name + ".safetensors"), path.with_name(path.name + ".json")


def inference_size(meta: dict) -> int:
    """The input size a checkpoint predicts at unless told otherwise: its ``predict_imgsz``,
    where one was chosen on a tuning set (``python -m model.ship --predict-imgsz``), else the
    size it trained at, else 640."""
    return int(meta.get("predict_imgsz") or meta.get("imgsz") or 640)


# The NMS IoU threshold of a checkpoint that names none (``predict_iou``).
DEFAULT_IOU = 0.7


def inference_iou(meta: dict) -> float:
    """The NMS IoU threshold a checkpoint predicts with unless told otherwise: its
    ``predict_iou``, where one was chosen on a tuning set (``python -m model.ship
    --predict-iou``), else :data:`DEFAULT_IOU`. A malformed value counts as unset."""
    iou = meta.get("predict_iou")
    return DEFAULT_IOU if iou is None else float(iou)


def iou_problem(iou: object) -> str | None:
    """Why ``iou`` cannot be a ``predict_iou``, or None."""
    if type(iou) not in (int, float) or not 0.0 < iou <= 1.0:
        return f"predict_iou {iou!r:.20} is not a number in (0, 1]"
    return None


def parts_crop_size(meta: dict) -> int:
    """The size a checkpoint finds parts at on crops of each garment (its
    ``parts_crops_imgsz``, ``python -m model.ship --parts-crops``), 0 where it finds them on
    the whole image (see :mod:`model.parts_crops`; ``read_meta`` refuses a malformed size)."""
    return int(meta.get("parts_crops_imgsz") or 0)


def inference_flip(meta: dict) -> bool:
    """Whether a checkpoint predicts on each image and its mirror image unless told
    otherwise: its ``predict_flip`` (``python -m model.ship --predict-flip``; see
    :mod:`model.flip_views`); ``read_meta`` refuses a value that is not true or false."""
    return meta.get("predict_flip") is True


def inference_size_problem(size: object) -> str | None:
    """Why ``size`` cannot be a ``predict_imgsz``, or None."""
    if type(size) is not int or not 32 <= size <= 8192 or size % 32:
        return f"predict_imgsz {size!r:.20} is not a multiple of 32 from 32 to 8192"
    return None


def carried_inference_settings(parent: dict, imgsz: int, parts_crops: bool = True) -> dict:
    """What a model fine-tuned from ``parent`` (its JSON) at ``imgsz`` keeps of the settings
    chosen for it on a tuning set: ``predict_imgsz`` and ``parts_crops_imgsz`` where it trained
    at the parent's size (garments then keep their scale; crops only where it trained on
    crops, ``parts_crops``), so that otherwise it predicts at the size it trained at; and
    ``predict_iou`` and ``predict_flip`` always (how close two garments of a pile lie, and
    that a mirrored shirt is still a shirt, do not change)."""
    kept = {}
    same_size = parent.get("imgsz") == imgsz
    if parent.get("predict_imgsz") and same_size:
        kept["predict_imgsz"] = parent["predict_imgsz"]
    if parts_crop_size(parent) and same_size and parts_crops:
        kept["parts_crops_imgsz"] = parent["parts_crops_imgsz"]
    if parent.get("predict_iou") is not None:
        kept["predict_iou"] = parent["predict_iou"]
    if inference_flip(parent):
        kept["predict_flip"] = True
    return kept


def save_checkpoint(model: MultiTaskModel, path: str | Path, meta: dict | None = None,
                    half: bool = False) -> tuple[Path, Path]:
    """Writes NAME.safetensors then NAME.json, each to a temporary name and renamed.

    ``half`` stores floating tensors as float16 (for shipping); loading turns them back
    into the model's float32. ``meta`` supplies imgsz, parts_convention, data, metrics,
    parent and any extra keys; tasks, scale, head and created come from the model.
    """
    weights_path, json_path = checkpoint_paths(path)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for name, value in model.state_dict().items():
        value = value.detach().to("cpu")
        if half and value.is_floating_point():
            value = value.half()
        tensors[name] = value.contiguous().clone()
    with atomic_path(weights_path) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT})
    meta = dict(meta or {})
    document = {
        "format": FORMAT,
        "tasks": [{**spec.to_json(), "head": model.branch_of(name).head.variant}
                  for name, spec in model.specs.items()],
        "scale": model.scale,
        "head": model.head_variant,
        "shared_geometry": model.shared_geometry,
        "imgsz": meta.pop("imgsz", 640),
        "parts_convention": meta.pop("parts_convention", "visual"),
        "data": meta.pop("data", {}),
        "metrics": meta.pop("metrics", {}),
        "parent": meta.pop("parent", None),
        "created": meta.pop("created", datetime.now(UTC).isoformat(timespec="seconds")),
        "dtype": "float16" if half else "float32",
        **meta,
    }
    # The head on crops is part of the weights, so the JSON says it from the model alone.
    document.pop("state_crops", None)
    head = getattr(model, "state_crops", None)
    if head is not None:
        document["state_crops"] = head.to_json()
    write_json_atomic(json_path, document)
    return weights_path, json_path


def copy_checkpoint(src: str | Path, dst: str | Path, meta: dict | None = None) -> tuple[Path, Path]:
    """Copies the pair ``src`` to ``dst``: the weights, then the JSON (with ``meta`` merged
    in), each atomically. A reader sees the old pair, no pair, or the whole new one."""
    src_weights, src_json = checkpoint_paths(src)
    dst_weights, dst_json = checkpoint_paths(dst)
    dst_weights.parent.mkdir(parents=True, exist_ok=True)
    copy_atomic(src_weights, dst_weights)
    if meta:
        write_json_atomic(dst_json, {**read_json(src_json), **meta})
    else:
        copy_atomic(src_json, dst_json)
    return dst_weights, dst_json


def read_meta(path: str | Path) -> dict:
    """The checkpoint's JSON, checked for the keys a model needs."""
    weights_path, json_path = checkpoint_paths(path)
    return read_meta_file(json_path, weights_path)


def read_meta_file(json_path: Path, weights_path: Path) -> dict:
    """The JSON at ``json_path`` (beside ``weights_path``: safetensors or ONNX), checked
    for the keys a model needs."""
    for needed in (json_path, weights_path):
        if not needed.is_file():
            raise TeelabError(f"checkpoint {needed} not found")
    meta = read_json(json_path)
    if not isinstance(meta, dict):
        raise TeelabError(f"{json_path}: not a teelab checkpoint (not a JSON object)")
    missing = [key for key in ("tasks", "scale", "head") if key not in meta]
    if missing:
        raise TeelabError(f"{json_path}: not a teelab checkpoint (missing {', '.join(missing)})")
    problem = _meta_problem(meta)
    if problem:
        raise TeelabError(f"{json_path}: not a teelab checkpoint ({problem})")
    return meta


def _meta_problem(meta: dict) -> str | None:
    """What is wrong with the keys that build the model, or None: a tampered file must
    fail here, in one line, and not deep inside the model code."""
    tasks = meta["tasks"]
    if not (isinstance(tasks, list) and tasks and all(isinstance(t, dict) for t in tasks)):
        return "tasks is not a list of task objects"
    if not isinstance(meta["scale"], str) or not isinstance(meta["head"], str):
        return "scale and head must be strings"
    imgsz = meta.get("imgsz", 640)
    if type(imgsz) is not int or not 32 <= imgsz <= 8192:
        return f"imgsz {imgsz!r:.20} is not a whole number of pixels from 32 to 8192"
    size = meta.get("predict_imgsz")
    if size is not None:
        problem = inference_size_problem(size)
        if problem:
            return problem
    for key, problem_of in (("predict_iou", iou_problem), ("parts_crops_imgsz", inference_size_problem)):
        if meta.get(key) is not None and problem_of(meta[key]):
            return f"{key}: {problem_of(meta[key])}"
    if meta.get("predict_flip") is not None and type(meta["predict_flip"]) is not bool:
        return f"predict_flip {meta['predict_flip']!r:.20} is not true or false"
    if meta.get("state_crops") is not None and (problem := state_crops_problem(meta["state_crops"])):
        return problem
    try:
        specs = task_specs(meta)
        check_groups(meta.get("shared_geometry", []), {spec.name: spec for spec in specs})
    except TeelabError as exc:
        return str(exc)
    return None


def task_specs(meta: dict) -> list[TaskSpec]:
    try:
        return [TaskSpec.from_json(task) for task in meta["tasks"]]
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise TeelabError(f"checkpoint tasks are malformed: {exc}") from None


def model_from_meta(meta: dict) -> MultiTaskModel:
    """A freshly initialised model of the architecture a checkpoint JSON describes."""
    backbone = build_backbone(meta["scale"])
    specs = task_specs(meta)
    heads = {spec.name: task.get("head", meta["head"])
             for spec, task in zip(specs, meta["tasks"], strict=True)}
    state_crops = build_state_crops_head(meta["state_crops"]) if meta.get("state_crops") else None
    if state_crops is not None and state_crops.in_features != feature_count(backbone.out_channels):
        raise TeelabError(f"state_crops reads {state_crops.in_features} features; a scale "
                          f"{meta['scale']} backbone gives {feature_count(backbone.out_channels)}")
    return MultiTaskModel(backbone, build_branches(specs, backbone.scale, backbone.out_channels,
                                                   heads, meta.get("shared_geometry", [])),
                          state_crops=state_crops)


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu",
                    tasks: list[TaskSpec] | None = None) -> tuple[MultiTaskModel, dict]:
    """Rebuilds the model from NAME.json and loads NAME.safetensors into it.

    ``tasks``, when given, must equal the checkpoint's tasks (names, types, classes and
    keypoint shapes); any difference is named in the :class:`TeelabError`.
    """
    meta = read_meta(path)
    if tasks is not None:
        check_tasks(task_specs(meta), tasks, str(checkpoint_paths(path)[1]))
    model = model_from_meta(meta)
    load_weights(model, path)
    return model.to(device).eval(), meta


def load_weights(model: nn.Module, path: str | Path) -> None:
    """Loads NAME.safetensors into ``model``; every name and shape must match."""
    weights_path, _ = checkpoint_paths(path)
    try:
        tensors = load_file(str(weights_path))
    except (SafetensorError, OSError) as exc:
        raise TeelabError(f"{weights_path}: cannot read weights ({exc})") from None
    check_state_dict(model.state_dict(), tensors, str(weights_path))
    model.load_state_dict(tensors)


def check_state_dict(expected: dict[str, torch.Tensor], found: dict[str, torch.Tensor],
                     source: str) -> None:
    """Raises a TeelabError naming missing, unexpected and mis-shaped tensors."""
    problems = []
    missing = [k for k in expected if k not in found]
    unexpected = [k for k in found if k not in expected]
    shapes = [f"{k} {tuple(found[k].shape)} != {tuple(v.shape)}"
              for k, v in expected.items() if k in found and found[k].shape != v.shape]
    for label, names in (("missing", missing), ("unexpected", unexpected),
                         ("shape mismatch", shapes)):
        if names:
            more = f" (+{len(names) - _LISTED} more)" if len(names) > _LISTED else ""
            problems.append(f"{label}: {', '.join(names[:_LISTED])}{more}")
    if problems:
        raise TeelabError(f"{source} does not fit the model: {'; '.join(problems)}")


def check_tasks(found: list[TaskSpec], expected: list[TaskSpec], source: str) -> None:
    have = {spec.name: spec for spec in found}
    want = {spec.name: spec for spec in expected}
    problems = [f"no task {name}" for name in want if name not in have]
    problems += [f"extra task {name}" for name in have if name not in want]
    for name in want.keys() & have.keys():
        a, b = have[name], want[name]
        for field in ("type", "classes", "kpt_shape"):
            if getattr(a, field) != getattr(b, field):
                problems.append(f"task {name} {field} is {getattr(a, field)}, "
                                f"expected {getattr(b, field)}")
    if problems:
        raise TeelabError(f"{source}: tasks differ: {'; '.join(sorted(problems))}")
