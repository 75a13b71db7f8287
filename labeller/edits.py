"""The edit operations: the only way the UI changes the store.

Every edit names the image version it was made on, runs in one transaction, and writes
one audit row with the changed shapes before and after. ``undo(user)`` reverts that
user's last edit and ``redo(user)`` re-applies it, refusing where the image has changed
since (someone else's edit is never silently overwritten).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sqlalchemy.orm import Session

from common.clock import utcnow
from common.errors import TeelabError
from common.status import ImageStatus, Review, Source
from db.models import AuditEntry, Image, ImageTask, Label, Shape
from labeller import audit, geometry, layers
from labeller.locks import StaleEditError, claim
from labeller.records import load_shapes
from labeller.shapes import new_label, new_shape, set_keypoints, set_polygon
from labeller.workspace import Workspace


@dataclass(frozen=True)
class EditResult:
    image_id: int
    version: int          # the image's version after the edit: name it in the next edit
    audit_id: int
    shape_ids: tuple[int, ...] = ()


class _Edit:
    """What an edit function gets: the session, the claimed image and helpers."""

    def __init__(self, ws: Workspace, session: Session, image: Image, user: str) -> None:
        self.ws, self.session, self.image, self.user = ws, session, image, user
        self.created: list[int] = []

    def shape(self, shape_id: int) -> Shape:
        shape = self.session.get(Shape, shape_id)
        if shape is None or shape.image_id != self.image.id:
            raise TeelabError(f"image {self.image.id} has no shape {shape_id}")
        return shape

    def task_name(self, shape: Shape) -> str:
        return self.ws.catalog.task_names[shape.task_id]

    def label(self, shape: Shape, task: str) -> Label | None:
        task_id = self.ws.catalog.task_ids.get(task)
        return next((label for label in shape.labels if label.task_id == task_id), None)

    def check_task_applies(self, shape: Shape, task: str, class_name: str | None = None) -> None:
        spec = self.ws.schema.task(task)
        owner = self.task_name(shape)
        if (spec.owns_shapes and owner != task) or (not spec.owns_shapes and spec.shapes != owner):
            raise TeelabError(f"task {task} does not label {owner} shapes")
        if not spec.owns_shapes and spec.excludes:
            own = self.label(shape, owner)
            if own and self.ws.catalog.class_name(own.class_id) in spec.excludes:
                raise TeelabError(f"task {task} does not label a "
                                  f"{self.ws.catalog.class_name(own.class_id)}")
        if class_name is not None:
            self.ws.catalog.class_id(task, class_name)

    def set_class(self, shape: Shape, task: str, class_name: str) -> None:
        """A person's class for one task: keeps what the model had proposed."""
        self.check_task_applies(shape, task, class_name)
        class_id = self.ws.catalog.class_id(task, class_name)
        label = self.label(shape, task)
        if label is None:
            new_label(shape, self.ws.catalog.task_ids[task], class_id, source=Source.PERSON,
                      status=Review.ACCEPTED, user=self.user)
        else:
            if label.source == Source.MODEL and label.proposed_class_id is None:
                label.proposed_class_id = label.class_id
            if label.class_id != class_id:
                label.class_id, label.source, label.score = class_id, Source.PERSON, None
            changed = label.proposed_class_id not in (None, class_id)
            label.status = Review.EDITED if changed else Review.ACCEPTED
            label.updated_by, label.updated_at = self.user, utcnow()
        if shape.status in (Review.PROPOSED, Review.REJECTED):
            shape.status = Review.ACCEPTED

    def reshape(self, shape: Shape, polygon) -> None:
        """A person's new outline for ``shape`` (COCO rings or one flat ring); the model's
        outline is kept once, and the outline now holds for every task."""
        if shape.source == Source.MODEL and shape.model_polygon is None:
            shape.model_polygon = shape.polygon
        set_polygon(shape, _rings(polygon, self.image), self.image)
        shape.status = Review.EDITED
        for label in shape.labels:
            label.polygon = None

    def add(self, task: str, polygon, labels: dict[str, str], parent_id: int | None) -> Shape:
        spec = self.ws.schema.task(task)
        if not spec.owns_shapes:
            raise TeelabError(f"task {task} labels {spec.shapes} shapes; add one of those")
        if spec.parent and parent_id is None:
            raise TeelabError(f"a {task} shape needs a parent {spec.parent} shape")
        if parent_id is not None:
            parent = self.shape(parent_id)
            if self.task_name(parent) != spec.parent:
                raise TeelabError(f"a {task} shape's parent must be a {spec.parent} shape")
        rings = _rings(polygon, self.image)
        shape = new_shape(self.image, self.ws.catalog.task_ids[task], rings, source=Source.PERSON,
                          status=Review.ACCEPTED, user=self.user, parent_id=parent_id)
        self.session.flush()
        for label_task, class_name in {task: labels.get(task), **labels}.items():
            if class_name is None:
                raise TeelabError(f"a new {task} shape needs its {task} class")
            self.set_class(shape, label_task, class_name)
        self.created.append(shape.id)
        return shape


