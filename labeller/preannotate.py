"""Pre-annotation: a model's predictions stored as proposals.

Pre-annotating the queue with a model version is :func:`preannotate`, for every caller
(the UI's button, ``teelab models promote|preannotate``, the retrain job, the demo); its
per-image step is :func:`preannotate_image`. One code path stores proposals, whether they
come from the model's ``Predictor`` or from a predictions folder (:func:`import_predictions`):

- Same model version again: the image is left as it is.
- Another version: the old proposals nobody touched go, and the new ones come in. Shapes
  a person accepted, edited, added or rejected are never touched, and a new proposal that
  repeats one of them (mask IoU >= ``DUPLICATE_IOU``) is dropped.
- One shape, one proposal: a proposal that repeats a better-scoring one of the same task
  (mask IoU >= ``DUPLICATE_IOU``) is dropped too. Box NMS (IoU 0.7) keeps both where one
  covers part of a pile garment and another all of it, and a person would reject the
  second: on 12 real-texture piles a third of a fine-tuned model's proposals were such
  repeats (``teelab bench loop``, README).
- ``layer`` (a task that labels another task's shapes): each prediction is matched to the
  new ``state`` proposal with the highest mask IoU, and stored as a label on it together
  with the layer head's own polygon. A shape keeps the best-scoring match only.
- ``parts`` (a task with a parent task): the parent is the garment holding most of it.

With the proposals, the image gets what the learning queue orders read: its ``doubt``
(:mod:`labeller.doubt`) and, where the model reported its pooled features, its embedding
(:mod:`labeller.diversity`); after a run, :func:`labeller.diversity.rank_queue` places the
unreviewed images in the ``diverse`` and ``mix`` orders.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import or_, select, update
from tqdm import tqdm

from common.clock import utcnow
from common.errors import TeelabError
from db.models import Image, ImageEmbedding, ModelVersion
from labeller import audit, geometry, grasp_store
from labeller.coco_reader import read_task_files, shapes_for_image, task_order
from labeller.consistency import TABLE
from labeller.diversity import embedding, rank_queue
from labeller.doubt import image_doubt
from labeller.locks import free_for
from labeller.media import BadImage, content_hash, read_bgr, read_image_file
from labeller.records import load_shapes
from labeller.schema import TaskDef
from labeller.shapes import new_label, new_shape
from labeller.summary import refresh_image
from labeller.versions import get_model_version, register_model_version
from labeller.workspace import Workspace
from model.data import dataset_folder as dsf

DUPLICATE_IOU = 0.5
# A layer prediction further than this from every garment proposal is dropped.
MATCH_IOU_MIN = 0.3


@dataclass
class Proposal:
    task: str
    class_index: int
    score: float
    rings: geometry.Rings
    mask: np.ndarray | None = None  # bool (H, W) in original pixels, where the model gave one
    margin: float | None = None        # best class score less the second best
    mask_quality: float | None = None  # 0..1, where the model gave a mask


@dataclass
class ImageSignals:
    """What the model said of a whole image, beside its proposals (see
    :class:`model.predictor.ReviewPrediction`)."""

    pooled: np.ndarray | None = None
    low_confidence: int | None = None


Region = tuple[geometry.Rings, np.ndarray | None]


def _iou(a: Region, b: Region) -> float:
    """Mask IoU: from the model's masks where both have one, else from the polygons (drawn
    on a small local canvas, so a stored shape never costs a full-size mask)."""
    if a[1] is not None and b[1] is not None:
        return geometry.mask_iou(a[1], b[1])
    return geometry.iou(a[0], b[0])


def _inside(inner: Region, outer: Region) -> float:
    if inner[1] is not None and outer[1] is not None:
        return geometry.mask_inside_fraction(inner[1], outer[1])
    return geometry.inside_fraction(inner[0], outer[0])


@dataclass
class PreannotateReport:
    model_version: str
    stored: int = 0
    unchanged: int = 0
    skipped: list[tuple[int, str]] = field(default_factory=list)
    refused: list[tuple[str, str]] = field(default_factory=list)
    proposals: Counter = field(default_factory=Counter)
    dropped: Counter = field(default_factory=Counter)

    def to_json(self) -> dict:
        return {"model_version": self.model_version, "stored": self.stored,
                "unchanged": self.unchanged, "proposals": dict(self.proposals),
                "dropped": dict(self.dropped),
                "skipped": [{"image": i, "reason": r} for i, r in self.skipped],
                "refused": [{"file": f, "reason": r} for f, r in self.refused]}


def _class_index(task: TaskDef, instance) -> int | None:
    """The schema's class for an instance: by name where the model gives one (a model
    trained on another class order still lands right), else by its 0-based id."""
    name = getattr(instance, "class_name", "")
    if name:
        return task.classes.index(name) if name in task.classes else None
    index = int(instance.class_id)
    return index if 0 <= index < len(task.classes) else None


def _from_instance(task: TaskDef, instance, height: int, width: int) -> Proposal | None:
    """A Predictor ``Instance`` (class_id, score, polygon (P, 2), mask (H, W)) as a proposal."""
    index = _class_index(task, instance)
    if index is None:
        return None
    mask = np.asarray(instance.mask, dtype=bool) if instance.mask is not None else None
    points = np.asarray(instance.polygon, dtype=np.float64).reshape(-1, 2)
    rings = geometry.from_points(points) if len(points) >= 3 else (
        geometry.from_mask(mask) if mask is not None else [])
    try:
        rings = geometry.normalise(rings, width, height)
    except geometry.PolygonError:
        return None
    if mask is not None and mask.shape != (height, width):
        mask = None
    margin = getattr(instance, "margin", None)
    quality = getattr(instance, "mask_quality", None) if mask is not None else None
    return Proposal(task.name, index, float(instance.score), rings, mask,
                    None if margin is None else float(margin),
                    None if quality is None else float(quality))


def store_proposals(ws: Workspace, image_id: int, version: ModelVersion | int,
                    proposals: Sequence[Proposal], report: PreannotateReport,
                    include_reviewed: bool = False, signals: ImageSignals | None = None) -> None:
    """Replaces the image's untouched proposals by ``proposals`` from model ``version``,
    and stores the image's doubt and embedding (from ``signals``, where given)."""
    version_id = version if isinstance(version, int) else version.id
    user = audit.model_user(report.model_version)
    with ws.write() as session:
        conditions = [Image.id == image_id, free_for(user, utcnow()),
                      or_(Image.model_version_id.is_(None), Image.model_version_id != version_id)]
        if not include_reviewed:
            conditions.append(Image.status != "reviewed")
        claimed = session.execute(update(Image).where(*conditions)
                                  .values(version=Image.version + 1)
                                  .execution_options(synchronize_session=False)).rowcount
        image = session.get(Image, image_id, populate_existing=True)
        if not claimed:
            if image is None:
                report.skipped.append((image_id, "no such image"))
            elif image.model_version_id == version_id:
                report.unchanged += 1
            elif image.status == "reviewed" and not include_reviewed:
                report.skipped.append((image_id, "reviewed"))
            else:
                report.skipped.append((image_id, f"held by {image.locked_by}"))
            return
        before = audit.image_snapshot(session, image)
        agreement = _replace(ws, session, image, version_id, proposals, report)
        image.model_version_id = version_id
        signals = signals or ImageSignals()
        image.doubt = image_doubt(proposals, agreement, signals.low_confidence)
        if signals.pooled is not None:
            session.merge(ImageEmbedding(image_id=image.id, model_version_id=version_id,
                                         vector=embedding(signals.pooled)))
        session.flush()
        session.expire(image, ["shapes", "task_states"])
        old, new = audit.diff(before, audit.image_snapshot(session, image))
        refresh_image(session, ws, image)
        audit.record(session, user, "preannotate", image, image.version - 1, old, new)
        report.stored += 1


