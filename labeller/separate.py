"""Separate by click: cut one garment out of a mask that covers several.

A watershed inside the blob, seeded from the click and from the blob's far side: the
middle of the garment that a flood from the click reaches only over the highest pass. The
flood runs over an elevation that is low deep inside a garment and high where the blob
narrows or the photo shows an edge, so the two floods meet at the neck where two
garments touch, or along the crease where one lies on the other. Same-coloured shirts
have no colour edge between them; the blob's shape still narrows there.

Pure numpy and OpenCV, no model; on a working copy at most :data:`WORK_SIDE` pixels a
side, so a click costs a fraction of a second.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import cv2
import numpy as np

from labeller import geometry
from labeller.mask_ops import MIN_PIECE_PX, Frame

WORK_SIDE = 256
EDGE_WEIGHT = 1.5  # how much a photo edge counts against the blob's narrowing
TEXTURE_WINDOW = 15  # working-copy pixels: a couple of periods of a shirt's stripes
SEED_SHARE = 0.3   # a seed disc's radius, as a share of its depth inside the blob
SEED_CAP = 0.04    # and at most this share of the working copy's longer side
MIN_PASS = 0.08    # a basin this little below its pass is the same garment, not another


class SeparateError(ValueError):
    """The click cannot separate anything; the message says why."""


@dataclass(frozen=True)
class Separated:
    cut: geometry.Rings   # the garment under the click
    rest: geometry.Rings  # everything else the blob covered


def separate(pixels_rgb: np.ndarray, rings: geometry.Rings, click: tuple[float, float],
             width: int, height: int) -> Separated:
    """Cuts the garment under ``click`` out of the blob ``rings``. ``pixels_rgb`` is the
    photo at any size (it is scaled to the ``width`` x ``height`` of the polygons)."""
    frame = Frame.around([geometry.bbox(rings)], width, height, margin=3)
    blob_full = frame.mask(rings)
    cx, cy = frame.local([click])[0]
    if not (0 <= int(cy) < frame.height and 0 <= int(cx) < frame.width) \
            or not blob_full[int(cy), int(cx)]:
        raise SeparateError("click inside the selected shape")
    scale = min(1.0, WORK_SIDE / max(frame.width, frame.height))
    size = (max(1, round(frame.width * scale)), max(1, round(frame.height * scale)))
    blob = cv2.resize(blob_full.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    photo = _photo_window(pixels_rgb, frame, width, height, size)
    seed = (min(size[0] - 1, int(cx * scale)), min(size[1] - 1, int(cy * scale)))
    if not blob[seed[1], seed[0]]:
        blob[seed[1], seed[0]] = True
    height_map = elevation(blob, photo)
    labels = flood(height_map, blob, *seeds(blob, height_map, seed))
    cut_small = _tidy(labels == 1)
    cut = cv2.resize(cut_small.astype(np.uint8), (frame.width, frame.height),
                     interpolation=cv2.INTER_LINEAR) > 0
    cut &= blob_full
    rest = blob_full & ~cut
    if cut.sum() < MIN_PIECE_PX or rest.sum() < MIN_PIECE_PX:
        raise SeparateError("found only one garment under the click")
    return Separated(frame.rings(_largest(cut)), frame.rings(rest))


def _photo_window(pixels_rgb: np.ndarray, frame: Frame, width: int, height: int,
                  size: tuple[int, int]) -> np.ndarray:
    """The photo under ``frame``, at the working ``size``, as float Lab."""
    k_x, k_y = pixels_rgb.shape[1] / width, pixels_rgb.shape[0] / height
    x0, y0 = int(frame.x0 * k_x), int(frame.y0 * k_y)
    x1 = max(x0 + 1, int(round((frame.x0 + frame.width) * k_x)))
    y1 = max(y0 + 1, int(round((frame.y0 + frame.height) * k_y)))
    window = np.ascontiguousarray(pixels_rgb[y0:y1, x0:x1])
    window = cv2.resize(window, size, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(window, cv2.COLOR_RGB2LAB).astype(np.float32)


def _edges(features: np.ndarray, blob: np.ndarray, sigma: float) -> np.ndarray:
    """Edges of a feature image at one scale, 0..1 (1: the blob's strongest)."""
    smooth = cv2.GaussianBlur(features, (0, 0), sigma)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    edges = np.sqrt((gx * gx + gy * gy).sum(axis=2))
    inside = edges[blob]
    top = float(np.percentile(inside, 99)) if inside.size else 0.0
    return np.clip(edges / top, 0.0, 1.0) if top > 0 else np.zeros_like(edges)


def texture(photo_lab: np.ndarray, window: int = TEXTURE_WINDOW) -> np.ndarray:
    """Each pixel's neighbourhood as colour mean and spread: a striped or printed shirt
    is one even texture, its border with another garment a change of texture."""
    mean = cv2.blur(photo_lab, (window, window))
    spread = np.sqrt(np.maximum(cv2.blur(photo_lab * photo_lab, (window, window)) - mean ** 2,
                                0.0))
    return np.concatenate([mean, spread], axis=2)


def elevation(blob: np.ndarray, photo_lab: np.ndarray) -> np.ndarray:
    """0 deep inside the blob, towards 1 where it narrows, plus the photo's edges. An edge
    counts where the colour and the texture around it change alike: stripes and prints
    are edges of colour only."""
    depth = cv2.distanceTransform(blob.astype(np.uint8), cv2.DIST_L2, 5)
    narrow = 1.0 - depth / max(float(depth.max()), 1e-6)
    edges = np.minimum(_edges(photo_lab, blob, 1.5), _edges(texture(photo_lab), blob, 2.0))
    return narrow + EDGE_WEIGHT * edges


def _flood(height: np.ndarray, inside: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Priority flood from the labelled pixels over ``inside``: every pixel takes the label
    of the seed that reaches it over the lowest pass. Fills ``labels`` in place and returns
    each pixel's pass level (the highest ``height`` on its way from its seed)."""
    h, w = height.shape
    flat_height, flat_labels = height.ravel(), labels.ravel()
    level = np.full(h * w, np.inf, np.float32)
    open_ = inside.ravel() & (flat_labels == 0)
    queue: list[tuple[float, int]] = []
    for index in np.flatnonzero(flat_labels):
        level[index] = flat_height[index]
        heapq.heappush(queue, (float(flat_height[index]), int(index)))
    while queue:
        reached, index = heapq.heappop(queue)
        y, x = divmod(index, w)
        for ny, nx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
            if 0 <= ny < h and 0 <= nx < w:
                neighbour = ny * w + nx
                if open_[neighbour]:
                    open_[neighbour] = False
                    flat_labels[neighbour] = flat_labels[index]
                    level[neighbour] = max(reached, float(flat_height[neighbour]))
                    heapq.heappush(queue, (float(level[neighbour]), neighbour))
    return level.reshape(h, w)


def _disc(shape: tuple[int, int], centre: tuple[int, int], radius: int) -> np.ndarray:
    seed = np.zeros(shape, np.uint8)
    cv2.circle(seed, centre, max(1, radius), 1, thickness=-1)
    return seed.astype(bool)


def seeds(blob: np.ndarray, height: np.ndarray,
          click: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Seed masks for the clicked garment and for the rest.

    A flood from the click says how high one must climb to reach each pixel. The rest's
    seed is the pixel lying deepest below that climb: the bottom of the basin behind the
    highest pass, the middle of another garment. A flood back from there gives the
    clicked garment's seed the same way, among the pixels the click reaches without a
    climb (so a click near a garment's edge still seeds its middle).
    """
    depth = cv2.distanceTransform(blob.astype(np.uint8), cv2.DIST_L2, 5)
    cap = max(1, int(SEED_CAP * max(blob.shape)))
    radius = lambda x, y: int(min(cap, SEED_SHARE * depth[y, x]))  # noqa: E731
    from_click = np.zeros(blob.shape, np.uint8)
    from_click[click[1], click[0]] = 1
    behind = np.where(blob, _flood(height, blob, from_click) - height, -np.inf)
    fy, fx = _bottom(behind, behind >= MIN_PASS)
    from_far = np.zeros(blob.shape, np.uint8)
    from_far[fy, fx] = 1
    back = np.where(blob, _flood(height, blob, from_far) - height, -np.inf)
    own = blob & (behind < MIN_PASS)  # what the click reaches without a climb
    deep = own & (back >= MIN_PASS)
    ny, nx = _bottom(back, deep) if deep.any() else np.unravel_index(
        int(np.argmax(np.where(own, back, -np.inf))), back.shape)
    near = _disc(blob.shape, click, 1) | _disc(blob.shape, (int(nx), int(ny)), radius(nx, ny))
    far = _disc(blob.shape, (int(fx), int(fy)), radius(fx, fy))
    return near & blob & ~far, far & blob


def _bottom(behind: np.ndarray, basins: np.ndarray) -> tuple[int, int]:
    """(row, col) of the deepest pixel of the largest of ``basins`` (a print on a shirt
    makes a small, deep basin; another garment a large one)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(basins.astype(np.uint8), 4)
    if count <= 1:
        raise SeparateError("found only one garment under the click")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    row, col = np.unravel_index(int(np.argmax(np.where(labels == largest, behind, -np.inf))),
                                behind.shape)
    return int(row), int(col)


def flood(height: np.ndarray, inside: np.ndarray, first: np.ndarray,
          second: np.ndarray) -> np.ndarray:
    """A priority-flood watershed: every pixel of ``inside`` gets label 1 or 2, whichever
    seed reaches it over the lower pass of ``height``."""
    labels = np.zeros(height.shape, np.uint8)
    labels[first], labels[second] = 1, 2
    _flood(height, inside, labels)
    return labels


def _tidy(mask: np.ndarray) -> np.ndarray:
    """The cut-out as one filled piece with a smooth edge."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    opened = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, kernel) > 0
    return _largest(opened if opened.any() else mask)


def _largest(mask: np.ndarray) -> np.ndarray:
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
    if count <= 1:
        return mask
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == biggest