def _rings(polygon, image: Image) -> geometry.Rings:
    try:
        return geometry.normalise(polygon, image.width, image.height)
    except geometry.PolygonError as exc:
        raise TeelabError(str(exc)) from None


def _run(ws: Workspace, user: str, image_id: int, version: int, action: str,
         change: Callable[[_Edit], None]) -> EditResult:
    if not user:
        raise TeelabError("an edit needs a user name")
    with ws.write() as session:
        image = claim(session, image_id, version, user)
        edit = _Edit(ws, session, image, user)
        with audit.audited_change(session, ws, image, user, action) as done:
            change(edit)
        return EditResult(image.id, image.version, done.entry.id,
                          tuple(edit.created) or tuple(int(i) for i in done.new["shapes"]))


# -- the operations ---------------------------------------------------------------------
def accept(ws: Workspace, user: str, image_id: int, version: int, shape_id: int,
           task: str | None = None) -> EditResult:
    """Accepts the whole shape (its polygon and every label), or one task's label and the
    polygon with it ("take the mask", then fix another task with :func:`relabel`)."""
    def change(edit: _Edit) -> None:
        shape = edit.shape(shape_id)
        labels = shape.labels if task is None else [edit.label(shape, task)]
        if labels == [None]:
            raise TeelabError(f"shape {shape_id} has no {task} label to accept")
        for label in labels:
            if label.status != Review.EDITED:
                label.status, label.updated_by, label.updated_at = Review.ACCEPTED, user, utcnow()
        if shape.status != Review.EDITED:
            shape.status = Review.ACCEPTED
    return _run(ws, user, image_id, version, "accept", change)


def reject(ws: Workspace, user: str, image_id: int, version: int, shape_id: int,
           task: str | None = None) -> EditResult:
    """Rejects the whole shape (with its parts nobody accepted), or one task's label."""
    def change(edit: _Edit) -> None:
        shape = edit.shape(shape_id)
        if task is not None:
            label = edit.label(shape, task)
            if label is None:
                raise TeelabError(f"shape {shape_id} has no {task} label to reject")
            label.status, label.updated_by, label.updated_at = Review.REJECTED, user, utcnow()
            return
        _reject_shape(edit, shape)
    return _run(ws, user, image_id, version, "reject", change)


def _reject_shape(edit: _Edit, shape: Shape) -> None:
    shape.status = Review.REJECTED
    for label in shape.labels:
        label.status, label.updated_by, label.updated_at = Review.REJECTED, edit.user, utcnow()
    for child in load_shapes(edit.session, edit.image.id):
        if child.parent_id == shape.id and child.status not in Review.BY_PERSON:
            _reject_shape(edit, child)


def relabel(ws: Workspace, user: str, image_id: int, version: int, shape_id: int, task: str,
            class_name: str) -> EditResult:
    """Sets one task's class on a shape; the model's class is kept as ``proposed_class``."""
    return _run(ws, user, image_id, version, "relabel",
                lambda edit: edit.set_class(edit.shape(shape_id), task, class_name))


def replace_polygon(ws: Workspace, user: str, image_id: int, version: int, shape_id: int,
                    polygon) -> EditResult:
    """Replaces a shape's polygon (COCO rings or one flat ring)."""
    return _run(ws, user, image_id, version, "replace_polygon",
                lambda edit: edit.reshape(edit.shape(shape_id), polygon))