def _replace(ws: Workspace, session, image: Image, version_id: int,
             proposals: Sequence[Proposal], report: PreannotateReport) -> list[float]:
    """Stores the proposals; returns how well the label tasks' shapes agree with the shapes
    they label (see :func:`_attach_labels`)."""
    catalog, schema = ws.catalog, ws.schema
    shapes = load_shapes(session, image.id)

    def untouched(shape) -> bool:
        return shape.source == "model" and shape.status == "proposed" and all(
            label.status == "proposed" for label in shape.labels)
    keep_ids = {s.id for s in shapes if not untouched(s)}
    keep_ids |= {s.parent_id for s in shapes if s.id in keep_ids and s.parent_id}
    for shape in shapes:
        if shape.id not in keep_ids and shape.parent_id is not None:
            session.delete(shape)
    session.flush()
    for shape in shapes:
        if shape.id not in keep_ids and shape.parent_id is None:
            session.delete(shape)
    session.flush()
    kept = [s for s in shapes if s.id in keep_ids]
    regions: dict[int, Region] = {s.id: (s.polygon, None) for s in kept}
    new_by_task: dict[str, list] = {}
    agreement: list[float] = []
    ordered = sorted(proposals, key=lambda p: -p.score)
    for spec in task_order(schema):
        task_id = catalog.task_ids[spec.name]
        items = [p for p in ordered if p.task == spec.name]
        if not spec.owns_shapes:
            agreement += _attach_labels(ws, spec, items, new_by_task.get(spec.shapes, []),
                                        regions, version_id, report)
            continue
        same_task = [regions[s.id] for s in kept if s.task_id == task_id]
        stored: list[Region] = []
        for item in items:  # best score first
            if any(_iou((item.rings, item.mask), r) >= DUPLICATE_IOU for r in same_task):
                report.dropped[f"{spec.name}: repeats a reviewed shape"] += 1
                continue
            if any(_iou((item.rings, item.mask), r) >= DUPLICATE_IOU for r in stored):
                report.dropped[f"{spec.name}: repeats a better proposal"] += 1
                continue
            stored.append((item.rings, item.mask))
            parent_id = _parent(ws, spec, item, kept, new_by_task, regions)
            shape = new_shape(image, task_id, item.rings, source="model", status="proposed",
                              parent_id=parent_id, model_version_id=version_id, score=item.score)
            new_label(shape, task_id, catalog.class_by_index[(spec.name, item.class_index)],
                      source="model", status="proposed", model_version_id=version_id,
                      score=item.score)
            session.flush()
            regions[shape.id] = (item.rings, item.mask)
            new_by_task.setdefault(spec.name, []).append(shape)
            report.proposals[spec.name] += 1
    grasp_store.add_grasps(ws, image, version_id, proposals, kept, new_by_task, regions, report)
    return agreement


