"""One task's YOLO labels on an image the store already holds (found by content hash).

A YOLO folder holds one task, so ``teelab export --format yolo`` writes one folder per
task with the same images in each. Importing those folders one after another must add
each task's labels to the images the first one brought in, not skip them as duplicates:

- a task with shapes of its own (``state``) adds its shapes;
- a task with a parent (``parts``) adds its shapes under the smallest stored garment that
  holds them, as the exporter only writes parts whose garment it writes;
- a task that labels another task's shapes (``layer``) labels the stored shape its polygon
  matches; it has nothing to label on an image the store does not hold yet.

An image where the task is already labelled is left alone: skipped when the store holds
the same labels, refused (by name, with counts) when it holds others, so nothing is
dropped without a word.
"""

from __future__ import annotations

from sqlalchemy import update

from common.clock import utcnow
from common.status import ImageStatus, Review
from db.models import Image, ImageTask
from labeller import audit, geometry
from labeller.coco_reader import ImageLabels, PendingShape
from labeller.locks import free_for
from labeller.records import ShapeRecord, load_shapes, model_version_names, shape_records
from labeller.schema import TaskDef
from labeller.shapes import new_label, new_shape
from labeller.workspace import Workspace

# A YOLO polygon is the stored shape it was written from above this IoU. Written with six
# decimals and with a garment's several rings joined by seams, it keeps an IoU over 0.97.
MATCH_IOU = 0.8
# A part belongs to a garment holding more than this fraction of it.
PART_INSIDE_MIN = 0.5
USER = "import"


def needs_stored_shapes(task: TaskDef, labels: ImageLabels) -> str | None:
    """Why a new image cannot take these labels, or None where it can."""
    if not labels.shapes or (task.owns_shapes and task.parent is None):
        return None
    other = task.shapes if not task.owns_shapes else task.parent
    return (f"its {len(labels.shapes)} {task.name} labels need the image's {other} shapes, "
            f"which the store does not hold; import the {other} folder first")


def attach(ws: Workspace, image_id: int, task: TaskDef, labels: ImageLabels) -> tuple[str, str]:
    """Adds ``labels`` (all of task ``task``) to stored image ``image_id``. Returns
    ``("attached", "")``, or ``("skipped" | "refused", reason)`` having changed nothing."""
    with ws.write() as session:
        claimed = session.execute(update(Image).where(Image.id == image_id,
                                                      free_for(USER, utcnow()))
                                  .values(version=Image.version + 1)
                                  .execution_options(synchronize_session=False)).rowcount
        image = session.get(Image, image_id, populate_existing=True)
        if image is None:
            return "refused", "its image left the store during the import"
        if not claimed:
            return "refused", f"held by {image.locked_by} in the store; import it again later"
        records = shape_records(load_shapes(session, image_id), ws.catalog,
                                model_version_names(session))
        live = [s for s in records if not s.rejected]
        stored = _task_labels(task, live)
        flag = next((s for s in image.task_states
                     if s.task_id == ws.catalog.task_ids[task.name]), None)
        if stored or (flag is not None and flag.labelled):
            session.rollback()
            return _compare(task, stored, labels.shapes)
        targets, problems = _targets(ws, task, live, labels.shapes)
        if problems:
            session.rollback()
            return "refused", "; ".join(problems)
        with audit.audited_change(session, ws, image, USER, "import"):
            _write(ws, image, task, labels.shapes, targets, session)
            if flag is None:
                session.add(ImageTask(image_id=image.id, task_id=ws.catalog.task_ids[task.name],
                                      labelled=True))
            else:
                flag.labelled = True
            session.flush()
            session.expire(image, ["task_states"])
            if all(s.labelled for s in image.task_states) and \
                    len(image.task_states) == len(ws.schema.tasks):
                image.status = ImageStatus.REVIEWED
    return "attached", ""


def _task_labels(task: TaskDef, live: list[ShapeRecord]) -> list[tuple[int, list]]:
    """``(class index, rings)`` of the task's live labels on the image."""
    owner = task.name if task.owns_shapes else task.shapes
    found = []
    for shape in live:
        label = shape.label(task.name)
        if shape.task == owner and label is not None:
            found.append((label.class_index, label.polygon or shape.polygon))
    return found


def _pairs(a: list, b: list, rings_a, rings_b) -> dict[int, int]:
    """Greedy one-to-one matching of ``a`` to ``b`` by IoU, best first, above MATCH_IOU."""
    scored = sorted(((geometry.iou(rings_a(x), rings_b(y)), i, j)
                     for i, x in enumerate(a) for j, y in enumerate(b)), reverse=True)
    matched: dict[int, int] = {}
    used: set[int] = set()
    for value, i, j in scored:
        if value < MATCH_IOU:
            break
        if i not in matched and j not in used:
            matched[i] = j
            used.add(j)
    return matched


def _compare(task: TaskDef, stored: list[tuple[int, list]],
             pending: list[PendingShape]) -> tuple[str, str]:
    matched = _pairs(pending, stored, lambda p: p.rings, lambda s: s[1])
    same = (len(stored) == len(pending) == len(matched)
            and all(pending[i].class_index == stored[j][0] for i, j in matched.items()))
    if same:
        return "skipped", f"in the store with these {task.name} labels already"
    return "refused", (f"the store already has other {task.name} labels on it ({len(stored)} "
                       f"there, {len(pending)} in this file); change them in the UI instead")


def _targets(ws: Workspace, task: TaskDef, live: list[ShapeRecord],
             pending: list[PendingShape]) -> tuple[list[int | None], list[str]]:
    """Per pending shape: the stored shape it labels (``layer``), its parent (``parts``)
    or None (a shape of its own); and the problems."""
    if task.owns_shapes and task.parent is None:
        return [None] * len(pending), []
    owner = task.shapes if not task.owns_shapes else task.parent
    garments = [s for s in live if s.task == owner and s.label(owner) is not None
                and s.class_of(owner) not in task.excludes]
    problems: list[str] = []
    if not task.owns_shapes:
        matched = _pairs(pending, garments, lambda p: p.rings, lambda g: g.polygon)
        targets = []
        for i in range(len(pending)):
            target = garments[matched[i]].id if i in matched else None
            if target is None:
                problems.append(f"{task.name} polygon {i + 1} matches no {owner} shape in the "
                                f"store (IoU >= {MATCH_IOU})")
            targets.append(target)
        return targets, problems
    targets = []
    for i, shape in enumerate(pending):
        holders = [g for g in garments
                   if geometry.inside_fraction(shape.rings, g.polygon) > PART_INSIDE_MIN]
        if not holders:
            problems.append(f"{task.name} polygon {i + 1} lies in no {owner} shape in the store")
            targets.append(None)
            continue
        targets.append(min(holders, key=lambda g: g.area).id)  # a shirt, not the table under it
    return targets, problems


def _write(ws: Workspace, image: Image, task: TaskDef, pending: list[PendingShape],
           targets: list[int | None], session) -> None:
    catalog = ws.catalog
    task_id = catalog.task_ids[task.name]
    by_id = {shape.id: shape for shape in load_shapes(session, image.id)}
    for shape, target in zip(pending, targets, strict=True):
        class_id = catalog.class_by_index[(task.name, shape.class_index)]
        if task.owns_shapes:
            row = new_shape(image, task_id, shape.rings, source=USER, status=Review.ACCEPTED,
                            parent_id=target)
        else:
            row = by_id[target]
        new_label(row, task_id, class_id, source=USER, status=Review.ACCEPTED)
    session.flush()