def move_keypoints(ws: Workspace, user: str, image_id: int, version: int, shape_id: int,
                   points) -> EditResult:
    """Moves a keypoints shape's points (a grasp) to ``points``, ``[[x, y], ...]`` in image
    pixels, as many as it has; the model's points are kept as ``model_keypoints``. As with
    a redrawn polygon, the label stays as it was: accept it to say the grasp is right."""
    def change(edit: _Edit) -> None:
        shape = edit.shape(shape_id)
        if shape.keypoints is None:
            raise TeelabError(f"shape {shape_id} has no points to move")
        old = shape.keypoints
        try:
            moved = [(float(x), float(y)) for x, y in points]
        except (TypeError, ValueError):
            raise TeelabError("points are [[x, y], ...] numbers") from None
        if len(moved) * 3 != len(old):
            raise TeelabError(f"shape {shape_id} has {len(old) // 3} points, not {len(moved)}")
        image = edit.image
        if not all(0 <= x <= image.width and 0 <= y <= image.height for x, y in moved):
            raise TeelabError(f"a point lies outside the {image.width} x {image.height} image")
        if shape.source == Source.MODEL and shape.model_keypoints is None:
            shape.model_keypoints = old
        set_keypoints(shape, [v for (x, y), vis in zip(moved, old[2::3], strict=True)
                              for v in (round(x, 2), round(y, 2), vis)])
        shape.status = Review.EDITED  # its action label stays open until someone accepts it
    return _run(ws, user, image_id, version, "move_keypoints", change)


def add_shape(ws: Workspace, user: str, image_id: int, version: int, task: str, polygon,
              labels: dict[str, str], parent_id: int | None = None,
              action: str = "add_shape") -> EditResult:
    """Adds a person's shape of ``task`` with its classes, e.g. ``{"state": "flat",
    "layer": "top"}``; a part needs ``parent_id``. ``shape_ids`` holds the new id."""
    return _run(ws, user, image_id, version, action,
                lambda edit: edit.add(task, polygon, labels, parent_id) and None)


def add_part(ws: Workspace, user: str, image_id: int, version: int, garment_id: int, polygon,
             class_name: str) -> EditResult:
    """Adds a part shape inside a garment."""
    parts = ws.schema.parts_task
    if parts is None:
        raise TeelabError("the schema has no parts task")
    return add_shape(ws, user, image_id, version, parts.name, polygon, {parts.name: class_name},
                     parent_id=garment_id, action="add_part")


def delete_shape(ws: Workspace, user: str, image_id: int, version: int,
                 shape_id: int) -> EditResult:
    """Deletes a shape and its parts. A model proposal is kept as rejected instead, so that
    the queue still knows the model was wrong and a re-run does not propose it again."""
    def change(edit: _Edit) -> None:
        shape = edit.shape(shape_id)
        if shape.source == Source.MODEL:
            _reject_shape(edit, shape)
        else:
            edit.session.delete(shape)
    return _run(ws, user, image_id, version, "delete_shape", change)


def set_layer_order(ws: Workspace, user: str, image_id: int, version: int,
                    shape_ids_top_first: Sequence[int]) -> EditResult:
    """Orders a pile from the top down and reshapes it (:func:`labeller.layers.restack`):
    where two garments swap places, the one now above takes back what its full outline
    covers and the one below loses the overlap. Each garment's layer follows: ``occluded``
    where a garment above covers it, ``top`` otherwise."""
    layer = ws.schema.layer_task
    if layer is None:
        raise TeelabError("the schema has no layer task")

    def change(edit: _Edit) -> None:
        order = [edit.shape(i) for i in shape_ids_top_first]
        if len({s.id for s in order}) != len(order):
            raise TeelabError("a shape appears twice in the layer order")
        for shape in order:
            edit.check_task_applies(shape, layer.name)
        before = layers.top_first([(s.id, s.layer_order, _class_of(edit, s, layer.name))
                                   for s in order])
        for shape in load_shapes(edit.session, edit.image.id):
            if shape.layer_order is not None and shape.id not in shape_ids_top_first:
                shape.layer_order = None
        try:
            restacked = layers.restack(
                [layers.PileShape(s.id, s.polygon, s.amodal_polygon) for s in order], before,
                [s.id for s in order], edit.image.width, edit.image.height)
        except geometry.PolygonError as exc:
            raise TeelabError(str(exc)) from None
        for rank, (shape, result) in enumerate(zip(order, restacked, strict=True)):
            shape.layer_order = rank
            if result.changed:
                edit.reshape(shape, result.visible)
            shape.amodal_polygon = result.full
            edit.set_class(shape, layer.name, "occluded" if result.covered else "top")
    return _run(ws, user, image_id, version, "set_layer_order", change)


