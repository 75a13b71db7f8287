"""The store's tables as SQLAlchemy 2.0 typed models. Columns and relations only: the rules
that fill them (edits, summaries, the queue) live in :mod:`labeller`.

Polygons are COCO-style lists of rings, each ring a flat ``[x1, y1, x2, y2, ...]`` list in
original image pixels. Times are naive UTC.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Float, ForeignKey, Index, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from common.status import ImageStatus, Review, RunStatus, VersionStatus

SHORT = 32
NAME = 255
PATH = 1024
# An image's queue rank before any ranking pass placed it: after every ranked image.
RANK_LAST = 2**31 - 1


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class Task(Base):
    """A task of the label schema (``state``, ``layer``, ``parts`` or one a workspace adds)."""

    __tablename__ = "tasks"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(SHORT * 2), unique=True)
    type: Mapped[str] = mapped_column(String(SHORT))
    # "own": the task has shapes of its own; otherwise the name of the task whose shapes it labels.
    shapes: Mapped[str] = mapped_column(String(SHORT * 2), default="own")
    # The task whose shapes are parents of this task's shapes (parts -> state), if any.
    parent_task: Mapped[str | None] = mapped_column(String(SHORT * 2))
    # Classes of the labelled task that this task never labels (layer skips table).
    excludes: Mapped[list[Any]] = mapped_column(default=list)
    position: Mapped[int] = mapped_column(default=0)

    classes: Mapped[list[TaskClass]] = relationship(
        back_populates="task", order_by="TaskClass.index", cascade="all, delete-orphan")


class TaskClass(Base):
    """One class of a task; ``index`` is the 0-based model class, COCO id is ``index + 1``."""

    __tablename__ = "classes"
    __table_args__ = (UniqueConstraint("task_id", "index"), UniqueConstraint("task_id", "name"))

    id: Mapped[int] = mapped_column(primary_key=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("tasks.id", ondelete="CASCADE"))
    index: Mapped[int]
    name: Mapped[str] = mapped_column(String(SHORT * 2))

    task: Mapped[Task] = relationship(back_populates="classes")


class ModelVersion(Base):
    """A checkpoint known to the workspace: training/candidate/active/rejected."""

    __tablename__ = "model_versions"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME), unique=True)
    checkpoint: Mapped[str | None] = mapped_column(String(PATH))
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    status: Mapped[str] = mapped_column(String(SHORT), default=VersionStatus.CANDIDATE)
    metrics: Mapped[dict[str, Any]] = mapped_column(default=dict)
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime]


class TrainingRun(Base):
    """One retrain job: its status, live progress and, when it failed, why."""

    __tablename__ = "training_runs"

    id: Mapped[int] = mapped_column(primary_key=True)
    status: Mapped[str] = mapped_column(String(SHORT), default=RunStatus.QUEUED)
    base_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    result_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    run_dir: Mapped[str | None] = mapped_column(String(PATH))
    pid: Mapped[int | None]
    progress: Mapped[dict[str, Any]] = mapped_column(default=dict)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime]
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]


class Image(Base):
    """An imported image. The columns after ``created_at`` are a per-image summary that the
    labeller keeps up to date in the same transaction as every change, so that the review
    queue reads one indexed row instead of aggregating shapes."""

    __tablename__ = "images"

    id: Mapped[int] = mapped_column(primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    file_name: Mapped[str] = mapped_column(String(PATH))
    media_name: Mapped[str] = mapped_column(String(NAME))
    width: Mapped[int]
    height: Mapped[int]
    size_bytes: Mapped[int]
    split: Mapped[str | None] = mapped_column(String(SHORT))
    status: Mapped[str] = mapped_column(String(SHORT), default=ImageStatus.UNREVIEWED)
    # Bumped by every change; an edit names the version it was made on.
    version: Mapped[int] = mapped_column(default=0)
    locked_by: Mapped[str | None] = mapped_column(String(NAME))
    locked_until: Mapped[datetime | None]
    # The model version whose proposals the image holds, if any.
    model_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    created_at: Mapped[datetime]

    n_shapes: Mapped[int] = mapped_column(default=0)
    n_proposed: Mapped[int] = mapped_column(default=0)
    n_occluded: Mapped[int] = mapped_column(default=0)
    uncertainty: Mapped[float] = mapped_column(Float, default=0.0)
    n_disagreements: Mapped[int] = mapped_column(default=0)
    n_findings: Mapped[int] = mapped_column(default=0)
    # The findings themselves: [{"kind", "shape_ids", "message"}], computed with the rest.
    findings: Mapped[list[Any]] = mapped_column(default=list)
    error_count: Mapped[int] = mapped_column(default=0)
    summary_version: Mapped[int] = mapped_column(default=0)
    # Set by whoever builds the workspace (the demo: its best photo first); not a summary.
    priority: Mapped[int] = mapped_column(default=0)
    # Written when the image is pre-annotated, for the learning queue orders: how unsure
    # the model was of it (0..1), and its place in the ``diverse`` and ``mix`` orders
    # (RANK_LAST until a ranking pass placed it).
    doubt: Mapped[float] = mapped_column(Float, default=0.0)
    diverse_rank: Mapped[int] = mapped_column(default=RANK_LAST)
    mix_rank: Mapped[int] = mapped_column(default=RANK_LAST)

    shapes: Mapped[list[Shape]] = relationship(
        back_populates="image", cascade="all, delete-orphan", passive_deletes=True)
    task_states: Mapped[list[ImageTask]] = relationship(
        back_populates="image", cascade="all, delete-orphan", passive_deletes=True)


Index("ix_images_label_queue", Image.status, Image.priority.desc(), Image.uncertainty.desc(),
      Image.id)
Index("ix_images_error_queue", Image.error_count.desc(), Image.id,
      sqlite_where=Image.error_count > 0, postgresql_where=Image.error_count > 0)
Index("ix_images_occluded_queue", Image.status, Image.uncertainty.desc(), Image.id,
      sqlite_where=Image.n_occluded > 0, postgresql_where=Image.n_occluded > 0)
Index("ix_images_uncertain_queue", Image.status, Image.doubt.desc(), Image.id)
Index("ix_images_diverse_queue", Image.status, Image.diverse_rank, Image.id)
Index("ix_images_mix_queue", Image.status, Image.mix_rank, Image.id)
Index("ix_images_file_name", Image.file_name)
Index("ix_images_locked_by", Image.locked_by)


class ImageEmbedding(Base):
    """A short vector that says what an image looks like to a model version (its backbone's
    pooled features, projected), written at pre-annotation for the ``diverse`` order."""

    __tablename__ = "image_embeddings"

    image_id: Mapped[int] = mapped_column(ForeignKey("images.id", ondelete="CASCADE"),
                                          primary_key=True)
    model_version_id: Mapped[int | None] = mapped_column(
        ForeignKey("model_versions.id", ondelete="SET NULL"))
    vector: Mapped[list[Any]]


class ImageTask(Base):
    """Whether a task is labelled on an image (DESIGN section 3's ``labelled`` flag)."""

    __tablename__ = "image_tasks"

    image_id: Mapped[int] = mapped_column(ForeignKey("images.id", ondelete="CASCADE"),
                                          primary_key=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("tasks.id", ondelete="CASCADE"),
                                         primary_key=True)
    labelled: Mapped[bool] = mapped_column(default=False)
    # Keys of the image's entry in an imported task file that teelab has no column for,
    # written back on export.
    extra: Mapped[dict[str, Any]] = mapped_column(default=dict)

    image: Mapped[Image] = relationship(back_populates="task_states")


class Shape(Base):
    """A polygon on an image, owned by one task (``state`` garments, ``parts`` parts)."""

    __tablename__ = "shapes"

    id: Mapped[int] = mapped_column(primary_key=True)
    image_id: Mapped[int] = mapped_column(ForeignKey("images.id", ondelete="CASCADE"), index=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("tasks.id"))
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("shapes.id", ondelete="CASCADE"),
                                                  index=True)
    polygon: Mapped[list[Any]]
    bbox_x: Mapped[float] = mapped_column(Float)
    bbox_y: Mapped[float] = mapped_column(Float)
    bbox_w: Mapped[float] = mapped_column(Float)
    bbox_h: Mapped[float] = mapped_column(Float)
    area: Mapped[float] = mapped_column(Float)
    # 0 is the top of a pile; None where nobody set an order.
    layer_order: Mapped[int | None]
    source: Mapped[str] = mapped_column(String(SHORT))  # model | person | import
    status: Mapped[str] = mapped_column(String(SHORT), default=Review.PROPOSED)
    model_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    score: Mapped[float | None] = mapped_column(Float)
    # The polygon as the model proposed it, kept once a person edits the geometry.
    model_polygon: Mapped[list[Any] | None] = mapped_column(JSON)
    # A keypoints task's points, COCO's flat [x1, y1, v1, ...] (the polygon is then empty),
    # and the model's points once a person moved one.
    keypoints: Mapped[list[Any] | None] = mapped_column(JSON)
    model_keypoints: Mapped[list[Any] | None] = mapped_column(JSON)
    # The garment's full (amodal) outline, of which ``polygon`` is the visible part; None
    # where unknown.
    amodal_polygon: Mapped[list[Any] | None] = mapped_column(JSON)
    created_by: Mapped[str | None] = mapped_column(String(NAME))
    created_at: Mapped[datetime]
    updated_at: Mapped[datetime]

    image: Mapped[Image] = relationship(back_populates="shapes")
    labels: Mapped[list[Label]] = relationship(
        back_populates="shape", cascade="all, delete-orphan", passive_deletes=True)


