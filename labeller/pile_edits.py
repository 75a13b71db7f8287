"""The pile tools as edits: split, merge, brush and eraser, separate by click.

Each is one audited edit of :mod:`labeller.edits` (one transaction, one audit row, the
image version checked), so undo and the stale-edit check work as for any other edit.
The geometry is in :mod:`labeller.mask_ops` and :mod:`labeller.separate`; the layer
order's reshaping is in :func:`labeller.edits.set_layer_order`.

A new piece is a person's shape with the labels of the shape it came from (same classes,
statuses and scores), ready to reclassify; a garment's parts follow the piece they lie
in. A piece of a blob has no known full outline.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from common.errors import TeelabError
from db.models import Shape
from labeller import geometry, mask_ops, separate
from labeller.edits import EditResult, _Edit, _reject_shape, _run
from labeller.records import load_shapes
from labeller.shapes import new_label, new_shape
from labeller.workspace import Workspace

Point = tuple[float, float]


def _geometry(make: Callable[[], object]):
    """Runs a geometry rule; its refusal becomes the edit's clear error."""
    try:
        return make()
    except (geometry.PolygonError, separate.SeparateError) as exc:
        raise TeelabError(str(exc)) from None


def _piece(edit: _Edit, original: Shape, rings: geometry.Rings) -> Shape:
    """A new shape beside ``original`` with its labels, for one piece of it."""
    shape = new_shape(edit.image, original.task_id, rings, source="person", status="edited",
                      user=edit.user, parent_id=original.parent_id)
    for label in original.labels:
        copy = new_label(shape, label.task_id, label.class_id, source=label.source,
                         status=label.status, user=edit.user,
                         model_version_id=label.model_version_id, score=label.score,
                         extra=dict(label.extra or {}))
        copy.proposed_class_id = label.proposed_class_id
    edit.session.flush()
    return shape


def _rehome_parts(edit: _Edit, pieces: Sequence[Shape], parents: set[int]) -> None:
    """Each part of a garment in ``parents`` goes to the piece holding most of it."""
    for part in load_shapes(edit.session, edit.image.id):
        if part.parent_id in parents:
            inside = [geometry.inside_fraction(part.polygon, p.polygon) for p in pieces]
            part.parent_id = pieces[int(np.argmax(inside))].id


def _cut(edit: _Edit, shape: Shape, pieces: list[geometry.Rings]) -> None:
    """``shape`` keeps the first piece; every other piece becomes a shape of its own."""
    edit.reshape(shape, pieces[0])
    shape.amodal_polygon = None
    made = [shape] + [_piece(edit, shape, rings) for rings in pieces[1:]]
    _rehome_parts(edit, made, {shape.id})
    edit.created.extend(s.id for s in made)


def split_shape(ws: Workspace, user: str, image_id: int, version: int, shape_id: int,
                line: Sequence[Point]) -> EditResult:
    """Splits a shape along a polyline drawn across it (its ends are extended).
    ``shape_ids`` holds every piece, the largest (which keeps the shape's id) first."""
    def change(edit: _Edit) -> None:
        shape = edit.shape(shape_id)
        image = edit.image
        pieces = _geometry(lambda: mask_ops.split(shape.polygon, line, image.width,
                                                  image.height))
        _cut(edit, shape, pieces)
    return _run(ws, user, image_id, version, "split", change)


def merge_shapes(ws: Workspace, user: str, image_id: int, version: int, keep_id: int,
                 other_id: int) -> EditResult:
    """Merges shape ``other_id`` into ``keep_id`` (same task): one outline covering both,
    the labels of ``keep_id``, the parts of both. A model proposal merged away is kept as
    rejected, as a deleted one is."""
    def change(edit: _Edit) -> None:
        keep, other = edit.shape(keep_id), edit.shape(other_id)
        if keep.id == other.id:
            raise TeelabError("select two different shapes to merge (shift+click the second)")
        if keep.task_id != other.task_id:
            raise TeelabError(f"merge needs two shapes of one task, not a "
                              f"{edit.task_name(keep)} and a {edit.task_name(other)}")
        image = edit.image
        full = (_geometry(lambda: mask_ops.merge(keep.amodal_polygon, other.amodal_polygon,
                                                 image.width, image.height))
                if keep.amodal_polygon and other.amodal_polygon else None)
        edit.reshape(keep, _geometry(lambda: mask_ops.merge(keep.polygon, other.polygon,
                                                            image.width, image.height)))
        keep.amodal_polygon = full
        for part in load_shapes(edit.session, image.id):
            if part.parent_id == other.id:
                part.parent_id = keep.id
        edit.session.flush()
        if other.source == "model":
            _reject_shape(edit, other)
        else:
            edit.session.delete(other)
        edit.created.append(keep.id)
    return _run(ws, user, image_id, version, "merge", change)


def paint_shape(ws: Workspace, user: str, image_id: int, version: int, shape_id: int,
                stroke: Sequence[Point], radius: float, erase: bool = False) -> EditResult:
    """One brush stroke (a round brush of ``radius`` pixels along ``stroke``) added to the
    shape, or with ``erase`` taken away. A stroke is one edit, undone as one."""
    if not 0.5 <= radius <= 10_000:
        raise TeelabError(f"brush radius {radius!r} is out of range")

    def change(edit: _Edit) -> None:
        shape = edit.shape(shape_id)
        image = edit.image
        rings = _geometry(lambda: mask_ops.paint(shape.polygon, stroke, radius, erase,
                                                 image.width, image.height))
        edit.reshape(shape, rings)
        if shape.amodal_polygon and not erase:  # the whole garment still holds what shows
            shape.amodal_polygon = mask_ops.merge(shape.amodal_polygon, rings, image.width,
                                                  image.height)
    return _run(ws, user, image_id, version, "erase" if erase else "brush", change)


def separate_shape(ws: Workspace, user: str, image_id: int, version: int, shape_id: int,
                   click: Point, pixels_rgb: np.ndarray) -> EditResult:
    """Cuts the garment under ``click`` out of a shape that covers several (see
    :mod:`labeller.separate`; ``pixels_rgb`` is the photo at any size). The shape keeps
    the cut-out; the rest becomes a second shape with the same labels, to review."""
    def change(edit: _Edit) -> None:
        shape = edit.shape(shape_id)
        image = edit.image
        result = _geometry(lambda: separate.separate(pixels_rgb, shape.polygon, click,
                                                     image.width, image.height))
        _cut(edit, shape, [result.cut, result.rest])
    return _run(ws, user, image_id, version, "separate", change)
