"""``teelab export``: the store as a dataset folder (COCO per task, DESIGN section 3) or as
one YOLO-seg folder per task with ``data.yaml``; both with ``export.json`` beside them.

Annotation ids are shape ids, so a ``layer`` annotation shares its garment's id and a
part's ``garment_id`` is its parent's id. An annotation of a task that labels another
task's shapes (``layer``) or that hangs under a parent (``parts``) is only written where
that shape or parent is written too, so the folder imports again without complaint.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections import Counter, defaultdict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from sqlalchemy import func, select
from sqlalchemy.orm import selectinload
from tqdm import tqdm

from common.clock import utcnow
from common.errors import TeelabError
from common.files import write_json_atomic
from common.status import Review, Source
from db.models import Image, Label, ModelVersion, Shape
from labeller import geometry, yolo
from labeller.coco_reader import task_order
from labeller.grasp_export import grasp_annotations, grasp_document_categories
from labeller.records import ShapeRecord, model_version_names, shape_records
from labeller.workspace import Workspace
from model.data import dataset_folder as dsf

BATCH = 500


@dataclass
class ExportReport:
    out: Path
    format: str
    images: int = 0
    annotations: Counter = field(default_factory=Counter)
    left_out: Counter = field(default_factory=Counter)
    renamed: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"out": str(self.out), "format": self.format, "images": self.images,
                "annotations": dict(self.annotations), "left_out": dict(self.left_out),
                "renamed": self.renamed}


def unique_names(names: list[str]) -> list[str]:
    """Original names, with a ``-2``, ``-3``... before the suffix where two would clash.
    Names clash by stem, ignoring case, because YOLO labels are named by stem and some
    file systems ignore case."""
    used: set[str] = set()
    result = []
    for name in names:
        path = PurePosixPath(name)
        candidate, n = name, 1
        while str(PurePosixPath(candidate).with_suffix("")).casefold() in used:
            n += 1
            candidate = str(path.with_name(f"{path.stem}-{n}{path.suffix}"))
        used.add(str(PurePosixPath(candidate).with_suffix("")).casefold())
        result.append(candidate)
    return result


def _check_out(out: Path, force: bool) -> None:
    if out.is_symlink():
        raise TeelabError(f"{out} is a symbolic link; export to a real folder")
    if out.exists() and not out.is_dir():
        raise TeelabError(f"{out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise TeelabError(f"{out} is not empty; pass --force to write into it")


def safe_export_name(name: str, image_id: int) -> str:
    """A stored file name as a relative path that stays under ``images/``: a name that is
    absolute or climbs with ``..`` (a shared store can hold anything) keeps only its plain
    parts, and one with none left is named after its image id."""
    parts = [p for p in PurePosixPath(name.replace("\\", "/")).parts
             if p not in ("", ".", "..", "/") and "\0" not in p]
    if parts and PurePosixPath(parts[-1]).suffix:
        return "/".join(parts)
    return "/".join(parts[:-1] + [f"image-{image_id}{PurePosixPath(name).suffix or '.jpg'}"])


@contextmanager
def _fresh_folder(out: Path) -> Iterator[Path]:
    """A new empty folder beside ``out`` to write the export into; on success it replaces
    ``out`` whole, so that ``--force`` leaves exactly the new export, and nothing planted in
    the old ``out`` (a link to elsewhere) is ever written through. The old folder is
    removed with ``shutil.rmtree``, which unlinks links and never follows them."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{secrets.token_hex(6)}.tmp")
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists() or out.is_symlink():
        old = out.with_name(f".{out.name}.{secrets.token_hex(6)}.old")
        os.rename(out, old)
        os.rename(tmp, out)
        if old.is_symlink():
            old.unlink()
        else:
            shutil.rmtree(old)
    else:
        os.rename(tmp, out)


def _keep(label, reviewed_only: bool) -> bool:
    return label is not None and (label.status in Review.BY_PERSON if reviewed_only
                                  else label.status != Review.REJECTED)