class Label(Base):
    """The class one task gives a shape, with where it came from and its review status."""

    __tablename__ = "labels"
    __table_args__ = (UniqueConstraint("shape_id", "task_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    shape_id: Mapped[int] = mapped_column(ForeignKey("shapes.id", ondelete="CASCADE"), index=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("tasks.id"))
    class_id: Mapped[int] = mapped_column(ForeignKey("classes.id"))
    source: Mapped[str] = mapped_column(String(SHORT))  # model | person | import
    status: Mapped[str] = mapped_column(String(SHORT))  # proposed | accepted | edited | rejected
    model_version_id: Mapped[int | None] = mapped_column(ForeignKey("model_versions.id"))
    score: Mapped[float | None] = mapped_column(Float)
    # The class the model proposed, kept when a person relabels.
    proposed_class_id: Mapped[int | None] = mapped_column(ForeignKey("classes.id"))
    # This task head's own mask for the shape where it differs (the layer head's polygon).
    polygon: Mapped[list[Any] | None] = mapped_column(JSON)
    updated_by: Mapped[str | None] = mapped_column(String(NAME))
    # Keys of the imported annotation that teelab has no column for, written back on export.
    extra: Mapped[dict[str, Any]] = mapped_column(default=dict)
    updated_at: Mapped[datetime]

    shape: Mapped[Shape] = relationship(back_populates="labels")


class AuditEntry(Base):
    """Append-only: one row per change, with the changed shapes before and after.
    Undo and redo are rows too (``target_id`` names the row they revert or re-apply)."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime]
    user: Mapped[str] = mapped_column(String(NAME))
    action: Mapped[str] = mapped_column(String(SHORT * 2))
    image_id: Mapped[int | None] = mapped_column(ForeignKey("images.id", ondelete="SET NULL"),
                                                 index=True)
    target_id: Mapped[int | None] = mapped_column(ForeignKey("audit_log.id"))
    version_before: Mapped[int | None]
    version_after: Mapped[int | None]
    before: Mapped[dict[str, Any]] = mapped_column(default=dict)
    after: Mapped[dict[str, Any]] = mapped_column(default=dict)


Index("ix_audit_user", AuditEntry.user, AuditEntry.id)
