"""Layer order that reshapes visible masks: the rule behind "bring to top" and "send down".

Each garment in a pile has a visible mask (its polygon) and, where known, its full
(amodal) outline: synthetic data knows it, and a person's drawing gives it (the outline
a garment had before a reorder cut it is kept as its full outline). Where two garments
swap places, the one now above takes back what its full outline covers of the other's
visible mask, and the one now below loses that overlap. Pairs that keep their order are
left alone, so an order nobody set is never taken as the truth about the rest of the pile.

A garment is ``occluded`` where a garment above covers part of its full outline; where
its full outline is unknown, where one above touches it (the old rule: visible masks of a
pile meet, they do not overlap).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labeller import geometry
from labeller.mask_ops import Frame

# Overlap (pixels, and share of the lower garment's full outline) that counts as covering.
COVER_MIN_PX = 12
COVER_MIN_SHARE = 0.002


@dataclass(frozen=True)
class PileShape:
    id: int
    visible: geometry.Rings
    full: geometry.Rings | None = None


@dataclass(frozen=True)
class Restacked:
    id: int
    visible: geometry.Rings  # unchanged rings where the mask did not change
    full: geometry.Rings | None
    covered: bool            # some garment above covers it: layer ``occluded``
    changed: bool            # its visible mask changed


def restack(shapes: Sequence[PileShape], before_top_first: Sequence[int],
            after_top_first: Sequence[int], width: int, height: int) -> list[Restacked]:
    """Every garment of ``after_top_first``, in that order, with its visible mask after
    the pairs whose order changed swapped their overlap. ``before_top_first`` is the order
    the masks were made for (ids missing from it count as below every garment in it)."""
    by_id = {s.id: s for s in shapes}
    boxes = [geometry.bbox(s.full or s.visible) for s in shapes]
    frame = Frame.around(boxes + [geometry.bbox(s.visible) for s in shapes], width, height)
    visible = {s.id: frame.mask(s.visible) for s in shapes}
    full = {s.id: frame.mask(s.full) | visible[s.id] if s.full else visible[s.id].copy()
            for s in shapes}
    old_rank = {shape_id: rank for rank, shape_id in enumerate(before_top_first)}
    new_rank = {shape_id: rank for rank, shape_id in enumerate(after_top_first)}
    start = {shape_id: mask.copy() for shape_id, mask in visible.items()}
    for upper in after_top_first:  # top down, so each garment settles before those below
        for lower in after_top_first[new_rank[upper] + 1:]:
            if old_rank.get(upper, len(old_rank)) > old_rank.get(lower, len(old_rank)):
                taken = full[upper] & visible[lower]
                visible[upper] |= taken
                visible[lower] &= ~full[upper]
    results = []
    for rank, shape_id in enumerate(after_top_first):
        shape = by_id[shape_id]
        changed = _differs(start[shape_id], visible[shape_id])
        if changed and not visible[shape_id].any():
            raise geometry.PolygonError(f"that order hides garment #{shape_id} completely")
        uppers = after_top_first[:rank]
        results.append(Restacked(
            id=shape_id,
            visible=frame.rings(visible[shape_id]) if changed else shape.visible,
            # A cut garment keeps the outline it had as its full one, to get it back later.
            full=shape.full or (shape.visible if changed else None),
            covered=_covered(shape, full, uppers, by_id, shape_id),
            changed=changed,
        ))
    return results


def top_first(garments: Sequence[tuple[int, int | None, str | None]]) -> list[int]:
    """Garment ids from the top of the pile down, from ``(id, layer order, layer class)``:
    a set layer order first, then garments labelled ``top`` above ``occluded`` ones, then
    by id."""
    def key(entry: tuple[int, int | None, str | None]):
        shape_id, order, layer = entry
        return (order is None, order or 0, layer == "occluded", shape_id)
    return [entry[0] for entry in sorted(garments, key=key)]


def _differs(before: np.ndarray, after: np.ndarray) -> bool:
    return int(np.count_nonzero(before ^ after)) > COVER_MIN_PX


def _covered(shape: PileShape, full: dict[int, np.ndarray], uppers: Sequence[int],
             by_id: dict[int, PileShape], shape_id: int) -> bool:
    if shape.full is None:
        return any(geometry.touch(by_id[u].visible, shape.visible) for u in uppers)
    mine = full[shape_id]
    least = max(COVER_MIN_PX, COVER_MIN_SHARE * int(mine.sum()))
    return any(int(np.count_nonzero(mine & full[u])) >= least for u in uppers)