def _annotations(ws: Workspace, image: Image, shapes: list[ShapeRecord],
                 reviewed_only: bool, report: ExportReport,
                 open_tasks: set[str] | None = None) -> dict[str, list[dict]]:
    """The image's COCO annotations per task (``image_id`` filled in by the caller).
    ``open_tasks`` receives the tasks with a proposal left out because nobody reviewed it."""
    written: dict[str, set[int]] = defaultdict(set)
    result: dict[str, list[dict]] = defaultdict(list)
    by_id = {s.id: s for s in shapes}
    for spec in task_order(ws.schema):
        owner = spec.name if spec.owns_shapes else spec.shapes
        for shape in shapes:
            if shape.task != owner or shape.rejected:
                continue
            label = shape.labels.get(spec.name)
            if not _keep(label, reviewed_only):
                if label is not None:
                    report.left_out[f"{spec.name}: {label.status}"] += 1
                    if label.status == Review.PROPOSED and open_tasks is not None:
                        open_tasks.add(spec.name)
                continue
            if not spec.owns_shapes and shape.id not in written[owner]:
                report.left_out[f"{spec.name}: its {owner} label is not exported"] += 1
                continue
            if spec.parent and (shape.parent_id not in written[spec.parent]
                                or shape.parent_id not in by_id):
                report.left_out[f"{spec.name}: its {spec.parent} shape is not exported"] += 1
                continue
            rings = label.polygon or shape.polygon
            x, y, w, h = geometry.bbox(rings)
            ann = {"id": shape.id, "category_id": label.class_index + 1,
                   "segmentation": [[round(v, 2) for v in ring] for ring in rings],
                   "area": shape.area if rings is shape.polygon
                   else geometry.area(rings, image.width, image.height),
                   "bbox": [round(x, 2), round(y, 2), round(w, 2), round(h, 2)], "iscrowd": 0}
            if spec.parent:
                ann["garment_id"] = shape.parent_id
            if spec.owns_shapes and shape.amodal_polygon:
                ann[dsf.AMODAL_KEY] = [[round(v, 2) for v in ring] for ring in shape.amodal_polygon]
            if label.source == Source.MODEL and label.score is not None:
                ann["score"] = round(label.score, 4)
            if label.status == Review.PROPOSED and label.model_version:
                ann["model_version"] = label.model_version
            ann.update({k: v for k, v in label.extra.items() if k not in ann})
            result[spec.name].append(ann)
            written[spec.name].add(shape.id)
    return result


def _images(ws: Workspace, ids: list[int]):
    """Yields ``(image, shape records, labelled flags, image-entry extras)`` in id order."""
    with ws.session() as session:
        versions = model_version_names(session)
    for start in range(0, len(ids), BATCH):
        with ws.session() as session:
            images = session.scalars(
                select(Image).where(Image.id.in_(ids[start:start + BATCH])).order_by(Image.id)
                .options(selectinload(Image.shapes).selectinload(Shape.labels),
                         selectinload(Image.task_states)))
            for image in images:
                labelled = {ws.catalog.task_names[s.task_id]: s.labelled for s in image.task_states}
                extras = {ws.catalog.task_names[s.task_id]: s.extra for s in image.task_states}
                yield image, shape_records(image.shapes, ws.catalog, versions), labelled, extras


def export_store(ws: Workspace, out: Path, fmt: str = "coco", reviewed_only: bool = False,
                 force: bool = False, image_ids: Sequence[int] | None = None,
                 link_media: bool = False, yolo_absolute_path: bool = False) -> ExportReport:
    """Writes the store (or the images ``image_ids``) to ``out``.

    With ``reviewed_only``, a task that still has a proposal nobody reviewed on an image is
    written ``"labelled": false`` there: the missing proposal may be a real garment, so the
    image must not teach its absence. ``link_media`` hard-links the (immutable,
    content-named) media files instead of copying them, where the file system allows.
    ``yolo_absolute_path`` writes each data.yaml's folder as an absolute ``path``, for a
    YAML that will be moved away from its images; without it there is no ``path`` key.
    """
    out = Path(out)
    if fmt not in ("coco", "yolo"):
        raise TeelabError(f"unknown export format {fmt!r} (coco or yolo)")
    _check_out(out, force)
    for spec in ws.schema.tasks:  # task names name files and folders in OUT
        if spec.name in ("", ".", "..") or any(c in spec.name for c in "/\\\0"):
            raise TeelabError(f"task name {spec.name!r} cannot name a file in {out}")
    report = ExportReport(out=out, format=fmt)
    # The data.yaml path names where OUT will be, not the fresh folder it is written in.
    final = out.resolve() if yolo_absolute_path else None
    with _fresh_folder(out) as folder:
        _write(ws, folder, fmt, reviewed_only, image_ids, link_media, report, final)
    return report


