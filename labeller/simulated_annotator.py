"""A careful annotator, simulated: reviews an image's proposals against ground truth.

It works through the same :mod:`labeller.edits` functions the UI calls, one edit per
action a person would take, and counts them by kind:

- ``accept``: a proposal whose mask meets a true shape at IoU >= ``ACCEPT_IOU``;
- ``fix_class``: on a shape kept or redrawn, each task whose class is wrong;
- ``redraw``: a proposal that meets a true shape, but below ``ACCEPT_IOU`` (its polygon is
  replaced by the true one);
- ``reject``: a proposal that meets no true shape;
- ``draw``: a true shape no proposal meets (drawn with its classes);
- ``done``: the image marked reviewed.

Shapes are matched per shape-owning task (garments, then their parts under the garment they
were matched to), greedily by IoU; a proposal "meets" a true shape at IoU >= ``MEET_IOU``.
Afterwards the reviewed image holds one shape per true shape, each with the true classes
and a mask at IoU >= ``ACCEPT_IOU`` of the truth, and nothing else.

Only the tasks the dataset labels on an image are reviewed there (a task file that says
``"labelled": false``, as synthetic piles of photo garments do for parts, leaves that
task's proposals as they are and the task unlabelled, as a person reviewing only garments
would); the image is marked reviewed for those tasks.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import TeelabError
from common.files import read_json
from common.status import Review
from labeller import edits, geometry
from labeller.records import ImageRecord, ShapeRecord, load_image
from labeller.schema import TaskDef
from labeller.workspace import Workspace
from model.data import dataset_folder as df

ACCEPT_IOU = 0.85
MEET_IOU = 0.3
ACTIONS = ("accept", "fix_class", "redraw", "reject", "draw", "done")


@dataclass(frozen=True)
class TrueShape:
    ann_id: int
    polygon: list
    classes: dict[str, str]          # task -> class, the shape's own task and the tasks on it
    parent_ann: int | None = None    # the true garment a part belongs to


@dataclass
class Truth:
    """Ground truth of one image: shape-owning task -> its true shapes."""

    shapes: dict[str, list[TrueShape]] = field(default_factory=dict)
    tasks: set[str] | None = None  # the tasks labelled on the image; None: every task


def read_truth(folder: Path, ws: Workspace) -> dict[str, Truth]:
    """File name -> :class:`Truth` of every image in a dataset folder, for ``ws``'s schema."""
    folder = Path(folder)
    present = df.check_dataset_folder(folder)
    docs = {t.name: read_json(df.task_file(folder, t.name)) for t in ws.schema.tasks if t.name in present}
    truths: dict[str, Truth] = {}
    for task in ws.schema.tasks:
        if not task.owns_shapes or task.name not in docs:
            continue
        doc = docs[task.name]
        names = {c["id"]: c["name"] for c in doc["categories"]}
        files = {img["id"]: img["file_name"] for img in doc["images"]}
        riders = [t for t in ws.schema.tasks if t.shapes == task.name and t.name in docs]
        rider_class = {t.name: _classes_by_ann(docs[t.name]) for t in riders}
        for ann in doc["annotations"]:
            segmentation = ann.get("segmentation")
            if not isinstance(segmentation, list):
                raise TeelabError(f"{folder}: annotation {ann.get('id')} is not a polygon; the simulated "
                                  "annotator draws polygons")
            classes = {task.name: names[ann["category_id"]]}
            classes.update({t: by_ann[ann["id"]] for t, by_ann in rider_class.items() if ann["id"] in by_ann})
            truth = truths.setdefault(files[ann["image_id"]], Truth())
            truth.shapes.setdefault(task.name, []).append(
                TrueShape(ann["id"], segmentation, classes, ann.get("garment_id")))
        for name in files.values():
            truths.setdefault(name, Truth())
    for truth in truths.values():
        truth.tasks = set()
    for name, doc in docs.items():
        for entry in doc["images"]:
            if df.is_labelled(entry) and entry["file_name"] in truths:
                truths[entry["file_name"]].tasks.add(name)
    return truths


def _classes_by_ann(doc: dict) -> dict[int, str]:
    names = {c["id"]: c["name"] for c in doc["categories"]}
    return {a["id"]: names[a["category_id"]] for a in doc["annotations"]}


