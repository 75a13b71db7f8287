"""Plain read-only views of one image's shapes, labels and stored findings, for the UI, the
consistency checks and the summary. Nothing here talks SQL beyond loading them."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from common.errors import TeelabError
from common.status import Review, Source
from db.models import Image, ModelVersion, Shape
from labeller.catalog import Catalog
from labeller.finding import Finding
from labeller.workspace import Workspace


@dataclass(frozen=True)
class LabelRecord:
    task: str
    class_name: str
    class_index: int
    source: str                  # model | person | import
    status: str                  # proposed | accepted | edited | rejected
    score: float | None
    model_version: str | None
    proposed_class: str | None   # what the model said, where a person changed it
    polygon: list | None         # this task head's own mask, where it differs from the shape
    extra: dict = field(default_factory=dict)  # imported keys teelab keeps for export


@dataclass(frozen=True)
class ShapeRecord:
    id: int
    task: str
    polygon: list
    parent_id: int | None
    layer_order: int | None
    source: str
    status: str
    score: float | None
    model_version: str | None
    model_polygon: list | None
    area: float
    bbox: tuple[float, float, float, float]
    labels: dict[str, LabelRecord] = field(default_factory=dict)
    # A keypoints task's points (COCO's flat [x, y, v, ...]); None for polygon shapes.
    keypoints: list | None = None
    model_keypoints: list | None = None
    amodal_polygon: list | None = None  # the full outline, where known (polygon: visible)

    @property
    def rejected(self) -> bool:
        return self.status == Review.REJECTED

    def label(self, task: str) -> LabelRecord | None:
        """The task's label unless a person rejected it."""
        label = self.labels.get(task)
        return None if label is None or label.status == Review.REJECTED else label

    def class_of(self, task: str) -> str | None:
        label = self.label(task)
        return label.class_name if label else None

    @property
    def touched_by_person(self) -> bool:
        return (self.source != Source.MODEL or self.status in Review.BY_PERSON
                or any(label.status in Review.BY_PERSON for label in self.labels.values()))


@dataclass(frozen=True)
class ImageRecord:
    id: int
    file_name: str
    media_name: str
    width: int
    height: int
    split: str | None
    status: str
    version: int
    locked_by: str | None
    locked_until: datetime | None
    model_version: str | None
    labelled: dict[str, bool]
    shapes: list[ShapeRecord]
    error_count: int
    findings: list[Finding]      # as the last write computed them (labeller.summary)

    def shape(self, shape_id: int) -> ShapeRecord:
        for shape in self.shapes:
            if shape.id == shape_id:
                return shape
        raise TeelabError(f"image {self.id} has no shape {shape_id}")


def model_version_names(session: Session) -> dict[int, str]:
    return dict(session.execute(select(ModelVersion.id, ModelVersion.name)).all())


def shape_records(shapes: list[Shape], catalog: Catalog,
                  versions: dict[int, str]) -> list[ShapeRecord]:
    records = []
    for shape in sorted(shapes, key=lambda s: s.id):
        labels = {}
        for label in shape.labels:
            task, name, index = catalog.classes[label.class_id]
            proposed = (catalog.class_name(label.proposed_class_id)
                        if label.proposed_class_id and label.proposed_class_id != label.class_id
                        else None)
            labels[task] = LabelRecord(
                task=task, class_name=name, class_index=index, source=label.source,
                status=label.status, score=label.score,
                model_version=versions.get(label.model_version_id), proposed_class=proposed,
                polygon=label.polygon, extra=dict(label.extra or {}))
        records.append(ShapeRecord(
            id=shape.id, task=catalog.task_names[shape.task_id], polygon=shape.polygon,
            parent_id=shape.parent_id, layer_order=shape.layer_order, source=shape.source,
            status=shape.status, score=shape.score,
            model_version=versions.get(shape.model_version_id),
            model_polygon=shape.model_polygon, area=shape.area,
            bbox=(shape.bbox_x, shape.bbox_y, shape.bbox_w, shape.bbox_h), labels=labels,
            keypoints=shape.keypoints, model_keypoints=shape.model_keypoints,
            amodal_polygon=shape.amodal_polygon))
    return records


def load_shapes(session: Session, image_id: int) -> list[Shape]:
    return list(session.scalars(select(Shape).where(Shape.image_id == image_id)
                                .options(selectinload(Shape.labels))))


def image_record(session: Session, catalog: Catalog, image: Image) -> ImageRecord:
    versions = model_version_names(session)
    return ImageRecord(
        id=image.id, file_name=image.file_name, media_name=image.media_name,
        width=image.width, height=image.height, split=image.split, status=image.status,
        version=image.version, locked_by=image.locked_by, locked_until=image.locked_until,
        model_version=versions.get(image.model_version_id),
        labelled={catalog.task_names[s.task_id]: s.labelled for s in image.task_states},
        shapes=shape_records(load_shapes(session, image.id), catalog, versions),
        error_count=image.error_count,
        findings=[Finding.from_json(stored) for stored in image.findings or []])


def load_image(ws: Workspace, image_id: int) -> ImageRecord:
    """One image with every shape and label (rejected ones included, marked so)."""
    with ws.session() as session:
        image = session.get(Image, image_id)
        if image is None:
            raise TeelabError(f"no image {image_id} in the store")
        return image_record(session, ws.catalog, image)


def image_ids(ws: Workspace) -> list[int]:
    with ws.session() as session:
        return list(session.scalars(select(Image.id).order_by(Image.id)))
