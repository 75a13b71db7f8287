"""Grasp points in an export: ``grasp.json``, COCO keypoints with one category per action
(the same shape ``teelab synth`` writes as ground truth, so ``teelab eval`` reads either).

An annotation is one grasp: ``keypoints`` ``[x, y, v, ...]`` as stored (moved points
included), ``garment_id`` the exported garment it grasps, whose box and area it carries
(COCO's keypoint scale), the garment's ``state``, and for a model's grasp its ``score``
and ``rule``. A grasp is written only where its garment is.
"""

from __future__ import annotations

from common.status import Review, Source
from labeller.grasp import grasp_categories
from labeller.records import ShapeRecord
from labeller.workspace import Workspace


def grasp_annotations(ws: Workspace, shapes: list[ShapeRecord], garments: dict[int, dict],
                      reviewed_only: bool, report, open_tasks: set[str] | None = None) -> list[dict]:
    """The image's grasp annotations (``image_id`` filled in by the caller). ``garments``:
    the garment annotations written for this image, by id. ``open_tasks`` receives the
    grasp task where a proposal is left out because nobody reviewed it."""
    task = ws.grasp_task.name
    garment_task = ws.schema.garment_task.name if ws.schema.garment_task else None
    by_id = {s.id: s for s in shapes}
    result = []
    for shape in shapes:
        label = shape.labels.get(task)
        if shape.task != task or shape.keypoints is None or label is None:
            continue
        keep = label.status in Review.BY_PERSON if reviewed_only else label.status != Review.REJECTED
        if shape.rejected or not keep:
            report.left_out[f"{task}: {label.status}"] += 1
            if label.status == Review.PROPOSED and open_tasks is not None:
                open_tasks.add(task)
            continue
        garment = garments.get(shape.parent_id)
        if garment is None:
            report.left_out[f"{task}: its garment is not exported"] += 1
            continue
        ann = {"id": shape.id, "category_id": label.class_index + 1, "garment_id": shape.parent_id,
               "keypoints": [round(float(v), 2) for v in shape.keypoints],
               "num_keypoints": sum(1 for v in shape.keypoints[2::3] if v > 0),
               "bbox": garment["bbox"], "area": garment["area"], "iscrowd": 0}
        parent = by_id.get(shape.parent_id)
        state = parent.class_of(garment_task) if parent is not None and garment_task else None
        if state is not None:
            ann["state"] = state
        if label.source == Source.MODEL and label.score is not None:
            ann["score"] = round(label.score, 4)
        if label.status == Review.PROPOSED and label.model_version:
            ann["model_version"] = label.model_version
        ann.update({k: v for k, v in label.extra.items() if k not in ann})
        result.append(ann)
    return result


def grasp_document_categories(ws: Workspace) -> list[dict]:
    """The store's grasp classes as COCO keypoint categories (ids are class index + 1)."""
    return grasp_categories(ws.grasp_profile, ws.grasp_task.classes)