def _parent(ws, spec: TaskDef, item: Proposal, kept, new_by_task, regions):
    """The garment holding most of the part; a table only where no garment holds any of it,
    and of two that hold it equally, the smaller (a shirt lying on the table)."""
    if not spec.parent:
        return None
    parent_task_id = ws.catalog.task_ids[spec.parent]
    candidates = [s for s in kept if s.task_id == parent_task_id and s.status != "rejected"]
    candidates += new_by_task.get(spec.parent, [])
    best, best_key = None, None
    for shape in candidates:
        inside = _inside((item.rings, item.mask), regions[shape.id])
        if inside == 0:
            continue
        own = next((lb for lb in shape.labels if lb.task_id == parent_task_id), None)
        is_table = own is not None and ws.catalog.class_name(own.class_id) == TABLE
        key = (not is_table, round(inside, 2), -shape.area)
        if best_key is None or key > best_key:
            best, best_key = shape.id, key
    return best


def _attach_labels(ws, spec: TaskDef, items: list[Proposal], targets: list, regions,
                   version_id: int, report: PreannotateReport) -> list[float]:
    """Puts the label task's predictions on the new shapes they match; returns, per
    eligible shape, the IoU of its label's own shape with it (0 where none labels it),
    and 0 for each prediction that labels nothing."""
    task_id = ws.catalog.task_ids[spec.name]
    eligible = [s for s in targets
                if ws.catalog.class_name(s.labels[0].class_id) not in spec.excludes]
    labelled: dict[int, float] = {}
    unplaced = 0
    for item in items:  # best score first, so a shape keeps its best match
        scored = [(_iou((item.rings, item.mask), regions[s.id]), s) for s in eligible]
        iou, shape = max(scored, key=lambda t: t[0], default=(0.0, None))
        if shape is None or iou < MATCH_IOU_MIN:
            report.dropped[f"{spec.name}: matches no {spec.shapes} proposal"] += 1
            unplaced += 1
            continue
        if shape.id in labelled:
            report.dropped[f"{spec.name}: a better match took the shape"] += 1
            unplaced += 1
            continue
        new_label(shape, task_id, ws.catalog.class_by_index[(spec.name, item.class_index)],
                  source="model", status="proposed", model_version_id=version_id,
                  score=item.score, polygon=None if item.rings == shape.polygon else item.rings)
        labelled[shape.id] = iou
        report.proposals[spec.name] += 1
    return [labelled.get(s.id, 0.0) for s in eligible] + [0.0] * unplaced


