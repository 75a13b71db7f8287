"""The training set: the store's reviewed labels as a dataset folder (DESIGN section 3).

Only labels a person accepted or edited go in (the exporter's reviewed-only path). An
image goes in where at least one of the chosen tasks is labelled on it; each task file
says ``"labelled": false`` where that task is not, so training leaves the task out of
that image's loss and evaluation skips it.

Splits are frozen: an image that goes into a training set without a split gets the
hash rule's split (``model.data.dataset_folder.default_split`` of its original file name)
stored in its row, and keeps it from then on. So a validation image never moves to
train, and every run compares its candidate on the same validation images as before,
plus the newly reviewed ones.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import select, update

from common.errors import TeelabError
from common.files import read_json
from db.models import Image, ImageTask
from labeller.exporter import export_store
from labeller.workspace import Workspace
from model.data import dataset_folder as dsf


@dataclass
class TrainingSet:
    folder: Path
    tasks: list[str]
    images: int = 0
    splits: Counter = field(default_factory=Counter)     # split -> images
    labelled: Counter = field(default_factory=Counter)   # task -> images labelled for it
    annotations: Counter = field(default_factory=Counter)
    frozen_now: int = 0                                   # images whose split was stored now

    def to_json(self) -> dict:
        return {"folder": str(self.folder), "tasks": self.tasks, "images": self.images,
                "splits": dict(self.splits), "labelled": dict(self.labelled),
                "annotations": dict(self.annotations), "frozen_now": self.frozen_now}


def labelled_image_ids(ws: Workspace, tasks: Sequence[str]) -> list[int]:
    """Images on which a person labelled at least one of ``tasks``."""
    task_ids = [ws.catalog.task_ids[t] for t in tasks]
    with ws.session() as session:
        return list(session.scalars(
            select(ImageTask.image_id).where(ImageTask.labelled.is_(True),
                                             ImageTask.task_id.in_(task_ids))
            .group_by(ImageTask.image_id).order_by(ImageTask.image_id)))


def freeze_splits(ws: Workspace, image_ids: Sequence[int]) -> int:
    """Stores the hash rule's split on those of ``image_ids`` that have none; returns how
    many. The image version is not bumped: a split is not an edit, and an annotator's
    open edit on the image must not become stale because a run started."""
    ids = list(image_ids)
    frozen = 0
    with ws.write() as session:
        rows = session.execute(select(Image.id, Image.file_name)
                               .where(Image.id.in_(ids), Image.split.is_(None))).all()
        by_split: dict[str, list[int]] = {}
        for image_id, file_name in rows:
            by_split.setdefault(dsf.default_split(file_name), []).append(image_id)
        for split, members in by_split.items():
            frozen += session.execute(
                update(Image).where(Image.id.in_(members), Image.split.is_(None))
                .values(split=split).execution_options(synchronize_session=False)).rowcount
    return frozen


def build_training_set(ws: Workspace, tasks: Sequence[str] | None = None,
                       out: Path | None = None) -> TrainingSet:
    """Writes the reviewed labels of ``tasks`` (default: every task of the schema) to
    ``out`` (default: a new ``runs/set-N`` folder) and returns what went in."""
    tasks = list(tasks) if tasks else list(ws.schema.names)
    unknown = [t for t in tasks if t not in ws.catalog.task_ids]
    if unknown:
        raise TeelabError(f"unknown task {', '.join(unknown)} (the workspace has: "
                          f"{', '.join(ws.schema.names)})")
    ids = labelled_image_ids(ws, tasks)
    if not ids:
        raise TeelabError(f"no reviewed images for {', '.join(tasks)} yet: review some first")
    folder = Path(out) if out is not None else _new_folder(ws.runs_dir)
    result = TrainingSet(folder=folder, tasks=tasks, frozen_now=freeze_splits(ws, ids))
    report = export_store(ws, folder, "coco", reviewed_only=True, force=True, image_ids=ids,
                          link_media=True)
    result.images = report.images
    result.annotations.update({t: n for t, n in report.annotations.items() if t in tasks})
    for task in tasks:
        for entry in read_json(dsf.task_file(folder, task))["images"]:
            if dsf.is_labelled(entry):
                result.labelled[task] += 1
    for entry in read_json(dsf.task_file(folder, tasks[0]))["images"]:
        result.splits[dsf.image_split(entry)] += 1
    return result


def _new_folder(root: Path) -> Path:
    index = 1
    while (root / f"set-{index}").exists():
        index += 1
    return root / f"set-{index}"
