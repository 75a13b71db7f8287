"""Making and changing shape and label rows, shared by import, edits and pre-annotation."""

from __future__ import annotations

from common.clock import utcnow
from db.models import Image, Label, Shape
from labeller import geometry


def set_polygon(shape: Shape, rings: geometry.Rings, image: Image) -> None:
    shape.polygon = rings
    shape.bbox_x, shape.bbox_y, shape.bbox_w, shape.bbox_h = geometry.bbox(rings)
    shape.area = geometry.area(rings, image.width, image.height)
    shape.updated_at = utcnow()


def new_shape(image: Image, task_id: int, rings: geometry.Rings, *, source: str, status: str,
              user: str | None = None, parent_id: int | None = None,
              model_version_id: int | None = None, score: float | None = None,
              layer_order: int | None = None) -> Shape:
    """A shape added to ``image.shapes`` (the caller's session flushes it)."""
    now = utcnow()
    shape = Shape(task_id=task_id, parent_id=parent_id, source=source, status=status,
                  model_version_id=model_version_id, score=score, layer_order=layer_order,
                  created_by=user, created_at=now, updated_at=now, labels=[])
    set_polygon(shape, rings, image)
    image.shapes.append(shape)
    return shape


def set_keypoints(shape: Shape, keypoints: list[float]) -> None:
    """A keypoints shape's points (COCO's flat ``[x, y, v, ...]``): its box is theirs, its
    polygon empty and its area 0, so no mask code ever mistakes it for cloth."""
    xs, ys = keypoints[0::3], keypoints[1::3]
    shape.keypoints = list(keypoints)
    shape.polygon = []
    shape.bbox_x, shape.bbox_y = min(xs), min(ys)
    shape.bbox_w, shape.bbox_h = max(xs) - min(xs), max(ys) - min(ys)
    shape.area = 0.0
    shape.updated_at = utcnow()


def new_keypoints_shape(image: Image, task_id: int, keypoints: list[float], *, source: str,
                        status: str, parent_id: int | None, model_version_id: int | None = None,
                        score: float | None = None, user: str | None = None) -> Shape:
    """A shape of a keypoints task (a grasp) under its garment ``parent_id``."""
    now = utcnow()
    shape = Shape(task_id=task_id, parent_id=parent_id, source=source, status=status,
                  model_version_id=model_version_id, score=score, created_by=user,
                  created_at=now, updated_at=now, labels=[])
    set_keypoints(shape, keypoints)
    image.shapes.append(shape)
    return shape


def new_label(shape: Shape, task_id: int, class_id: int, *, source: str, status: str,
              user: str | None = None, model_version_id: int | None = None,
              score: float | None = None, polygon: geometry.Rings | None = None,
              extra: dict | None = None) -> Label:
    label = Label(task_id=task_id, class_id=class_id, source=source, status=status,
                  model_version_id=model_version_id, score=score, polygon=polygon,
                  updated_by=user, updated_at=utcnow(), extra=extra or {})
    shape.labels.append(label)
    return label