def _write(ws: Workspace, out: Path, fmt: str, reviewed_only: bool,
           image_ids: Sequence[int] | None, link_media: bool, report: ExportReport,
           final: Path | None = None) -> None:
    with ws.session() as session:
        query = select(Image.id, Image.file_name).order_by(Image.id)
        if image_ids is not None:
            query = query.where(Image.id.in_(list(image_ids)))
        rows = session.execute(query).all()
    ids = [r[0] for r in rows]
    names = [safe_export_name(r[1], r[0]) for r in rows]
    stored = [r[1] for r in rows]
    total = len(names)
    exported = unique_names(names)
    report.renamed = {old: new for old, new in zip(stored, exported, strict=True) if old != new}
    coco_images: dict[str, list[dict]] = defaultdict(list)
    coco_anns: dict[str, list[dict]] = defaultdict(list)
    yolo_splits: dict[str, set[str]] = defaultdict(set)
    proposals: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
    bar = tqdm(zip(_images(ws, ids), exported, strict=True), total=total, desc="export",
               unit="img", leave=False, disable=None)
    for (image, shapes, labelled, extras), name in bar:
        open_tasks: set[str] = set()
        anns = _annotations(ws, image, shapes, reviewed_only, report, open_tasks)
        if fmt == "coco":  # grasp points are COCO keypoints; YOLO-seg has no file for them
            garment = ws.schema.garment_task
            written = {a["id"]: a for a in anns.get(garment.name, [])} if garment else {}
            grasps = grasp_annotations(ws, shapes, written, reviewed_only, report, open_tasks)
            if grasps:
                anns[ws.grasp_task.name] = grasps
        if reviewed_only:
            labelled = {task: flag and task not in open_tasks for task, flag in labelled.items()}
        for task, items in anns.items():
            report.annotations[task] += len(items)
            for ann in items:
                if "model_version" in ann:
                    proposals[ann["model_version"]][task].append(ann["id"])
        if fmt == "coco":
            _copy(ws.media_path(image), out / dsf.IMAGES_DIR / name, link_media)
            for spec in (*ws.schema.tasks, ws.grasp_task):
                entry = {"id": image.id, "file_name": name, "width": image.width,
                         "height": image.height}
                if image.split:
                    entry["split"] = image.split
                if not labelled.get(spec.name, False):
                    entry["labelled"] = False
                entry.update({k: v for k, v in extras.get(spec.name, {}).items()
                              if k not in entry})
                coco_images[spec.name].append(entry)
                coco_anns[spec.name] += [{**a, "image_id": image.id} for a in anns.get(spec.name, [])]
        else:
            _write_yolo_image(ws, out, image, name, anns, labelled, reviewed_only, yolo_splits,
                              link_media)
        report.images += 1
    if fmt == "coco":
        # grasp.json only where the store holds grasps to write: it is derived, not a task.
        grasps = (ws.grasp_task,) if coco_anns[ws.grasp_task.name] else ()
        for spec in (*ws.schema.tasks, *grasps):
            doc = dsf.coco_document(
                coco_images[spec.name], coco_anns[spec.name], spec.classes,
                info={"description": f"teelab export, task {spec.name}",
                      "date_created": utcnow().isoformat(timespec="seconds")})
            if spec is ws.grasp_task:
                doc["categories"] = grasp_document_categories(ws)
                doc["info"]["kind"] = spec.type
            write_json_atomic(dsf.task_file(out, spec.name), doc)
    else:
        for task, splits in yolo_splits.items():
            spec = ws.schema.task(task)
            folder = out / task
            needed = sorted(splits | {"train", "val"})
            for split in needed:
                (folder / "images" / split).mkdir(parents=True, exist_ok=True)
            root = final / task if final is not None else None
            (folder / "data.yaml").write_text(yolo.data_yaml(list(spec.classes), needed, root),
                                              encoding="utf-8")
    write_json_atomic(out / "export.json", _export_json(ws, report, reviewed_only, proposals))


def _copy(src: Path, dst: Path, link: bool = False) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if link:
        try:
            if dst.exists():
                dst.unlink()
            os.link(src, dst)
            return
        except OSError:  # another file system, or one without hard links
            pass
    shutil.copyfile(src, dst)


def _write_yolo_image(ws: Workspace, out: Path, image: Image, name: str,
                      anns: dict[str, list[dict]], labelled: dict[str, bool], reviewed_only: bool,
                      splits: dict[str, set[str]], link_media: bool = False) -> None:
    split = image.split if image.split in dsf.SPLITS else dsf.default_split(name)
    for spec in ws.schema.tasks:
        items = anns.get(spec.name, [])
        # A task nobody labelled here is unknown, not empty: YOLO would read it as background.
        if not labelled.get(spec.name, False) and (reviewed_only or not items):
            continue
        folder = out / spec.name
        _copy(ws.media_path(image), folder / "images" / split / name, link_media)
        lines = [yolo.label_line(a["category_id"] - 1, a["segmentation"], image.width,
                                 image.height) for a in items]
        label_file = yolo.label_path(folder / "images" / split / name)
        label_file.parent.mkdir(parents=True, exist_ok=True)
        label_file.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
        splits[spec.name].add(split)


def _export_json(ws: Workspace, report: ExportReport, reviewed_only: bool,
                 proposals: dict[str, dict[str, list[int]]]) -> dict:
    with ws.session() as session:
        status_rows = session.execute(select(Label.task_id, Label.status, func.count())
                                      .group_by(Label.task_id, Label.status)).all()
        versions = session.scalars(select(ModelVersion).order_by(ModelVersion.id)).all()
        names = {v.id: v.name for v in versions}
    review: dict[str, dict[str, int]] = defaultdict(dict)
    for task_id, status, count in status_rows:
        review[ws.catalog.task_names[task_id]][status] = count
    return {
        "created": utcnow().isoformat(timespec="seconds") + "Z",
        "format": report.format,
        "reviewed_only": reviewed_only,
        "schema": ws.schema.to_json(),
        "images": report.images,
        "annotations": dict(report.annotations),
        "left_out": dict(report.left_out),
        "review_status": dict(review),
        "proposals_by_model_version": {v: sum(map(len, t.values())) for v, t in proposals.items()},
        # The annotation ids (shape ids) each model version proposed, per task.
        "proposals": {v: dict(t) for v, t in proposals.items()},
        "model_versions": [{"name": v.name, "status": v.status, "parent": names.get(v.parent_id),
                            "metrics": v.metrics} for v in versions],
        "renamed": report.renamed,
    }
