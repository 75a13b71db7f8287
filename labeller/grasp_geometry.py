"""Mask geometry for grasp rules: centres, peaks, far corners and axis ends of a region.

Every function works on a bool (h, w) region cropped around one garment and returns
points as (x, y) float arrays in that crop, at pixel centres (column + 0.5, row + 0.5).
"""

from __future__ import annotations

import cv2
import numpy as np

from labeller.grasp_profile import AXIS_TOP_STEP

# Share of the extent at each end whose width says which end has the shoulders.
AXIS_END_BAND = 0.2
# The collar's centre lies this share of the way from the bottom half's centre to the top
# half's, beyond the top half's centre (flat shirt: halves' centres at 0.24 and 0.75 of
# the body length, the collar's at about 0.05, so 0.37; a point past the neckline settles
# back onto the cloth). A strip's halves lie closer together: on the true halves of a
# tuning set (`teelab synth /tmp/g2 --n 100 --seed 19 --imgsz 320`, collars left out),
# 0.37 put 23 % of strips' points within PCK's 5 %, 0.45-0.6 put 91-95 % and flat shirts
# stayed at 96 % from 0.37 to 0.7; 0.5 is the middle of that plateau.
HALVES_STEP = 0.5


def pixels(region: np.ndarray) -> np.ndarray:
    """(N, 2) pixel centres (x, y) of the region's pixels."""
    rows, cols = np.nonzero(region)
    return np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float64)


def centroid(region: np.ndarray) -> np.ndarray:
    m = cv2.moments(region.view(np.uint8), binaryImage=True)
    if m["m00"] == 0:
        return np.zeros(2)
    return np.array([m["m10"] / m["m00"] + 0.5, m["m01"] / m["m00"] + 0.5])


def inside_distance(region: np.ndarray) -> np.ndarray:
    """Per pixel, the distance to the nearest pixel outside the region (the crop's border
    counts as outside, so an edge cut by the image is an edge too)."""
    padded = np.pad(region.astype(np.uint8), 1)
    return cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]


def settle(point: np.ndarray, region: np.ndarray, margin: float,
           distance: np.ndarray | None = None) -> np.ndarray | None:
    """The region's pixel nearest ``point`` that lies at least ``margin`` inside it, or
    its innermost pixel when no pixel is that deep; None for an empty region."""
    distance = inside_distance(region) if distance is None else distance
    deepest = float(distance.max(initial=0.0))
    if deepest < 1.0:
        return None
    deep = distance >= min(margin, deepest)
    col, row = int(np.clip(point[0], 0, deep.shape[1] - 1)), int(np.clip(point[1], 0, deep.shape[0] - 1))
    if deep[row, col]:  # already deep enough: the usual case, and no search
        return np.array([col + 0.5, row + 0.5])
    candidates = pixels(deep)
    return candidates[int(np.argmin(((candidates - point) ** 2).sum(axis=1)))]


def peak(region: np.ndarray) -> np.ndarray | None:
    """The region's innermost pixel: where most cloth surrounds the gripper."""
    distance = inside_distance(region)
    if distance.max(initial=0.0) < 1.0:
        return None
    row, col = np.unravel_index(int(np.argmax(distance)), distance.shape)
    return np.array([col + 0.5, row + 0.5])


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre, major unit vector, minor unit vector) of a point set."""
    centre = points.mean(axis=0)
    if len(points) < 3:
        return centre, np.array([1.0, 0.0]), np.array([0.0, 1.0])
    _, vectors = np.linalg.eigh(np.cov((points - centre).T))
    return centre, vectors[:, 1], vectors[:, 0]


def farthest(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return points[int(np.argmax(((points - origin) ** 2).sum(axis=1)))]


def far_corners(region: np.ndarray, origin: np.ndarray) -> list[np.ndarray] | None:
    """Two corners: the region's pixel farthest from ``origin`` (the garment's centre), then
    the one farthest from both ``origin`` and that first corner (the hem's other corner,
    not the first one's neighbour on the half line). Left one first."""
    points = pixels(region)
    if len(points) < 2:
        return None
    reach = np.sqrt(((points - origin) ** 2).sum(axis=1))
    first = points[int(np.argmax(reach))]
    second = points[int(np.argmax(reach + np.sqrt(((points - first) ** 2).sum(axis=1))))]
    return sorted([first, second], key=lambda p: (p[0], p[1]))


def extremes(region: np.ndarray) -> list[np.ndarray] | None:
    """The region's two end pixels along its major axis, left one first."""
    points = pixels(region)
    if len(points) < 2:
        return None
    centre, major, _ = principal_axes(points)
    along = (points - centre) @ major
    ends = [points[int(np.argmin(along))], points[int(np.argmax(along))]]
    return sorted(ends, key=lambda p: (p[0], p[1]))


def opposite(region: np.ndarray, centre: np.ndarray, point: np.ndarray) -> np.ndarray | None:
    """The region's pixel reaching farthest from ``centre`` away from ``point``: the other
    sleeve's end when ``point`` is one sleeve's end."""
    points = pixels(region)
    direction = centre - point
    if len(points) == 0 or not np.any(direction):
        return None
    return points[int(np.argmax((points - centre) @ direction))]


def axis_top(region: np.ndarray, step: float = AXIS_TOP_STEP) -> np.ndarray | None:
    """Where a collar would be from the outline alone: on the major axis, ``step`` of the
    length in from the end that is wider across (shoulders and sleeves are wider than the
    hem)."""
    points = pixels(region)
    if len(points) < 3:
        return None
    centre, major, minor = principal_axes(points)
    along, across = (points - centre) @ major, (points - centre) @ minor
    low, high = float(along.min()), float(along.max())
    band = AXIS_END_BAND * (high - low)

    def width(sel: np.ndarray) -> float:
        return float(across[sel].max() - across[sel].min()) if sel.any() else 0.0

    top_is_high = width(along >= high - band) >= width(along <= low + band)
    end = high - step * (high - low) if top_is_high else low + step * (high - low)
    return centre + end * major


def beyond(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """Where the collar would be from the two halves: past the top half's centre, away
    from the bottom half's."""
    upper = centroid(top)
    return upper + HALVES_STEP * (upper - centroid(bottom))


def diagonal(region: np.ndarray) -> float:
    """The size of a region: its bounding box's diagonal in pixels."""
    rows, cols = np.nonzero(region)
    if len(rows) == 0:
        return 0.0
    return float(np.hypot(rows.max() - rows.min() + 1, cols.max() - cols.min() + 1))