def _images_to_do(ws: Workspace, images: Sequence[int] | None, include_reviewed: bool) -> list[int]:
    if images is not None:
        return list(images)
    with ws.session() as session:
        query = select(Image.id).order_by(Image.id)
        if not include_reviewed:
            query = query.where(Image.status != "reviewed")
        return list(session.scalars(query))


def images_to_preannotate(ws: Workspace) -> list[int]:
    """The images :func:`preannotate` visits by default: every unreviewed one."""
    return _images_to_do(ws, None, include_reviewed=False)


def check_can_preannotate(ws: Workspace, model_version: str) -> None:
    """Refuses a version whose checkpoint could not pre-annotate the queue, before anything
    changes (where the queue is empty, nothing needs the checkpoint)."""
    version = get_model_version(ws, model_version)
    if not images_to_preannotate(ws):
        return
    path = version.checkpoint_path(ws)
    if path is None:
        raise TeelabError(f"model version {model_version} has no checkpoint to pre-annotate "
                          "with")
    from model.checkpoint import read_meta

    read_meta(path)


def _load_predictor(ws: Workspace, version, device: str | None):
    path = version.checkpoint_path(ws)
    if path is None:
        raise TeelabError(f"model version {version.name} has no checkpoint")
    from model.predictor import Predictor
    from model.threads import apply_thread_policy
    from model.train.distributed import pick_device

    apply_thread_policy()  # the UI server or a retrain job may be using the cores
    return Predictor(str(path), device=str(pick_device(device)))


def preannotate(ws: Workspace, model_version: str, images: Sequence[int] | None = None,
                predictor=None, batch_size: int = 4, include_reviewed: bool = False,
                device: str | None = None,
                on_progress: Callable[[int, int], None] | None = None,
                rank: bool = True) -> PreannotateReport:
    """Pre-annotates the queue with ``model_version``: runs its Predictor on ``images``
    (default: every unreviewed image) and stores the predictions as proposals, one image
    at a time through :func:`preannotate_image`. Every caller (the UI's button, ``teelab
    models promote`` and ``preannotate``, the retrain job, the demo) comes through here.

    ``predictor``: anything with ``predict(list of BGR arrays) -> list[dict[task, list[
    Instance]]]``; by default the version's checkpoint on ``device`` (default: CUDA when
    present, else CPU), loaded only where some image needs it. ``on_progress(done, total)``
    is called before the first batch and after each one, ``total`` counting the images that
    need new proposals. ``rank``: place the queue's ``diverse`` and ``mix`` orders afterwards
    (a caller that pre-annotates in chunks ranks once at the end, with
    :func:`labeller.diversity.rank_queue`)."""
    version = get_model_version(ws, model_version)
    report = PreannotateReport(model_version=model_version)
    ids = _images_to_do(ws, images, include_reviewed)
    with ws.session() as session:
        rows = {i.id: i for i in session.scalars(select(Image).where(Image.id.in_(ids)))}
    todo = [i for i in ids if i in rows and rows[i].model_version_id != version.id]
    report.unchanged += sum(1 for i in ids if i in rows and rows[i].model_version_id == version.id)
    if on_progress:
        on_progress(0, len(todo))
    if not todo:  # nothing to do: do not load the model at all
        return report
    predictor = predictor or _load_predictor(ws, version, device)
    for start in tqdm(range(0, len(todo), batch_size), desc=f"pre-annotate {model_version}",
                      unit="batch", leave=False, disable=None):
        chunk = todo[start:start + batch_size]
        outputs = _predict(predictor, [read_bgr(ws.media_path(rows[i])) for i in chunk])
        for image_id, (output, signals) in zip(chunk, outputs, strict=True):
            preannotate_image(ws, rows[image_id], version.id, output, report, include_reviewed,
                              signals)
        if on_progress:
            on_progress(start + len(chunk), len(todo))
    if rank and report.stored:
        rank_queue(ws)
    return report


