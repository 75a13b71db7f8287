"""A garment rendered on its own: colour, label maps and layer heights in a tight raster.

Scenes are built by dropping sprites onto a table in order; synthetic shirts and
garments cut out of real photos (paste mode) both arrive as sprites.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from labeller.synthetic import noise
from labeller.synthetic.fabric import Fabric, fabric_textures
from labeller.synthetic.fold import Folded, extent
from labeller.synthetic.labels import CONVENTIONS
from labeller.synthetic.polygons import crop_box
from labeller.synthetic.shirt import ShirtShape
from labeller.synthetic.states import part_codes

SUBPIXEL_BITS = 3

# Outline warp amplitude (fraction of body length) and wrinkle strength per state.
# Folded states keep the straight edges their folds give them (and skip the warp's cost).
WARP = {"flat": 0.012, "strip": 0.0, "fold-2": 0.0, "fold-4": 0.0, "fold-s": 0.0, "stack": 0.06}
WRINKLE = {"flat": 0.06, "strip": 0.05, "fold-2": 0.045, "fold-4": 0.04, "fold-s": 0.04, "stack": 0.13}


@dataclass
class Sprite:
    """One garment, ready to drop: every array is (h, w) or (h, w, 3)."""

    rgb: np.ndarray                # uint8 BGR
    mask: np.ndarray               # bool: the whole garment (amodal)
    height: np.ndarray             # uint8: own cloth layers under each pixel, 1 = single layer
    shade: np.ndarray              # float32 multiplicative shading (creases, wrinkles)
    parts: dict[str, np.ndarray] | None  # convention -> uint8 labels.MAP_* codes; None: unknown
    state: str
    history: list = field(default_factory=list)
    on_top: str | None = None
    source: str = "synthetic"


class GarmentMaker(Protocol):
    """Makes one garment sprite about ``length`` pixels long (a flat shirt's body length),
    in ``state`` and ``fabric`` where it can, no wider across than ``fit`` pixels."""

    def __call__(self, rng: np.random.Generator, length: float, state: str, fabric: Fabric | None = None,
                 fit: float | None = None) -> Sprite: ...


def rotation_about(centre: np.ndarray, angle: float, offset: np.ndarray) -> np.ndarray:
    """(3, 3) rotate by ``angle`` about ``centre``, then move ``centre`` to ``offset``."""
    c, s = np.cos(angle), np.sin(angle)
    m = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    m[:2, 2] = offset - m[:2, :2] @ centre
    return m


def _displacement(rng: np.random.Generator, h: int, w: int, amplitude: float,
                  pinches: int, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Sampling offsets (dx, dy), each (h, w) float32: smooth wobble plus pinch-gathers."""
    lh, lw = max(2, h // 8), max(2, w // 8)
    zoom = max(0.05, length / 8.0 / 64.0 * (2.0 if pinches else 1.0))
    dx = noise.crop(noise.smooth_bank(), rng, lh, lw, zoom) * (2.0 * amplitude / 8.0)
    dy = noise.crop(noise.smooth_bank(), rng, lh, lw, zoom) * (2.0 * amplitude / 8.0)
    if pinches:
        ys, xs = np.mgrid[0:lh, 0:lw].astype(np.float32)
        for _ in range(pinches):
            px, py = rng.uniform(0.25, 0.75) * lw, rng.uniform(0.25, 0.75) * lh
            radius = rng.uniform(0.25, 0.45) * length / 8.0
            pull = rng.uniform(0.25, 0.5) * np.exp(-((xs - px) ** 2 + (ys - py) ** 2) / radius ** 2)
            dx += (xs - px) * pull
            dy += (ys - py) * pull
    dx = cv2.resize(dx * 8.0, (w, h), interpolation=cv2.INTER_LINEAR)
    dy = cv2.resize(dy * 8.0, (w, h), interpolation=cv2.INTER_LINEAR)
    return dx, dy


def _wrinkles(rng: np.random.Generator, h: int, w: int, strength: float, length: float,
              creases: int = 0) -> np.ndarray:
    """Soft folds and crumple creases as a (h, w) brightness factor around 1, worked out at
    half size; ``creases`` straight old-fold lines (lit on one side, shaded on the other)
    across a flat-laid shirt."""
    hh, hw = max(2, h // 2), max(2, w // 2)
    soft = noise.crop(noise.smooth_bank(), rng, hh, hw, zoom=max(0.1, length / 220.0))
    ridges = noise.crop(noise.ridge_bank(), rng, hh, hw, zoom=max(0.1, length / 140.0))
    sign = 1.0 if rng.random() < 0.5 else -1.0
    shade = (1.0 + strength * (soft + sign * 0.8 * (ridges - 0.25))).astype(np.float32)
    if creases:
        lines = np.zeros((max(2, h // 4), max(2, w // 4)), np.float32)
        lh, lw = lines.shape
        for _ in range(creases):
            angle = rng.uniform(0, np.pi)
            cx, cy = rng.uniform(0.3, 0.7) * lw, rng.uniform(0.3, 0.7) * lh
            d = np.array([np.cos(angle), np.sin(angle)]) * (lw + lh)
            n = np.array([-d[1], d[0]]) / (lw + lh)
            for offset, value in ((-0.7, 0.06), (0.7, -0.06)):
                p0 = np.array([cx, cy]) + n * offset - d
                p1 = np.array([cx, cy]) + n * offset + d
                cv2.line(lines, tuple(int(v) for v in p0), tuple(int(v) for v in p1), value, 1, cv2.LINE_AA)
        shade += cv2.resize(cv2.GaussianBlur(lines, (0, 0), 0.8), (hw, hh), interpolation=cv2.INTER_LINEAR)
    return cv2.resize(shade, (w, h), interpolation=cv2.INTER_LINEAR)


def _round_off(index_map: np.ndarray, rgb: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Rounds a crumpled outline: corners melt, notches fill with the neighbouring cloth."""
    h, w = index_map.shape
    small = cv2.resize((index_map > 0).view(np.uint8) * np.uint8(255), (max(2, w // 4), max(2, h // 4)),
                       interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), max(0.6, radius / 4.0))
    soft = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR) > 127
    k = max(3, int(radius) * 2 + 1)
    kernel = np.ones((k, k), np.uint8)
    inside = (index_map > 0).view(np.uint8)
    filled = cv2.dilate(index_map, kernel)
    cv2.copyTo(index_map, inside, filled)
    filled[~soft] = 0
    colour = cv2.dilate(rgb, kernel)
    cv2.copyTo(rgb, inside, colour)
    return filled, colour


def _warp(index_map: np.ndarray, rgb: np.ndarray, rng: np.random.Generator, amplitude: float,
          state: str, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Wobbles the outline (and, for a stack, pinches and rounds it), moving colour and
    piece labels together so they stay in register."""
    h, w = index_map.shape
    dx, dy = _displacement(rng, h, w, amplitude, int(rng.integers(2, 5)) if state == "stack" else 0, length)
    dx += np.arange(w, dtype=np.float32)[None, :]
    dy += np.arange(h, dtype=np.float32)[:, None]
    grown = cv2.dilate(rgb, np.ones((3, 3), np.uint8))  # no dark fringe from the background
    cv2.copyTo(rgb, (index_map > 0).view(np.uint8), grown)
    warped = cv2.remap(index_map, dx, dy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    fixed, fraction = cv2.convertMaps(dx, dy, cv2.CV_16SC2)  # fixed-point maps: twice as fast
    colour = cv2.remap(grown, fixed, fraction, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    if state == "stack":
        warped, colour = _round_off(warped, colour, length * 0.035)
    if not warped.any():  # a garment a few pixels across can vanish in the warp
        return index_map, grown
    return warped, colour


def render_shirt(garment: Folded, state: str, shape: ShirtShape, fabric: Fabric,
                 rng: np.random.Generator, angle: float, scale: float = 1.0) -> Sprite:
    """Rasterises the folded pieces, rotated by ``angle`` radians and scaled by ``scale``, into a sprite."""
    pieces = sorted((p for p in garment.pieces if p.shows), key=lambda p: (p.layer, p.prio))
    if len(pieces) > 255:
        raise ValueError(f"{len(pieces)} pieces do not fit a uint8 piece map")
    ranks = {layer: i for i, layer in enumerate(sorted({p.layer for p in pieces}))}
    low, high = extent(pieces)
    drawn = shape.length * scale  # body length as drawn
    amplitude = WARP[state] * drawn
    margin = int(np.ceil(amplitude * (4.0 if state == "stack" else 2.5))) + 3
    corners = np.array([[low[0], low[1]], [high[0], low[1]], [high[0], high[1]], [low[0], high[1]]])
    place = rotation_about(0.5 * (low + high), angle, np.zeros(2))
    place[:2, :2] *= scale
    place[:2, 2] *= scale
    turned = corners @ place[:2, :2].T + place[:2, 2]
    place[:2, 2] += margin - turned.min(axis=0)
    size = np.ceil(turned.max(axis=0) - turned.min(axis=0)).astype(int) + 2 * margin
    w, h = int(size[0]), int(size[1])

    front, back, origin = fabric_textures(fabric, shape, rng, need_back=any(p.face < 0 for p in pieces))
    from_texture = np.eye(3)
    from_texture[:2, 2] = origin
    index_map = np.zeros((h, w), np.uint8)
    group_of = np.zeros(256, np.uint8)
    rank_of = np.zeros(256, np.uint8)
    groups: dict[tuple, list] = {}
    for index, piece in enumerate(pieces):
        poly = piece.polygon @ place[:2, :2].T + place[:2, 2]
        key = (np.round(piece.transform, 6).tobytes(), piece.face)
        group = groups.setdefault(key, [len(groups) + 1, piece, [], []])
        group[2].append(poly.min(axis=0))
        group[3].append(poly.max(axis=0))
        group_of[index + 1] = group[0]
        rank_of[index + 1] = ranks[piece.layer] + 1
        pts = np.round(poly * (1 << SUBPIXEL_BITS)).astype(np.int32)
        cv2.fillPoly(index_map, [pts], index + 1, cv2.LINE_8, SUBPIXEL_BITS)
    group_map = cv2.LUT(index_map, group_of)
    rgb = np.zeros((h, w, 3), np.uint8)
    for gid, piece, lows, highs in groups.values():
        x0, y0 = np.maximum(np.floor(np.min(lows, axis=0)).astype(int) - 1, 0)
        x1, y1 = np.minimum(np.ceil(np.max(highs, axis=0)).astype(int) + 2, (w, h))
        if x1 <= x0 or y1 <= y0:
            continue
        shift = np.eye(3)
        shift[:2, 2] = (-x0, -y0)
        m = (shift @ place @ piece.transform @ from_texture)[:2]
        tex = cv2.warpAffine(front if piece.face > 0 else back, m, (int(x1 - x0), int(y1 - y0)),
                             flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        cv2.copyTo(tex, (group_map[y0:y1, x0:x1] == gid).view(np.uint8), rgb[y0:y1, x0:x1])

    if amplitude > 0:
        index_map, rgb = _warp(index_map, rgb, rng, amplitude, state, drawn)
    if not index_map.any():  # a garment a few pixels across can vanish in the rasteriser
        index_map[h // 2, w // 2] = 1

    mask = index_map > 0
    crop = crop_box(mask)
    index_map = index_map[crop]
    parts = {}
    for k, convention in enumerate(CONVENTIONS):
        lut = np.zeros(256, np.uint8)
        for index, piece in enumerate(pieces):
            lut[index + 1] = part_codes(piece, garment, state)[k]
        parts[convention] = cv2.LUT(index_map, lut)
    mask = mask[crop]
    ch, cw = mask.shape
    creases = int(rng.choice([0, 0, 1, 2])) if state in ("flat", "strip") else 0
    shade = _wrinkles(rng, ch, cw, WRINKLE[state], drawn, creases)
    shade = cv2.scaleAdd(noise.white(rng, ch, cw, unit=True), fabric.grain / 150.0, shade)
    return Sprite(rgb=np.ascontiguousarray(rgb[crop]), mask=mask, height=cv2.LUT(index_map, rank_of),
                  shade=shade, parts=parts, state=state, history=list(garment.history),
                  on_top=garment.on_top)