class SimulatedAnnotator:
    """Reviews images of ``ws`` as ``user``; :attr:`actions` counts what it did, by kind."""

    def __init__(self, ws: Workspace, user: str = "simulated") -> None:
        self.ws, self.user = ws, user
        self.actions: Counter = Counter()
        self._version = 0

    def review(self, image_id: int, truth: Truth) -> Counter:
        """Makes the image hold ``truth``; returns this image's actions by kind."""
        before = Counter(self.actions)
        record = load_image(self.ws, image_id)
        self._version = record.version
        matched: dict[tuple[str, int], int] = {}  # (task, true ann id) -> store shape id
        self._tasks = set(self.ws.schema.names) if truth.tasks is None else set(truth.tasks)
        owners = [t for t in self.ws.schema.tasks if t.owns_shapes and t.name in self._tasks]
        for task in sorted(owners, key=lambda t: t.parent is not None):
            record = load_image(self.ws, image_id)
            self._review_task(record, task, truth.shapes.get(task.name, []), matched)
        self._image = image_id
        self._do("done", edits.mark_reviewed, [t for t in self.ws.schema.names if t in self._tasks])
        return self.actions - before

    def _do(self, kind: str, edit, *args, **kwargs) -> edits.EditResult:
        result = edit(self.ws, self.user, self._image, self._version, *args, **kwargs)
        self._version = result.version
        self.actions[kind] += 1
        return result

    def _review_task(self, record: ImageRecord, task: TaskDef, truths: list[TrueShape],
                     matched: dict[tuple[str, int], int]) -> None:
        self._image = record.id
        open_shapes = [s for s in record.shapes if s.task == task.name and not s.rejected]
        for parent_key, group in _groups(truths, task).items():
            parent_id = matched.get((task.parent, parent_key)) if task.parent else None
            candidates = [s for s in open_shapes if not task.parent or s.parent_id == parent_id]
            for true, shape in _match(group, candidates):
                open_shapes = [s for s in open_shapes if s is not shape]
                if shape is None:
                    result = self._draw(task, true, parent_id)
                    matched[(task.name, true.ann_id)] = result.shape_ids[0]
                    continue
                matched[(task.name, true.ann_id)] = shape.id
                self._keep(shape, true)
        for shape in open_shapes:  # proposals that meet nothing true
            if load_image(self.ws, record.id).shape(shape.id).status != Review.REJECTED:
                self._do("reject", edits.reject, shape.id)

    def _draw(self, task: TaskDef, true: TrueShape, parent_id: int | None) -> edits.EditResult:
        if task.parent and parent_id is None:
            raise TeelabError(f"part {true.ann_id} has no garment in the store to go under")
        return self._do("draw", edits.add_shape, task.name, true.polygon, dict(true.classes),
                        parent_id=parent_id)

    def _keep(self, shape: ShapeRecord, true: TrueShape) -> None:
        if geometry.iou(shape.polygon, true.polygon) >= ACCEPT_IOU:
            self._do("accept", edits.accept, shape.id)
        else:
            self._do("redraw", edits.replace_polygon, shape.id, true.polygon)
        for task, class_name in true.classes.items():
            if task in self._tasks and shape.class_of(task) != class_name:
                self._do("fix_class", edits.relabel, shape.id, task, class_name)
        for task, label in shape.labels.items():  # a label the truth does not have (a table's layer)
            if task in self._tasks and task not in true.classes and label.status != Review.REJECTED:
                self._do("fix_class", edits.reject, shape.id, task)


def _groups(truths: list[TrueShape], task: TaskDef) -> dict[int | None, list[TrueShape]]:
    groups: dict[int | None, list[TrueShape]] = {}
    for true in truths:
        groups.setdefault(true.parent_ann if task.parent else None, []).append(true)
    return groups


def _match(truths: list[TrueShape], shapes: list[ShapeRecord]) -> list[tuple[TrueShape, ShapeRecord | None]]:
    """Greedy one-to-one pairs by IoU (at least ``MEET_IOU``); unmatched truths pair with None."""
    pairs = sorted(((geometry.iou(s.polygon, t.polygon), i, j) for i, t in enumerate(truths)
                    for j, s in enumerate(shapes)), reverse=True)
    taken_t, taken_s, out = set(), set(), []
    for value, i, j in pairs:
        if value < MEET_IOU or i in taken_t or j in taken_s:
            continue
        taken_t.add(i)
        taken_s.add(j)
        out.append((truths[i], shapes[j]))
    out += [(t, None) for i, t in enumerate(truths) if i not in taken_t]
    return out
