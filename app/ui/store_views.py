"""Reads the store through the labeller and turns its records into :mod:`app.ui.views`.

The UI never touches the database itself: reads go through ``labeller.records`` (whose
image records carry the consistency findings their last write computed) and
``labeller.queue``; every change goes through
``labeller.edits`` (see :mod:`app.ui.session`).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from app.ui.imaging import Display, display_copy
from app.ui.views import FindingView, GraspView, ImageView, LabelView, ShapeView
from common.status import Review
from labeller import layers, records
from labeller.media import read_bgr
from labeller.workspace import Workspace

PIXEL_CACHE_IMAGES = 12


@dataclass(frozen=True)
class TaskLayout:
    """The schema as the UI needs it."""

    classes: dict[str, tuple[str, ...]]  # task -> classes, in schema order
    shape_tasks: dict[str, tuple[str, ...]]  # owning task -> tasks that label its shapes
    garment_task: str | None
    layer_task: str | None
    parts_task: str | None

    @classmethod
    def of(cls, ws: Workspace) -> TaskLayout:
        schema = ws.schema
        shape_tasks: dict[str, list[str]] = {}
        for task in schema.tasks:
            shape_tasks.setdefault(task.name if task.owns_shapes else task.shapes, []).append(
                task.name)
        role = lambda t: t.name if t else None  # noqa: E731
        return cls(classes={t.name: tuple(t.classes) for t in schema.tasks},
                   shape_tasks={k: tuple(v) for k, v in shape_tasks.items()},
                   garment_task=role(schema.garment_task), layer_task=role(schema.layer_task),
                   parts_task=role(schema.parts_task))

    @property
    def view_tasks(self) -> list[str]:
        return list(self.classes)

    def owner(self, task: str) -> str | None:
        return next((o for o, tasks in self.shape_tasks.items() if task in tasks), None)


class PixelCache:
    """Decoded photos by media name, shared by every client; the last few stay in memory,
    at the size the browser gets (a 100 MP photo is kept at 4096 px, not 300 MB)."""

    def __init__(self, ws: Workspace, size: int = PIXEL_CACHE_IMAGES) -> None:
        self.ws, self.size = ws, size
        self._lock = threading.Lock()
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()

    def rgb(self, media_name: str) -> np.ndarray:
        with self._lock:
            if media_name in self._cache:
                self._cache.move_to_end(media_name)
                return self._cache[media_name]
        # The name comes from the store, never from a browser.
        full = read_bgr(self.ws.media_dir / media_name)
        display = Display.for_image(full.shape[1], full.shape[0])
        pixels = cv2.cvtColor(display_copy(full, display), cv2.COLOR_BGR2RGB)
        with self._lock:
            self._cache[media_name] = pixels
            while len(self._cache) > self.size:
                self._cache.popitem(last=False)
        return pixels


def _rings(polygon: Sequence[Sequence[float]]) -> list[np.ndarray]:
    return [np.asarray(ring, dtype=np.float64).reshape(-1, 2) for ring in polygon if len(ring) >= 6]


def _label(record: records.LabelRecord) -> LabelView:
    return LabelView(task=record.task, class_name=record.class_name, score=record.score,
                     source=record.source, status=record.status,
                     model_version=record.model_version)


def pile_top_first(shapes: Sequence[records.ShapeRecord], layer_task: str | None) -> list[int]:
    """Garment ids from the top of the pile down (:func:`labeller.layers.top_first`)."""
    return layers.top_first([(s.id, s.layer_order, s.class_of(layer_task) if layer_task else None)
                             for s in shapes])


def grasp_views(shapes: Sequence[records.ShapeRecord], task: str) -> list[GraspView]:
    """The live grasp proposals (keypoints shapes of ``task``) among ``shapes``."""
    views = []
    for shape in shapes:
        label = shape.labels.get(task)
        if shape.keypoints is None or shape.rejected or label is None or label.status == Review.REJECTED:
            continue
        views.append(GraspView(shape_id=shape.id, action=label.class_name,
                               points=np.asarray(shape.keypoints, np.float64).reshape(-1, 3)[:, :2],
                               garment_id=shape.parent_id, score=label.score, status=label.status,
                               moved=shape.model_keypoints is not None,
                               rule=str(label.extra.get("rule", ""))))
    return views


def image_view(ws: Workspace, layout: TaskLayout, pixels: PixelCache, image_id: int) -> ImageView:
    record = records.load_image(ws, image_id)
    live = [s for s in record.shapes if not s.rejected and s.keypoints is None]
    garments = [s for s in live if s.task == layout.garment_task]
    rank = {shape_id: i for i, shape_id in enumerate(pile_top_first(garments, layout.layer_task))}
    shapes = [ShapeView(shape_id=s.id, task=s.task, rings=_rings(s.polygon),
                        labels={t: _label(lb) for t, lb in s.labels.items()},
                        parent_id=s.parent_id, order=len(rank) - rank.get(s.id, len(rank)))
              for s in live]
    findings = [FindingView(f.kind, f.shape_ids, f.message) for f in record.findings]
    return ImageView(image_id=record.id, version=record.version, file_name=record.file_name,
                     width=record.width, height=record.height, split=record.split or "none",
                     status=record.status, pixels=pixels.rgb(record.media_name),
                     shapes=shapes, findings=findings,
                     grasps=grasp_views(record.shapes, ws.grasp_task.name))
