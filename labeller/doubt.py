"""How unsure the model is of an image: the key of the ``uncertain`` queue order.

Computed once, when the image is pre-annotated, from what the model said about it, and
stored in the image's ``doubt`` column (0 sure .. 1 unsure), so the queue reads one
indexed column. Four signs, each 0..1, averaged over those the predictions carry:

- ``class``: per proposal, ``1 - score`` or ``1 - margin`` (the best class score less the
  second best), whichever is larger: a low score or a near tie between two classes;
- ``mask``: per mask, ``1 - quality`` (how many of its pixels sit near probability 0.5);
- ``layers``: how much the state and layer shapes disagree: per garment that the layer task
  labels, ``1 - IoU`` of the layer head's shape with the garment's (1 where the layer head
  gave none), and 1 for each layer prediction that labels no garment;
- ``low``: the share of detections that scored under the proposal threshold:
  ``low / (low + proposals)``: many low-confidence guesses.

An image on which the model proposed nothing at all gets 1: it was imported to be
labelled, and the model found nothing on it.
"""

from __future__ import annotations

from collections.abc import Sequence
from statistics import fmean

NOTHING_FOUND = 1.0


def sign_values(proposals: Sequence, layer_agreement: Sequence[float] | None = None,
                low_confidence: int | None = None) -> dict[str, float]:
    """The signs above for one image's ``proposals`` (objects with ``score`` and optional
    ``margin`` and ``mask_quality``); ``layer_agreement`` per garment the layer task labels
    (IoU of the two shapes, 0 where they do not meet); ``low_confidence`` the count of
    detections under the threshold, where the model reported it."""
    signs: dict[str, float] = {}
    if proposals:
        signs["class"] = fmean(max(1.0 - p.score, 1.0 - p.margin if p.margin is not None else 0.0)
                               for p in proposals)
        qualities = [p.mask_quality for p in proposals if p.mask_quality is not None]
        if qualities:
            signs["mask"] = 1.0 - fmean(qualities)
    if layer_agreement:
        signs["layers"] = 1.0 - fmean(layer_agreement)
    if low_confidence is not None and (low_confidence or proposals):
        signs["low"] = low_confidence / (low_confidence + len(proposals))
    return {name: min(max(value, 0.0), 1.0) for name, value in signs.items()}


def image_doubt(proposals: Sequence, layer_agreement: Sequence[float] | None = None,
                low_confidence: int | None = None) -> float:
    """The image's doubt, 0..1 (see the module's description)."""
    if not proposals:
        return NOTHING_FOUND
    return fmean(sign_values(proposals, layer_agreement, low_confidence).values())
