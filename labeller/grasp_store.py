"""Grasp points in the store: the pre-annotation step that turns a model's proposals of one
image into grasp proposals, and the keypoints shapes that hold them.

A grasp is a shape of the workspace's ``grasp`` task (kind ``keypoints``, one class per
action of the grasp profile): its points as COCO keypoints ``[x, y, 2, ...]`` (each lies
on the garment's visible region), the score the rules gave it, the rule that made it
(``Label.extra["rule"]``) and, as its parent, the garment proposal it was built from. It is
reviewed like any proposal (accept, reject, move a point) and exported as COCO keypoints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.status import Review, Source
from db.models import Image, Shape
from labeller import geometry
from labeller.grasp import MaskInstance, garments_from_predictions, propose
from labeller.shapes import new_keypoints_shape, new_label
from labeller.workspace import Workspace

# Visibility of a proposed point, COCO's "labelled and visible": the rules only place
# points on a garment's visible region.
VISIBLE = 2
# A grasp hangs under the stored garment whose mask matches the one it was built from.
GARMENT_MATCH_IOU = 0.5


@dataclass
class GraspCandidate:
    """One grasp the rules propose for one image, before it is stored."""

    action: str
    points: list[tuple[float, float]]
    score: float
    rule: str
    garment_mask: np.ndarray  # (H, W) bool: the model's mask of the garment it grasps

    @property
    def keypoints(self) -> list[float]:
        return [v for x, y in self.points for v in (round(x, 2), round(y, 2), VISIBLE)]


def grasp_candidates(ws: Workspace, proposals: Sequence, height: int, width: int) -> list[GraspCandidate]:
    """Every action's grasp proposals for one image, from the image's model proposals
    (``labeller.preannotate.Proposal``: task, class index, score, rings, mask or None).
    The rules read the schema's garment, layer and parts tasks by their role."""
    schema = ws.schema
    roles = {t.name: role for t, role in ((schema.garment_task, "state"), (schema.layer_task, "layer"),
                                          (schema.parts_task, "parts")) if t is not None}
    if "state" not in roles.values():
        return []
    per_task: dict[str, list[MaskInstance]] = {}
    for item in proposals:
        role = roles.get(item.task)
        if role is None:
            continue
        mask = item.mask if item.mask is not None else geometry.rasterize(item.rings, height, width)
        x, y, w, h = geometry.bbox(item.rings)
        per_task.setdefault(role, []).append(MaskInstance(
            schema.task(item.task).classes[item.class_index], float(item.score), (x, y, x + w, y + h), mask))
    profile = ws.grasp_profile
    garments = garments_from_predictions(per_task, min_score=profile.min_garment_score)
    masks = {g.id: g.mask for g in garments}
    return [GraspCandidate(action, p.points, p.score, p.rule, masks[p.garment_id])
            for action in profile.names for p in propose(garments, profile, action)]


def _garment_mask(shape: Shape, regions: dict, height: int, width: int) -> np.ndarray:
    rings, mask = regions.get(shape.id, (shape.polygon, None))
    return mask if mask is not None else geometry.rasterize(rings, height, width)


def add_grasps(ws: Workspace, image: Image, version_id: int, proposals: Sequence, kept: Sequence[Shape],
               new_by_task: dict[str, list[Shape]], regions: dict, report) -> None:
    """Pre-annotation's grasp step: the rules run on ``proposals`` (the image's model
    proposals) and each grasp is stored as a proposal of model ``version_id`` under the
    live garment (a ``kept`` reviewed one or a new one) whose mask it was built from. An
    action a person already reviewed on that garment (a grasp in ``kept``) is not proposed
    again. ``regions``: shape id -> (rings, mask or None), as pre-annotation keeps them."""
    garment_task = ws.schema.garment_task
    if garment_task is None:
        return
    garment_id = ws.catalog.task_ids[garment_task.name]
    garments = [s for s in kept if s.task_id == garment_id and s.status != Review.REJECTED]
    garments += new_by_task.get(garment_task.name, [])
    candidates = grasp_candidates(ws, proposals, image.height, image.width) if garments else []
    task_id = ws.catalog.task_ids[ws.grasp_task.name]
    reviewed = {(s.parent_id, s.labels[0].class_id) for s in kept if s.task_id == task_id and s.labels}
    masks = {s.id: _garment_mask(s, regions, image.height, image.width) for s in garments}
    for candidate in candidates:
        iou, parent_id = max(((geometry.mask_iou(candidate.garment_mask, masks[s.id]), s.id)
                              for s in garments), default=(0.0, None))
        if parent_id is None or iou < GARMENT_MATCH_IOU:
            report.dropped[f"{ws.grasp_task.name}: its garment was not stored"] += 1
            continue
        class_id = ws.catalog.class_id(ws.grasp_task.name, candidate.action)
        if (parent_id, class_id) in reviewed:
            report.dropped[f"{ws.grasp_task.name}: a person reviewed that grasp"] += 1
            continue
        shape = new_keypoints_shape(image, task_id, candidate.keypoints, source=Source.MODEL, status=Review.PROPOSED,
                                    parent_id=parent_id, model_version_id=version_id, score=candidate.score)
        new_label(shape, task_id, class_id, source=Source.MODEL, status=Review.PROPOSED, model_version_id=version_id,
                  score=candidate.score, extra={"rule": candidate.rule})
        report.proposals[ws.grasp_task.name] += 1