def _predict(predictor, images: list) -> list[tuple[dict, ImageSignals]]:
    """Per image, task -> instances and the image's signals (empty where the predictor
    reports only instances)."""
    if not hasattr(predictor, "predict_for_review"):
        return [(output, ImageSignals()) for output in predictor.predict(images)]
    return [(p.instances, ImageSignals(p.pooled, sum(p.low_confidence.values())))
            for p in predictor.predict_for_review(images)]


def preannotate_image(ws: Workspace, image: Image, version_id: int, output: dict,
                      report: PreannotateReport, include_reviewed: bool = False,
                      signals: ImageSignals | None = None) -> None:
    """The per-image step: one image's Predictor ``output`` (task -> instances) becomes its
    proposals from model version ``version_id``, with the image's doubt and embedding (from
    ``signals``, where given). What else pre-annotation stores per image belongs here."""
    proposals = []
    for task, instances in output.items():
        if task not in ws.schema.names:
            report.dropped[f"{task}: not a task of this workspace"] += len(instances)
            continue
        spec = ws.schema.task(task)
        for instance in instances:
            proposal = _from_instance(spec, instance, image.height, image.width)
            if proposal is None:
                report.dropped[f"{task}: unusable prediction"] += 1
            else:
                proposals.append(proposal)
    store_proposals(ws, image.id, version_id, proposals, report, include_reviewed, signals)


def import_predictions(ws: Workspace, folder: Path, model_version: str,
                       include_reviewed: bool = False) -> PreannotateReport:
    """Stores a predictions folder (DESIGN section 3, a ``score`` on every annotation) as
    ``model_version``'s proposals, through the same path as :func:`preannotate`. Images
    are found by content where the folder holds them, else by original file name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise TeelabError(f"{folder}: no such predictions folder")
    try:
        version = get_model_version(ws, model_version)
    except TeelabError:
        version = register_model_version(ws, model_version)
    report = PreannotateReport(model_version=model_version)
    tasks = read_task_files(ws.schema, folder, report.refused)
    names = sorted({name for coco in tasks.values() for name in coco.by_file})
    for file_name in tqdm(names, desc=f"predictions {model_version}", unit="img", leave=False,
                          disable=None):
        image = _find_image(ws, folder, file_name, report)
        if image is None:
            continue
        labels = shapes_for_image(ws.schema, tasks, file_name, image.width, image.height)
        if labels.problems:
            report.refused.append((file_name, "; ".join(labels.problems)))
            continue
        proposals = []
        for pending in labels.shapes:
            proposals.append(Proposal(pending.task, pending.class_index, pending.score or 0.0,
                                      pending.rings))
            for task, label in pending.labels.items():
                proposals.append(Proposal(task, label.class_index, label.score or 0.0,
                                          label.polygon or pending.rings))
        store_proposals(ws, image.id, version.id, proposals, report, include_reviewed)
    return report


def _find_image(ws: Workspace, folder: Path, file_name: str,
                report: PreannotateReport) -> Image | None:
    try:
        path = dsf.safe_image_path(folder, file_name)
    except TeelabError as exc:
        report.refused.append((file_name, str(exc)))
        return None
    with ws.session() as session:
        if path.is_file():
            try:
                sha = content_hash(read_image_file(path))
            except (BadImage, OSError) as exc:
                report.refused.append((file_name, str(exc)))
                return None
            found = session.scalars(select(Image).where(Image.sha256 == sha)).all()
        else:
            found = session.scalars(select(Image).where(Image.file_name == file_name)).all()
    if len(found) != 1:
        report.refused.append((file_name, "not in the store" if not found
                               else f"{len(found)} stored images have this name"))
        return None
    return found[0]
