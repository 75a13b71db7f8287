"""Cloth appearance: colours, stripes, prints, rib, seams and weave, drawn in the flat
shirt's own coordinates so that folds carry them along.

Two textures per garment: the front face (with the print) and the back face (a
slightly different shade, no print). A folded-over piece shows the back one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from labeller.synthetic.cloth import Patch, PatchSource, photo_face
from labeller.synthetic.shirt import ShirtShape, shirt_regions, sleeve_polygon

# Common t-shirt colours, BGR.
PALETTE = (
    (245, 245, 245), (235, 238, 240), (30, 30, 32), (45, 42, 40), (128, 128, 130),
    (165, 160, 155), (90, 45, 25), (140, 80, 40), (60, 40, 170), (40, 40, 200),
    (50, 120, 40), (60, 140, 110), (40, 190, 230), (160, 120, 230), (200, 160, 110),
    (120, 170, 200), (70, 90, 110), (180, 190, 200), (110, 60, 120), (30, 100, 200),
)


@dataclass(frozen=True)
class Fabric:
    """How one garment looks. Colours are BGR floats 0..255."""

    base: tuple[float, float, float]
    back_shade: float                 # back face brightness relative to the front
    rib: tuple[float, float, float]   # collar and cuff rib
    stripe: tuple[float, float, float] | None
    stripe_period: float              # in units of shirt length
    stripe_duty: float
    print_kind: str | None            # None, "logo", "text", "graphic"
    grain: float                      # weave noise amplitude, grey levels
    photo: Patch | None = field(default=None, compare=False)  # real cloth instead of a drawn colour


# Share of shirts that get real cloth when a texture pool is given.
PHOTO_SHARE = 0.6
# A fold shows the garment's inside, which a photo never does: darker than the outside.
INSIDE_SHADE = 0.82


def _jitter(rng: np.random.Generator, colour, amount: float = 12.0) -> tuple[float, float, float]:
    c = np.clip(np.asarray(colour, np.float64) + rng.normal(0, amount, 3), 8, 250)
    return (float(c[0]), float(c[1]), float(c[2]))


def sample_fabric(rng: np.random.Generator, base=None, textures: PatchSource | None = None) -> Fabric:
    """A random fabric; ``base`` fixes the body colour (same-colour scenes); with ``textures``,
    :data:`PHOTO_SHARE` of the fabrics are real cloth from a photo."""
    if textures is not None and base is None and rng.random() < PHOTO_SHARE:
        patch = textures.sample(rng)
        colour = tuple(float(v) for v in cv2.mean(patch.rgb)[:3])
        return Fabric(base=colour, back_shade=float(rng.uniform(0.86, 0.95)) * INSIDE_SHADE, rib=colour,
                      stripe=None, stripe_period=0.05, stripe_duty=0.5, print_kind=None,
                      grain=float(rng.uniform(1.0, 3.0)), photo=patch)
    base = _jitter(rng, PALETTE[int(rng.integers(len(PALETTE)))]) if base is None else tuple(base)
    rib = base if rng.random() < 0.75 else _jitter(rng, PALETTE[int(rng.integers(len(PALETTE)))])
    stripe = None
    if rng.random() < 0.18:
        stripe = _jitter(rng, PALETTE[int(rng.integers(len(PALETTE)))])
    kinds = (None, None, "logo", "text", "graphic")
    return Fabric(base=base, back_shade=float(rng.uniform(0.86, 0.95)), rib=tuple(rib), stripe=stripe,
                  stripe_period=float(rng.uniform(0.025, 0.07)), stripe_duty=float(rng.uniform(0.3, 0.6)),
                  print_kind=kinds[int(rng.integers(len(kinds)))] if stripe is None else None,
                  grain=float(rng.uniform(3.0, 8.0)))


def material_box(s: ShirtShape, pad: float = 4.0) -> tuple[np.ndarray, tuple[int, int]]:
    """(origin xy, (height, width)) of the raster that holds the flat shirt."""
    points = np.vstack([r.polygon for r in shirt_regions(s)])
    low = np.floor(points.min(axis=0) - pad)
    high = np.ceil(points.max(axis=0) + pad)
    return low, (int(high[1] - low[1]), int(high[0] - low[0]))


def _poly(points: np.ndarray, origin: np.ndarray) -> list[np.ndarray]:
    return [np.round((points - origin) * 8).astype(np.int32)]


def _contrast(base) -> tuple[float, float, float]:
    light = float(np.mean(base)) > 128
    return (30.0, 30.0, 35.0) if light else (235.0, 235.0, 230.0)


def _draw_print(img: np.ndarray, kind: str, s: ShirtShape, origin: np.ndarray, fabric: Fabric,
                rng: np.random.Generator) -> None:
    """A chest print on the front face."""
    cx = -origin[0] + rng.uniform(-0.04, 0.04) * s.width
    cy = -origin[1] + rng.uniform(0.24, 0.36) * s.length
    size = rng.uniform(0.16, 0.3) * s.width
    ink = _jitter(rng, PALETTE[int(rng.integers(len(PALETTE)))], 30)
    if np.abs(np.subtract(ink, fabric.base)).sum() < 120:
        ink = _contrast(fabric.base)
    centre = (int(cx), int(cy))
    if kind == "logo":
        radius = max(2, int(size * 0.35))
        if rng.random() < 0.5:
            cv2.circle(img, centre, radius, ink, -1, cv2.LINE_AA)
            cv2.circle(img, centre, max(1, radius * 2 // 3), fabric.base, -1, cv2.LINE_AA)
            cv2.circle(img, centre, max(1, radius // 3), ink, -1, cv2.LINE_AA)
        else:
            pts = rng.uniform(-1, 1, (int(rng.integers(3, 6)), 2)) * radius + (cx, cy)
            cv2.fillPoly(img, [cv2.convexHull(pts.astype(np.int32))], ink, cv2.LINE_AA)
    elif kind == "text":
        letters = "ABCDEFGHJKLMNPRSTUVWXYZ"
        word = "".join(letters[int(i)] for i in rng.integers(0, len(letters), int(rng.integers(3, 7))))
        scale = max(0.2, size / (22.0 * len(word)))
        thick = max(1, int(round(scale * 2.2)))
        (tw, th), _ = cv2.getTextSize(word, cv2.FONT_HERSHEY_DUPLEX, scale, thick)
        cv2.putText(img, word, (int(cx - tw / 2), int(cy + th / 2)), cv2.FONT_HERSHEY_DUPLEX, scale,
                    ink, thick, cv2.LINE_AA)
    else:  # graphic: a block with shapes, like a band or photo print
        half = int(size * 0.5)
        cv2.rectangle(img, (centre[0] - half, centre[1] - half), (centre[0] + half, centre[1] + half),
                      ink, -1, cv2.LINE_AA)
        for _ in range(int(rng.integers(2, 5))):
            colour = _jitter(rng, PALETTE[int(rng.integers(len(PALETTE)))], 40)
            c = (centre[0] + int(rng.uniform(-0.6, 0.6) * half), centre[1] + int(rng.uniform(-0.6, 0.6) * half))
            cv2.circle(img, c, max(1, int(rng.uniform(0.15, 0.45) * half)), colour, -1, cv2.LINE_AA)


def _seam(img: np.ndarray, points: np.ndarray, origin: np.ndarray, colour, width: int) -> None:
    cv2.polylines(img, _poly(points, origin), False, colour, width, cv2.LINE_AA, shift=3)


def fabric_textures(fabric: Fabric, s: ShirtShape, rng: np.random.Generator, need_back: bool = True
                    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(front, back, origin): uint8 BGR rasters of both faces, and the material xy of pixel (0, 0).

    ``back`` is None unless ``need_back``. Weave grain is not drawn here: it goes into
    the sprite's shading, which costs one channel instead of six.
    """
    origin, (h, w) = material_box(s)
    if fabric.photo is not None:
        front = photo_face(fabric.photo, (h, w), s.length, rng)
        back = cv2.convertScaleAbs(front, alpha=fabric.back_shade) if need_back else None
    else:
        column = np.broadcast_to(np.asarray(fabric.base, np.float32), (h, 3)).copy()
        if fabric.stripe is not None:
            period = max(3.0, fabric.stripe_period * s.length)
            rows = np.arange(h, dtype=np.float32) + origin[1]
            column[((rows / period) % 1.0) < fabric.stripe_duty] = fabric.stripe
        front = _widen(column, w)
        back = _widen(column * fabric.back_shade, w) if need_back else None
    if fabric.print_kind is not None:
        _draw_print(front, fabric.print_kind, s, origin, fabric, rng)
    rib = np.asarray(fabric.rib, np.float32)
    dark = np.asarray(fabric.base) * 0.78
    band = max(1, int(round(s.band * 0.25)))
    regions = shirt_regions(s)
    collar_front, collar_back = regions[4].polygon, regions[5].polygon
    # Front: the rib around the scoop, and the inside of the back seen through it.
    cv2.fillPoly(front, _poly(collar_front, origin), _bgr(rib), cv2.LINE_AA, shift=3)
    inner = collar_front.copy()
    inner[:, 0] *= max(0.2, 1.0 - 2.2 * s.band / s.neck_width)
    inner[:, 1] = np.maximum(0.0, inner[:, 1] - s.band)
    cv2.fillPoly(front, _poly(inner, origin), _bgr(np.asarray(fabric.base) * fabric.back_shade * 0.72),
                 cv2.LINE_AA, shift=3)
    faces = [(front, 1.0)]
    if back is not None:
        cv2.fillPoly(back, _poly(collar_back, origin), _bgr(rib * fabric.back_shade), cv2.LINE_AA, shift=3)
        faces.append((back, fabric.back_shade))
    # Seams on both faces: hem, cuffs, shoulders, armholes.
    hem = regions[1].polygon[2:].copy()
    hem[:, 1] -= 0.03 * s.length
    for img, shade in faces:
        colour = _bgr(dark * shade)
        _seam(img, hem, origin, colour, band)
        for sign in (-1, 1):
            sleeve = sleeve_polygon(s, sign)
            inset = (sleeve[0] - sleeve[1]) / np.linalg.norm(sleeve[0] - sleeve[1]) * 0.08 * s.sleeve_length
            _seam(img, sleeve[1:3] + inset, origin, colour, band)
            _seam(img, np.array([regions[0].polygon[1 if sign > 0 else 0], sleeve[0]]), origin, colour, band)
            _seam(img, sleeve[[0, 3]], origin, colour, band)
    return front, back, origin


def _widen(column: np.ndarray, width: int) -> np.ndarray:
    """(h, 3) colours, one per row, to a (h, width, 3) uint8 image (cv2 is faster than broadcasting)."""
    return cv2.resize(column.astype(np.uint8)[:, None, :], (width, len(column)), interpolation=cv2.INTER_NEAREST)


def _bgr(colour) -> tuple[float, float, float]:
    return tuple(float(v) for v in colour)
