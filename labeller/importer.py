"""``teelab import``: a folder of images, a dataset folder (COCO per task) or a YOLO-seg
folder into the store.

Each image lands whole or not at all: its file is checked (header, size, a full decode),
its annotations are checked against it, and then the image, its shapes and its labels are
written in one transaction. A bad item is reported by file and reason and the rest goes
in; nothing already stored changes. Duplicates by content are skipped and reported,
except that a YOLO folder's labels are added to an image the store holds without them
(``labeller.yolo_attach``), so one export's task folders import into one workspace.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import select
from tqdm import tqdm

from common.clock import utcnow
from common.errors import TeelabError
from common.status import ImageStatus, Review, Source
from db.models import Image, ImageTask
from labeller import geometry, media, yolo, yolo_attach
from labeller.coco_reader import (
    CocoTask,
    ImageLabels,
    PendingShape,
    read_task_files,
    shapes_for_image,
)
from labeller.schema import TaskDef
from labeller.shapes import new_label, new_shape
from labeller.summary import refresh_image
from labeller.workspace import Workspace
from model.data import dataset_folder as dsf

Builder = Callable[[int, int], ImageLabels]


@dataclass
class ImportReport:
    added: list[str] = field(default_factory=list)
    attached: list[str] = field(default_factory=list)  # stored images that gained labels
    skipped: list[tuple[str, str]] = field(default_factory=list)
    refused: list[tuple[str, str]] = field(default_factory=list)
    annotations: Counter = field(default_factory=Counter)
    image_ids: list[int] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"added": len(self.added), "attached": len(self.attached),
                "skipped": len(self.skipped),
                "refused": len(self.refused), "annotations": dict(self.annotations),
                "skipped_items": [{"file": f, "reason": r} for f, r in self.skipped],
                "refused_items": [{"file": f, "reason": r} for f, r in self.refused]}


@dataclass
class _Item:
    path: Path
    file_name: str
    split: str | None
    build: Builder
    # Where set (YOLO), decides what becomes of the labels given the stored image with the
    # same content (None: no such image): ``(outcome, reason)``, or None to store a new one.
    place: Callable[[int | None, ImageLabels], tuple[str, str] | None] | None = None


def detect_format(src: Path) -> str:
    if (src / "data.yaml").is_file():
        return "yolo"
    if (src / dsf.IMAGES_DIR).is_dir() and any(p.suffix == ".json" for p in src.iterdir()):
        return "coco"
    return "images"


def import_source(ws: Workspace, src: Path, fmt: str = "auto", task: str | None = None,
                  split: str | None = None) -> ImportReport:
    """Imports ``src`` in format ``auto``/``images``/``coco``/``yolo``."""
    src = Path(src)
    if not src.is_dir():
        raise TeelabError(f"{src}: no such folder")
    fmt = detect_format(src) if fmt == "auto" else fmt
    report = ImportReport()
    if fmt == "images":
        items = _image_folder_items(src, src, report, split)
    elif fmt == "coco":
        items = _dataset_items(ws, src, report)
    elif fmt == "yolo":
        items = _yolo_items(ws, src, task, report)
    else:
        raise TeelabError(f"unknown import format {fmt!r}")
    seen: dict[str, str] = {}
    for item in tqdm(items, desc="import", unit="img", leave=False, disable=None):
        _land(ws, item, report, seen)
    return report


# -- sources ----------------------------------------------------------------------------
def _image_files(folder: Path) -> list[Path]:
    files = []
    for root, dirs, names in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        files += [Path(root) / n for n in sorted(names) if not n.startswith(".")]
    return files


def _unlabelled(_w: int, _h: int) -> ImageLabels:
    return ImageLabels()


def _image_folder_items(folder: Path, root: Path, report: ImportReport,
                        split: str | None, known: set[str] = frozenset()) -> list[_Item]:
    items = []
    for path in _image_files(folder):
        name = path.relative_to(root).as_posix()
        suffix = path.suffix.lower()
        if suffix in media.OTHER_IMAGE_EXTENSIONS:
            report.refused.append((name, f"unsupported image type {suffix} (jpg or png only)"))
        elif suffix in media.IMAGE_EXTENSIONS and name not in known:
            items.append(_Item(path, name, split, _unlabelled))
    return items


def _dataset_items(ws: Workspace, src: Path, report: ImportReport) -> list[_Item]:
    tasks: dict[str, CocoTask] = read_task_files(ws.schema, src, report.refused)
    names: dict[str, dict] = {}
    for coco in tasks.values():
        for file_name, entry in coco.by_file.items():  # refused entries included
            names.setdefault(file_name, entry)
    items = []
    for file_name, entry in names.items():
        try:
            path = dsf.safe_image_path(src, file_name)
        except TeelabError as exc:
            report.refused.append((str(file_name), str(exc)))
            continue
        if not (path.exists() or path.is_symlink()):  # others are refused when read
            report.refused.append((file_name, "listed in the task files but not in images/"))
            continue
        split = entry.get("split") if entry.get("split") in dsf.SPLITS else None
        items.append(_Item(path, file_name, split,
                           lambda w, h, f=file_name: shapes_for_image(ws.schema, tasks, f, w, h)))
    listed = set(names)
    items += _image_folder_items(src / dsf.IMAGES_DIR, src / dsf.IMAGES_DIR, report, None, listed)
    return items


def _yolo_items(ws: Workspace, src: Path, task: str | None, report: ImportReport) -> list[_Item]:
    yaml_path = src / "data.yaml"
    data = yolo.read_data_yaml(yaml_path)
    names = data["names"]
    if task is None:
        matches = [t.name for t in ws.schema.tasks if set(names) <= set(t.classes)]
        if len(matches) != 1:
            raise TeelabError(f"{yaml_path}: say which task its classes belong to with --task")
        task = matches[0]
    spec = ws.schema.task(task)
    unknown = [n for n in names if n not in spec.classes]
    class_map = {i: spec.classes.index(n) for i, n in enumerate(names) if n in spec.classes}
    items = []
    for split, folders in yolo.split_folders(yaml_path, data).items():
        for folder in folders:
            if not folder.is_dir():
                reason = ("an image list file; name a folder of images instead"
                          if folder.is_file() else "split folder missing")
                report.refused.append((_relative(folder, src), reason))
                continue
            for path in _image_files(folder):
                if path.suffix.lower() not in yolo.IMAGE_SUFFIXES:
                    continue
                items.append(_Item(path, path.relative_to(folder).as_posix(), split,
                                   _yolo_builder(path, spec.name, names, class_map, unknown),
                                   _yolo_placer(ws, spec)))
    return items


def _relative(path: Path, src: Path) -> str:
    root = src.resolve()
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)


def _yolo_placer(ws: Workspace, spec: TaskDef):
    def place(stored_id: int | None, labels: ImageLabels) -> tuple[str, str] | None:
        if stored_id is not None:
            return yolo_attach.attach(ws, stored_id, spec, labels)
        reason = yolo_attach.needs_stored_shapes(spec, labels)
        return ("refused", reason) if reason else None
    return place


def _yolo_builder(path: Path, task: str, names: list[str], class_map: dict[int, int],
                  unknown: list[str]) -> Builder:
    def build(width: int, height: int):
        lines, problems = yolo.read_labels(yolo.label_path(path), len(names))
        shapes = []
        for cls, ring in lines:
            if cls not in class_map:
                problems.append(f"unknown class {names[cls]!r} for task {task}")
                continue
            points = [v * (width if k % 2 == 0 else height) for k, v in enumerate(ring)]
            try:
                rings = geometry.normalise([points], width, height)
            except geometry.PolygonError as exc:
                problems.append(f"{yolo.label_path(path).name}: {exc}")
                continue
            shapes.append(PendingShape(ref=None, task=task, rings=rings,
                                       class_index=class_map[cls]))
        return ImageLabels(shapes=shapes, labelled={task: True}, problems=problems)
    return build


# -- landing one image ------------------------------------------------------------------
def _land(ws: Workspace, item: _Item, report: ImportReport, seen: dict[str, str]) -> None:
    try:
        data = media.read_image_file(item.path)
        fmt, width, height = media.probe(data, item.path.suffix)
        labels = item.build(width, height)
        if labels.problems:
            report.refused.append((item.file_name, "; ".join(labels.problems)))
            return
        media.check_decodes(data, width, height)
    except media.BadImage as exc:
        report.refused.append((item.file_name, str(exc)))
        return
    except OSError as exc:
        report.refused.append((item.file_name, f"cannot read ({exc.strerror})"))
        return
    sha = media.content_hash(data)
    if sha in seen:
        report.skipped.append((item.file_name, f"duplicate of {seen[sha]} in this import"))
        return
    with ws.session() as session:
        stored = session.execute(select(Image.id, Image.file_name)
                                 .where(Image.sha256 == sha)).first()
    outcome = item.place(stored.id if stored else None, labels) if item.place else None
    if outcome is None and stored is not None:
        outcome = ("skipped", f"duplicate of stored image {stored.file_name}")
    if outcome is not None:
        kind, reason = outcome
        if kind == "attached":
            seen[sha] = item.file_name
            report.attached.append(item.file_name)
            _count(report, labels)
        else:
            (report.skipped if kind == "skipped" else report.refused).append(
                (item.file_name, reason))
        return
    name = media.media_name(sha, fmt)
    written = media.write_media(ws.media_dir, name, data)
    try:
        image_id = _store(ws, item, sha, name, len(data), width, height, labels)
    except BaseException:
        if written:
            (ws.media_dir / name).unlink(missing_ok=True)
        raise
    seen[sha] = item.file_name
    report.added.append(item.file_name)
    report.image_ids.append(image_id)
    _count(report, labels)


def _count(report: ImportReport, labels: ImageLabels) -> None:
    for shape in labels.shapes:
        report.annotations[shape.task] += 1
        for task in shape.labels:
            report.annotations[task] += 1


def _store(ws: Workspace, item: _Item, sha: str, name: str, size: int, width: int, height: int,
           labels: ImageLabels) -> int:
    catalog, labelled = ws.catalog, labels.labelled
    reviewed = bool(labelled) and all(labelled.get(t, False) for t in ws.schema.names)
    with ws.write() as session:
        image = Image(sha256=sha, file_name=item.file_name, media_name=name, width=width,
                      height=height, size_bytes=size, split=item.split,
                      status=ImageStatus.REVIEWED if reviewed else ImageStatus.UNREVIEWED, created_at=utcnow(),
                      shapes=[], task_states=[])
        session.add(image)
        session.flush()
        for task, value in labelled.items():
            image.task_states.append(ImageTask(task_id=catalog.task_ids[task], labelled=value,
                                               extra=labels.extras.get(task, {})))
        by_ref: dict[tuple[str, int], int] = {}
        for pending in labels.shapes:  # parents come before their parts
            parent_id = by_ref[pending.parent_ref] if pending.parent_ref else None
            shape = new_shape(image, catalog.task_ids[pending.task], pending.rings,
                              source=Source.IMPORT, status=Review.ACCEPTED, parent_id=parent_id,
                              score=pending.score)
            if pending.area is not None:
                shape.area = pending.area
            shape.amodal_polygon = pending.amodal
            new_label(shape, catalog.task_ids[pending.task],
                      catalog.class_by_index[(pending.task, pending.class_index)],
                      source=Source.IMPORT, status=Review.ACCEPTED, score=pending.score,
                      extra=pending.extra)
            for task, label in pending.labels.items():
                new_label(shape, catalog.task_ids[task],
                          catalog.class_by_index[(task, label.class_index)], source=Source.IMPORT,
                          status=Review.ACCEPTED, score=label.score, polygon=label.polygon,
                          extra=label.extra)
            session.flush()
            if pending.ref is not None:
                by_ref[(pending.task, pending.ref)] = shape.id
        session.flush()
        refresh_image(session, ws, image)
        return image.id
