"""The audit log: what every change did, as the changed shapes before and after.

A snapshot is plain JSON: ``{"shapes": {id: shape or null}, "image": {...}}``. Undo
restores a row's ``before``, redo its ``after``; both are new rows, so the log only grows.
Every change to an image's shapes goes through :func:`audited_change`, the one place that
takes the snapshots, refreshes the image's summary and writes the row.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from common.clock import utcnow
from db.models import AuditEntry, Image, ImageTask, Label, Shape
from labeller.records import load_shapes
from labeller.summary import refresh_image
from labeller.workspace import Workspace

SHAPE_FIELDS = ("task_id", "parent_id", "polygon", "bbox_x", "bbox_y", "bbox_w", "bbox_h",
                "area", "layer_order", "source", "status", "model_version_id", "score",
                "model_polygon", "created_by", "keypoints", "model_keypoints", "amodal_polygon")
LABEL_FIELDS = ("id", "task_id", "class_id", "source", "status", "model_version_id", "score",
                "proposed_class_id", "polygon", "updated_by", "extra")
# How far back undo and redo look in one user's history.
HISTORY = 2000
# Pre-annotation writes its audit rows as this prefix and the model version's name.
MODEL_USER_PREFIX = "model:"


def model_user(version_name: str) -> str:
    return f"{MODEL_USER_PREFIX}{version_name}"


def shape_snapshot(shape: Shape) -> dict:
    data = {name: getattr(shape, name) for name in SHAPE_FIELDS}
    data["created_at"] = shape.created_at.isoformat()
    data["labels"] = sorted(({name: getattr(label, name) for name in LABEL_FIELDS}
                             for label in shape.labels), key=lambda item: item["id"])
    return data


def image_snapshot(session: Session, image: Image) -> dict:
    """Every shape of the image and its review state."""
    states = session.scalars(select(ImageTask).where(ImageTask.image_id == image.id))
    return {"shapes": {str(s.id): shape_snapshot(s) for s in load_shapes(session, image.id)},
            "image": {"status": image.status,
                      "labelled": {str(s.task_id): s.labelled for s in states}}}


def diff(before: dict, after: dict) -> tuple[dict, dict]:
    """Only what changed: shapes that differ (None where absent) and the image state."""
    ids = sorted(set(before["shapes"]) | set(after["shapes"]), key=int)
    changed = [i for i in ids if before["shapes"].get(i) != after["shapes"].get(i)]
    old = {"shapes": {i: before["shapes"].get(i) for i in changed}}
    new = {"shapes": {i: after["shapes"].get(i) for i in changed}}
    if before["image"] != after["image"]:
        old["image"], new["image"] = before["image"], after["image"]
    return old, new


def restore(session: Session, image: Image, state: dict) -> None:
    """Makes the image's shapes and review state look as ``state`` says."""
    shapes = {int(k): v for k, v in state["shapes"].items()}
    gone = [i for i, v in shapes.items() if v is None]
    # Children first, so a cascade from a parent never deletes a row twice.
    existing = {s.id: s for s in session.scalars(select(Shape).where(Shape.id.in_(list(shapes))))}
    # A part that comes back to a garment first leaves the one about to go (a split's
    # piece, say), or the database's cascade would take it along.
    for shape_id, shape in existing.items():
        if shapes[shape_id] is not None and shape.parent_id in gone:
            shape.parent_id = None
    session.flush()
    for shape_id in sorted(gone, key=lambda i: existing[i].parent_id is None if i in existing
                           else True):
        if shape_id in existing:
            session.delete(existing[shape_id])
            session.flush()
    present = {i: v for i, v in shapes.items() if v is not None}
    # Parents first, so a restored part finds its garment.
    for shape_id in sorted(present, key=lambda i: present[i]["parent_id"] in present):
        data = present[shape_id]
        shape = existing.get(shape_id)
        if shape is None:
            shape = Shape(id=shape_id, image_id=image.id,
                          created_at=datetime.fromisoformat(data["created_at"]))
            session.add(shape)
        for name in SHAPE_FIELDS:  # a row written before a field existed has none of it
            setattr(shape, name, data.get(name))
        shape.updated_at = utcnow()
        session.flush()
        session.execute(delete(Label).where(Label.shape_id == shape_id)
                        .execution_options(synchronize_session=False))
        session.expire(shape, ["labels"])
        for item in data["labels"]:
            session.add(Label(shape_id=shape_id, updated_at=utcnow(), **item))
        session.flush()
    if "image" in state:
        image.status = state["image"]["status"]
        labelled = {int(k): v for k, v in state["image"]["labelled"].items()}
        rows = {s.task_id: s for s in session.scalars(
            select(ImageTask).where(ImageTask.image_id == image.id))}
        for task_id, row in rows.items():
            if task_id not in labelled:
                session.delete(row)
        for task_id, value in labelled.items():
            if task_id in rows:
                rows[task_id].labelled = value
            else:
                session.add(ImageTask(image_id=image.id, task_id=task_id, labelled=value))
        session.flush()
        session.expire(image, ["task_states"])


