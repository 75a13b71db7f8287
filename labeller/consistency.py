"""Checks across tasks that no single-task tool makes: parts against garments, layers
against overlaps, the state head's mask against the layer head's, and states against parts.

Pure: one image's shapes in, findings out. The summary computes them at every write and
the image row keeps them (:func:`labeller.summary.refresh_image`); readers read those.

Masks are visible regions, so an ``occluded`` garment meets the garment on top of it at
an edge rather than overlapping it: "overlaps" below means overlaps or touches.
"""

from __future__ import annotations

from itertools import combinations

from labeller import geometry
from labeller.finding import Finding
from labeller.records import ShapeRecord
from labeller.schema import Schema

# A part counts as outside its garment when less than this much of it lies inside.
PART_INSIDE_MIN = 0.9
# Below this IoU the state and the layer head's masks of one garment disagree.
STATE_LAYER_IOU_MIN = 0.5
# Pixels between two visible masks that still count as one covering the other.
TOUCH_PX = 3.0
# Intersection over the smaller mask that counts as two garments overlapping.
OVERLAP_MIN = 0.02
TABLE = "table"
FLAT = "flat"
SLEEVE = "sleeve"


KINDS = ("part_outside_garment", "occluded_not_covered", "top_covered", "state_layer_mismatch",
         "flat_without_sleeve", "part_on_table")


def find_issues(shapes: list[ShapeRecord], schema: Schema,
                parts_labelled: bool = False) -> list[Finding]:
    """Every finding on one image. ``parts_labelled``: the parts task counts as labelled
    on this image even where it holds no part (so a flat shirt with no sleeve is an error)."""
    garment_task, layer_task, parts_task = schema.garment_task, schema.layer_task, schema.parts_task
    if garment_task is None:
        return []
    live = [s for s in shapes if not s.rejected]
    garments = [s for s in live if s.task == garment_task.name and s.label(garment_task.name)]
    by_id = {s.id: s for s in garments}
    parts = [s for s in live if parts_task and s.task == parts_task.name]
    findings: list[Finding] = []
    if parts_task:
        findings += _part_findings(parts, by_id, garment_task.name)
        findings += _flat_findings(garments, parts, garment_task.name, parts_task.name,
                                   layer_task.name if layer_task else None,
                                   parts_labelled or bool(parts))
    if layer_task:
        findings += _layer_findings(garments, garment_task.name, layer_task.name)
    return findings


def _part_findings(parts: list[ShapeRecord], garments: dict[int, ShapeRecord],
                   garment_task: str) -> list[Finding]:
    findings = []
    for part in parts:
        parent = garments.get(part.parent_id) if part.parent_id else None
        if parent is None:
            findings.append(Finding("part_outside_garment", (part.id,),
                                    f"part {part.id} belongs to no garment"))
            continue
        if parent.class_of(garment_task) == TABLE:
            findings.append(Finding("part_on_table", (part.id, parent.id),
                                    f"part {part.id} sits on table {parent.id}, not a garment"))
            continue
        inside = geometry.inside_fraction(part.polygon, parent.polygon)
        if inside < PART_INSIDE_MIN:
            findings.append(Finding("part_outside_garment", (part.id, parent.id),
                                    f"only {inside:.0%} of part {part.id} lies inside its "
                                    f"garment {parent.id}"))
    return findings


def _flat_findings(garments: list[ShapeRecord], parts: list[ShapeRecord], garment_task: str,
                   parts_task: str, layer_task: str | None, parts_known: bool) -> list[Finding]:
    if not parts_known:
        return []
    findings = []
    for garment in garments:
        if garment.class_of(garment_task) != FLAT:
            continue
        # An occluded flat shirt may have its sleeves under another one.
        if layer_task and garment.class_of(layer_task) == "occluded":
            continue
        if not any(p.parent_id == garment.id and p.class_of(parts_task) == SLEEVE for p in parts):
            findings.append(Finding("flat_without_sleeve", (garment.id,),
                                    f"garment {garment.id} is flat but has no sleeve"))
    return findings


def _layer_findings(garments: list[ShapeRecord], garment_task: str,
                    layer_task: str) -> list[Finding]:
    layered = [g for g in garments if g.class_of(garment_task) != TABLE and g.label(layer_task)]
    findings = []
    for garment in layered:
        label = garment.label(layer_task)
        if label.polygon is not None:
            iou = geometry.iou(garment.polygon, label.polygon)
            if iou < STATE_LAYER_IOU_MIN:
                findings.append(Finding("state_layer_mismatch", (garment.id,),
                                        f"the state and layer masks of garment {garment.id} "
                                        f"agree only to IoU {iou:.2f}"))
    others = [g for g in garments if g.class_of(garment_task) != TABLE]
    for garment in layered:
        if garment.class_of(layer_task) != "occluded":
            continue
        if not any(o.id != garment.id and geometry.touch(garment.polygon, o.polygon, TOUCH_PX)
                   for o in others):
            findings.append(Finding("occluded_not_covered", (garment.id,),
                                    f"garment {garment.id} is marked occluded but no other "
                                    "garment meets it"))
    tops = [g for g in layered if g.class_of(layer_task) == "top"]
    for a, b in combinations(layered, 2):
        if a.class_of(layer_task) != "top" and b.class_of(layer_task) != "top":
            continue
        ordered = a.layer_order is not None and b.layer_order is not None
        if ordered and a.layer_order != b.layer_order:
            upper, lower = (a, b) if a.layer_order < b.layer_order else (b, a)
            if lower in tops and geometry.touch(upper.polygon, lower.polygon, TOUCH_PX):
                findings.append(Finding("top_covered", (lower.id, upper.id),
                                        f"garment {lower.id} is marked top but garment "
                                        f"{upper.id} lies on it"))
        elif a in tops and b in tops and geometry.overlap_fraction(a.polygon, b.polygon) > OVERLAP_MIN:
            findings.append(Finding("top_covered", (a.id, b.id),
                                    f"garments {a.id} and {b.id} overlap and are both marked "
                                    "top; one of them covers the other"))
    return findings
