"""The window a garment's crop takes, one rule for training (``PartsCropDataset``) and
prediction (:mod:`model.parts_crops`), so that a garment's parts are seen at the same scale
both times."""

from __future__ import annotations

import numpy as np

# Each side of a garment's box grows by this share of the box, so the crop shows its edge.
CROP_MARGIN = 0.15


def crop_window(box, margin: float, width: int, height: int) -> tuple[int, int, int, int] | None:
    """The (x0, y0, x1, y1) pixel window around ``box`` (x1, y1, x2, y2) grown by ``margin``
    of its size on each side and clipped to the image (``width`` / ``height`` 0: unknown, not
    clipped there); None when under 2 pixels either way."""
    x1, y1, x2, y2 = (float(v) for v in box)
    dx, dy = (x2 - x1) * margin, (y2 - y1) * margin
    left, top = max(0, int(np.floor(x1 - dx))), max(0, int(np.floor(y1 - dy)))
    right = min(width or int(np.ceil(x2 + dx)), int(np.ceil(x2 + dx)))
    bottom = min(height or int(np.ceil(y2 + dy)), int(np.ceil(y2 + dy)))
    if right - left < 2 or bottom - top < 2:
        return None
    return left, top, right, bottom
