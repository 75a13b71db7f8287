"""The table top as garments land on it one after another, and where the next may go.

``Layout`` keeps the colour, who is visible where, both part maps, layer heights and
each garment's full (amodal) mask. The placement functions only propose positions;
every label follows from what ``drop`` actually paints.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from labeller.synthetic.labels import CONVENTIONS
from labeller.synthetic.sprite import Sprite

MAX_GARMENTS = 250  # garment ids are stored in a uint8 map


@dataclass
class Placed:
    sprite: Sprite
    x: int
    y: int

    @property
    def box(self) -> tuple[slice, slice]:
        h, w = self.sprite.mask.shape
        return slice(self.y, self.y + h), slice(self.x, self.x + w)


class Layout:
    """A table top of (h, w) pixels with garments dropped on it in order."""

    def __init__(self, table: np.ndarray):
        h, w = table.shape[:2]
        self.rgb = table.copy()
        self.ids = np.zeros((h, w), np.uint8)
        self.height = np.zeros((h, w), np.float32)
        self.shade = np.ones((h, w), np.float32)
        self.parts = {c: np.zeros((h, w), np.uint8) for c in CONVENTIONS}
        self.placed: list[Placed] = []
        self.visible: list[int] = []

    @property
    def shape(self) -> tuple[int, int]:
        return self.ids.shape

    def fits(self, sprite: Sprite, x: int, y: int, margin: int = 0) -> bool:
        h, w = sprite.mask.shape
        H, W = self.shape
        return x >= margin and y >= margin and x + w <= W - margin and y + h <= H - margin

    def lost_if_dropped(self, sprite: Sprite, x: int, y: int) -> np.ndarray:
        """Pixels each garment would lose (index i -> garment i) if ``sprite`` landed at (x, y)."""
        h, w = sprite.mask.shape
        under = self.ids[y:y + h, x:x + w][sprite.mask]
        return np.bincount(under, minlength=len(self.placed) + 1)[1:]

    def drop(self, sprite: Sprite, x: int, y: int) -> int:
        """Lays ``sprite`` over everything at (x, y); returns its garment index."""
        if len(self.placed) >= MAX_GARMENTS:
            raise ValueError("too many garments in one layout")
        index = len(self.placed)
        lost = self.lost_if_dropped(sprite, x, y)
        for i, count in enumerate(lost):
            self.visible[i] -= int(count)
        placed = Placed(sprite, x, y)
        box = placed.box
        m = sprite.mask.view(np.uint8)
        cv2.copyTo(sprite.rgb, m, self.rgb[box])
        cv2.copyTo(np.full(m.shape, index + 1, np.uint8), m, self.ids[box])
        cv2.copyTo(self.height[box] + sprite.height.astype(np.float32), m, self.height[box])
        cv2.copyTo(sprite.shade, m, self.shade[box])
        for convention, plane in self.parts.items():
            codes = sprite.parts[convention] if sprite.parts else np.zeros(m.shape, np.uint8)
            cv2.copyTo(codes, m, plane[box])
        self.placed.append(placed)
        self.visible.append(int(np.count_nonzero(m)))
        return index

    def amodal(self, index: int) -> np.ndarray:
        """Full-size bool mask of garment ``index`` as if nothing lay on it."""
        placed = self.placed[index]
        full = np.zeros(self.shape, bool)
        full[placed.box] = placed.sprite.mask
        return full

    def free_distance(self) -> np.ndarray:
        """Half-size (ceil(h/2), ceil(w/2)) float32 lower bound, in full-size pixels, on the
        distance from each 2x2 cell to the nearest garment pixel (a garment pixel marks its
        whole cell, so a distance may be under-stated by up to two pixels; placement
        settles overlaps exactly)."""
        H, W = self.shape
        taken = cv2.resize((self.ids > 0).view(np.uint8), ((W + 1) // 2, (H + 1) // 2),
                           interpolation=cv2.INTER_AREA)
        if not taken.any():
            return np.full(taken.shape, 1e6, np.float32)
        half = cv2.distanceTransform((taken == 0).view(np.uint8), cv2.DIST_L2, 3)
        return np.maximum(half * 2.0 - 2.0, 0.0)


def sample_points(mask: np.ndarray, stride: int = 2) -> np.ndarray:
    """(N, 2) int rows/cols: the outline of ``mask`` plus a sparse grid inside it."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    edge = np.vstack([c.reshape(-1, 2)[:, ::-1] for c in contours]) if contours else np.zeros((0, 2), int)
    inner = np.argwhere(mask[::stride, ::stride]) * stride
    return np.vstack([edge, inner])


def gap_at(distance: np.ndarray, points: np.ndarray, x: int, y: int) -> float:
    """Smallest distance from the sprite (its sample ``points`` at offset x, y) to the others,
    read off the half-size ``Layout.free_distance`` map."""
    return float(distance[(points[:, 0] + y) >> 1, (points[:, 1] + x) >> 1].min())


