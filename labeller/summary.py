"""The per-image summary columns that the review queue reads.

Every change to an image (import, edit, undo, pre-annotation) calls :func:`refresh_image`
in its own transaction, so the queue never aggregates shapes at read time, and opening an
image reads its consistency findings instead of checking its shapes again.
Bump ``SUMMARY_VERSION`` when the rules change: :func:`refresh_stale_summaries` (which
:func:`labeller.opening.open_workspace` calls) recomputes the rows older rules wrote.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from db.models import Image

if TYPE_CHECKING:
    from labeller.records import ShapeRecord
    from labeller.workspace import Workspace

# Every Workspace.open reads SUMMARY_VERSION, so the rules' own imports (geometry: OpenCV,
# pycocotools; consistency; records; tqdm) wait until a summary is really computed.

SUMMARY_VERSION = 2  # 2: the findings themselves are kept, not only their count
# A person's polygon that overlaps the model's by less than this is a disagreement.
EDITED_IOU_MIN = 0.75
BATCH = 500


def disagreements(shapes: Sequence[ShapeRecord], model_ran: bool) -> int:
    """Places where a person and the model disagree: a rejected proposal (spurious), a
    shape a person added where the model ran (missing), a changed class, a redrawn polygon."""
    from labeller import geometry

    count = 0
    for shape in shapes:
        if shape.source == "model" and shape.status == "rejected":
            count += 1
            continue
        if shape.source == "person" and model_ran:
            count += 1
        if shape.model_polygon is not None and not shape.rejected:
            if geometry.iou(shape.model_polygon, shape.polygon) < EDITED_IOU_MIN:
                count += 1
        if shape.model_keypoints is not None and not shape.rejected:
            count += 1  # a person moved a grasp point
        for label in shape.labels.values():
            if label.source == "model" and label.status == "rejected" and not shape.rejected:
                count += 1
            elif label.status == "edited" and label.proposed_class is not None:
                count += 1
    return count


def refresh_image(session: Session, ws: Workspace, image: Image,
                  shapes: Sequence[ShapeRecord] | None = None) -> None:
    """Recomputes ``image``'s summary columns from its shapes (loaded unless given)."""
    from labeller.consistency import find_issues
    from labeller.records import load_shapes, model_version_names, shape_records

    if shapes is None:
        shapes = shape_records(load_shapes(session, image.id), ws.catalog,
                               model_version_names(session))
    schema = ws.schema
    # Grasp points (keypoints shapes) are derived from the garments: they count as
    # disagreements where a person changed them, but not as shapes or as uncertainty.
    live = [s for s in shapes if not s.rejected and s.keypoints is None]
    proposed = [label for s in live for label in s.labels.values()
                if label.status == "proposed" and label.source == "model"]
    layer = schema.layer_task.name if schema.layer_task else None
    parts = schema.parts_task
    parts_labelled = bool(parts) and any(
        state.labelled and ws.catalog.task_names[state.task_id] == parts.name
        for state in image.task_states)
    findings = find_issues(list(shapes), schema, parts_labelled=parts_labelled)
    image.n_shapes = len(live)
    image.n_proposed = len(proposed)
    image.uncertainty = max((1.0 - (label.score or 0.0) for label in proposed), default=0.0)
    image.n_occluded = sum(1 for s in live if layer and s.class_of(layer) == "occluded")
    image.n_disagreements = disagreements(shapes, image.model_version_id is not None)
    image.n_findings = len(findings)
    image.findings = [finding.to_json() for finding in findings]
    image.error_count = image.n_disagreements + image.n_findings
    image.summary_version = SUMMARY_VERSION


def refresh_summaries(ws: Workspace, image_ids: Sequence[int]) -> None:
    """Recomputes the summaries of many images, one transaction per batch."""
    from tqdm import tqdm

    ids = list(image_ids)
    with tqdm(total=len(ids), desc="image summaries", unit="img", leave=False,
              disable=None) as bar:
        for start in range(0, len(ids), BATCH):
            chunk = ids[start:start + BATCH]
            with ws.write() as session:
                images = session.scalars(select(Image).where(Image.id.in_(chunk))
                                         .options(selectinload(Image.task_states)))
                for image in images:
                    refresh_image(session, ws, image)
            bar.update(len(chunk))


def refresh_stale_summaries(ws: Workspace) -> int:
    """Recomputes the summaries that an older version of the rules wrote; returns how many."""
    with ws.session() as session:
        stale = list(session.scalars(select(Image.id).where(
            Image.summary_version < SUMMARY_VERSION)))
    if stale:
        refresh_summaries(ws, stale)
    return len(stale)