def record(session: Session, user: str, action: str, image: Image, version_before: int,
           before: dict, after: dict, target_id: int | None = None) -> AuditEntry:
    entry = AuditEntry(at=utcnow(), user=user, action=action, image_id=image.id,
                       target_id=target_id, version_before=version_before,
                       version_after=image.version, before=before, after=after)
    session.add(entry)
    session.flush()
    return entry


@dataclass
class AuditedChange:
    """What :func:`audited_change` saw: the snapshot before, the changed part of it before
    and after (``old``, ``new``) and the audit row written."""

    before: dict
    old: dict | None = None
    new: dict | None = None
    entry: AuditEntry | None = None


@contextmanager
def audited_change(session: Session, ws: Workspace, image: Image, user: str, action: str,
                   target_id: int | None = None) -> Iterator[AuditedChange]:
    """Snapshots ``image``, lets the caller change it inside the block, then diffs, refreshes
    the image's summary columns and records one audit row. The caller has claimed the image
    already (its version is one past the version the change started from)."""
    version_before = image.version - 1
    change = AuditedChange(image_snapshot(session, image))
    yield change
    session.flush()
    session.expire(image, ["shapes", "task_states"])
    change.old, change.new = diff(change.before, image_snapshot(session, image))
    refresh_image(session, ws, image)
    change.entry = record(session, user, action, image, version_before, change.old, change.new,
                          target_id=target_id)


@dataclass
class _Step:
    target: int     # the audit id of the edit
    image: int | None
    expected: int   # the image version that must still hold for the step to be reverted
    prior: int      # the version the image had just before that


def stacks(session: Session, user: str) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """``user``'s undo and redo stacks, replayed from the log: lists of ``(audit id of the
    edit, image version the image must still be at)``.

    Undoing an edit leaves the image as the edit before it left it, so that one stays
    undoable, unless someone else changed the image in between (its version then no
    longer follows on), in which case undo refuses rather than overwrite their work.
    """
    rows = session.execute(
        select(AuditEntry.id, AuditEntry.action, AuditEntry.target_id, AuditEntry.image_id,
               AuditEntry.version_before, AuditEntry.version_after)
        .where(AuditEntry.user == user).order_by(AuditEntry.id.desc()).limit(HISTORY)).all()
    done: list[_Step] = []
    undone: list[_Step] = []
    for row_id, action, target, image, before, after in reversed(rows):
        if action in ("undo", "redo"):
            source, dest = (done, undone) if action == "undo" else (undone, done)
            step = next((s for s in reversed(source) if s.target == target), None)
            if step is None:
                continue
            source.remove(step)
            if source and source[-1].image == image and source[-1].expected == step.prior:
                source[-1].expected = after
            dest.append(_Step(target, image, after, before))
        else:
            done.append(_Step(row_id, image, after, before))
            undone.clear()
    return ([(s.target, s.expected) for s in done], [(s.target, s.expected) for s in undone])