def place_apart(layout: Layout, sprite: Sprite, rng: np.random.Generator, gap: float,
                tries: int = 40) -> tuple[int, int] | None:
    """A random position at least ``gap`` pixels from every garment already down."""
    H, W = layout.shape
    h, w = sprite.mask.shape
    if h >= H or w >= W:
        return None
    distance = layout.free_distance()
    points = sample_points(sprite.mask)
    for _ in range(tries):
        x, y = int(rng.integers(0, W - w + 1)), int(rng.integers(0, H - h + 1))
        if gap_at(distance, points, x, y) >= gap + 1.5:
            return x, y
    return None


def _along(start: np.ndarray, step: np.ndarray, centre: np.ndarray, s: float) -> tuple[int, int]:
    """Top-left offset that puts the sprite's centre at ``start + s * step``."""
    p = np.round(start + s * step - centre).astype(int)
    return int(p[0]), int(p[1])


def place_touching(layout: Layout, sprite: Sprite, rng: np.random.Generator,
                   tries: int = 12) -> tuple[int, int] | None:
    """A position where ``sprite`` touches a garment already down without covering any.

    It slides in towards a random garment along a line from free table: a bisection on
    the half-size distances finds the first spot with a gap, then exact mask tests settle
    any overlap and close the last pixels of gap.
    """
    h, w = sprite.mask.shape
    distance = layout.free_distance()
    points = sample_points(sprite.mask, stride=3)
    centre = np.array([w / 2.0, h / 2.0])
    room = np.argwhere(distance >= 0.35 * min(h, w))  # half-size cells with space around them
    for _ in range(tries):
        anchor = layout.placed[int(rng.integers(len(layout.placed)))]
        ah, aw = anchor.sprite.mask.shape
        start = np.array([anchor.x + aw / 2.0, anchor.y + ah / 2.0])
        if len(room):  # head for free table, not off the edge
            target = room[int(rng.integers(len(room)))][::-1] * 2.0
            angle = np.arctan2(target[1] - start[1], target[0] - start[0]) + rng.normal(0.0, 0.2)
        else:
            angle = rng.uniform(0, 2 * np.pi)
        step = np.array([np.cos(angle), np.sin(angle)])
        near, far = 0.0, float(np.hypot(h, w) + np.hypot(ah, aw))
        while far > 1.0 and not layout.fits(sprite, *_along(start, step, centre, far)):
            far *= 0.9
        x, y = _along(start, step, centre, far)
        if not layout.fits(sprite, x, y) or gap_at(distance, points, x, y) < 1.0:
            continue
        for _ in range(14):  # smallest s that leaves a gap of at least one pixel
            mid = 0.5 * (near + far)
            x, y = _along(start, step, centre, mid)
            if layout.fits(sprite, x, y) and gap_at(distance, points, x, y) >= 1.0:
                far = mid
            else:
                near = mid
        x, y = _along(start, step, centre, far)
        if not layout.fits(sprite, x, y):
            continue
        for _ in range(6):  # the sampled points may miss a pixel: settle any overlap exactly
            if not layout.fits(sprite, x, y) or not layout.lost_if_dropped(sprite, x, y).any():
                break
            far += 1.0
            x, y = _along(start, step, centre, far)
        for _ in range(6):  # then close the gap the half-size distances left
            nx, ny = _along(start, step, centre, far - 1.0)
            if not layout.fits(sprite, nx, ny) or layout.lost_if_dropped(sprite, nx, ny).any():
                break
            far -= 1.0
            x, y = nx, ny
        if layout.fits(sprite, x, y) and not layout.lost_if_dropped(sprite, x, y).any():
            return x, y
    return None


def place_on_pile(layout: Layout, sprite: Sprite, rng: np.random.Generator, centre: np.ndarray,
                  spread: float, keep: float, tries: int = 10) -> tuple[int, int] | None:
    """A position near ``centre`` that leaves every garment below at least ``keep`` of itself visible."""
    H, W = layout.shape
    h, w = sprite.mask.shape
    if h >= H or w >= W:
        return None
    area = [p.sprite.mask.sum() for p in layout.placed]
    for _ in range(tries):
        angle = rng.uniform(0, 2 * np.pi)
        radius = spread * np.sqrt(rng.uniform(0.05, 1.0))
        cx = centre[0] + radius * np.cos(angle) - w / 2.0
        cy = centre[1] + radius * np.sin(angle) - h / 2.0
        x = int(np.clip(round(cx), 0, W - w))
        y = int(np.clip(round(cy), 0, H - h))
        lost = layout.lost_if_dropped(sprite, x, y)
        left = np.asarray(layout.visible) - lost
        if all(left[i] >= keep * area[i] for i in range(len(area))):
            return x, y
    return None