def _class_of(edit: _Edit, shape: Shape, task: str) -> str | None:
    label = edit.label(shape, task)
    return edit.ws.catalog.class_name(label.class_id) if label is not None else None


def accept_all(ws: Workspace, user: str, image_id: int, version: int, min_score: float = 0.0,
               task: str | None = None) -> EditResult:
    """Accepts every proposed label (of ``task``, or of all tasks) scoring ``min_score`` or more."""
    def change(edit: _Edit) -> None:
        for shape in load_shapes(edit.session, edit.image.id):
            if shape.status == Review.REJECTED:
                continue
            for label in shape.labels:
                if (label.status == Review.PROPOSED and (label.score or 0.0) >= min_score
                        and (task is None or edit.ws.catalog.task_names[label.task_id] == task)):
                    label.status, label.updated_by, label.updated_at = Review.ACCEPTED, user, utcnow()
                    if shape.status == Review.PROPOSED:
                        shape.status = Review.ACCEPTED
    return _run(ws, user, image_id, version, "accept_all", change)


def mark_reviewed(ws: Workspace, user: str, image_id: int, version: int,
                  tasks: Sequence[str] | None = None) -> EditResult:
    """"Done": the image is reviewed and ``tasks`` (default all) count as labelled on it.
    Proposals still open for those tasks are accepted, because a person looked at them
    and kept them; otherwise a labelled task would miss them and teach false negatives."""
    names = list(tasks) if tasks is not None else [*ws.schema.names, ws.grasp_task.name]

    def change(edit: _Edit) -> None:
        task_ids = {edit.ws.catalog.task_ids[name] for name in names}
        states = {s.task_id: s for s in edit.image.task_states}
        for task_id in task_ids:
            if task_id in states:
                states[task_id].labelled = True
            else:
                edit.session.add(ImageTask(image_id=edit.image.id, task_id=task_id,
                                           labelled=True))
        for shape in load_shapes(edit.session, edit.image.id):
            for label in shape.labels:
                if label.status == Review.PROPOSED and label.task_id in task_ids \
                        and shape.status != Review.REJECTED:
                    label.status, label.updated_by, label.updated_at = Review.ACCEPTED, user, utcnow()
            if shape.status == Review.PROPOSED and any(lb.status in Review.BY_PERSON
                                                  for lb in shape.labels):
                shape.status = Review.ACCEPTED
        edit.image.status = ImageStatus.REVIEWED
    return _run(ws, user, image_id, version, "mark_reviewed", change)


# -- undo and redo ----------------------------------------------------------------------
def undo(ws: Workspace, user: str) -> EditResult | None:
    """Reverts ``user``'s last edit that is not undone; None where there is none."""
    return _replay(ws, user, "undo")


def redo(ws: Workspace, user: str) -> EditResult | None:
    """Re-applies ``user``'s last undone edit; None where there is none."""
    return _replay(ws, user, "redo")


def _replay(ws: Workspace, user: str, action: str) -> EditResult | None:
    with ws.write() as session:
        done, undone = audit.stacks(session, user)
        stack = done if action == "undo" else undone
        if not stack:
            return None
        target_id, expected_version = stack[-1]
        target = session.get(AuditEntry, target_id)
        if target.image_id is None:
            raise TeelabError(f"{action}: the image of edit {target_id} is gone")
        try:
            image = claim(session, target.image_id, expected_version, user)
        except StaleEditError:
            raise StaleEditError(f"cannot {action}: image {target.image_id} was changed by "
                                 f"someone else after your {target.action}") from None
        with audit.audited_change(session, ws, image, user, action, target_id=target_id) as done:
            audit.restore(session, image, target.before if action == "undo" else target.after)
        return EditResult(image.id, image.version, done.entry.id,
                          tuple(int(i) for i in done.new["shapes"]))
