"""Whole scenes, one per kind: a table, garments dropped in order, light and camera.

Labels are read off what was painted: a garment is ``occluded`` exactly when a garment
dropped after it covers some of its pixels, and every mask is what the camera sees.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from labeller.synthetic import shading
from labeller.synthetic.camera import camera_effects
from labeller.synthetic.cloth import PatchSource
from labeller.synthetic.fabric import PALETTE, Fabric, sample_fabric
from labeller.synthetic.fold import extent, scale_garment
from labeller.synthetic.labels import CONVENTIONS, SCENE_KINDS, STATES
from labeller.synthetic.layout import Layout, place_apart, place_on_pile, place_touching
from labeller.synthetic.shirt import sample_shape
from labeller.synthetic.sprite import GarmentMaker, Sprite, render_shirt
from labeller.synthetic.states import fold_garment
from labeller.synthetic.table import make_light, make_room, make_table

STATE_WEIGHTS = np.array([0.24, 0.13, 0.15, 0.12, 0.11, 0.25])
PILE_STATE_WEIGHTS = np.array([0.3, 0.08, 0.12, 0.08, 0.07, 0.35])
# Folded states cover less table, so they are drawn from a larger shirt.
SIZE_BOOST = {"flat": 1.0, "strip": 1.1, "fold-2": 1.25, "fold-4": 1.7, "fold-s": 1.6, "stack": 1.7}


@dataclass
class GarmentLabel:
    """What the files say about one garment, in drawing order."""

    state: str
    layer: str                      # "top" or "occluded"
    history: list = field(default_factory=list)
    on_top: str | None = None
    source: str = "synthetic"
    has_parts: bool = True
    covered: float = 0.0            # share of the garment's full outline that others hide


@dataclass(frozen=True)
class PileStyle:
    """How scenes are made beyond their kind: how ``pile`` scenes stack (how many garments, how
    much of each may be hidden) and whether the camera's own effects are added."""

    counts: tuple[int, int] = (2, 6)  # inclusive range of garments per pile
    keep: float = 0.15                # each garment below keeps at least this share visible
    spread: float = 0.22              # how far from the pile's centre garments land, per side
    camera: bool = False              # add a real camera's white balance, blur, noise and JPEG


DEFAULT_PILE = PileStyle()


@dataclass
class Scene:
    """One rendered image and its exact labels."""

    kind: str
    image: np.ndarray                 # (H, W, 3) uint8 BGR
    ids: np.ndarray                   # (H, W) uint8: garment index + 1 as the camera sees it, 0 none
    parts: dict[str, np.ndarray]      # convention -> (H, W) uint8 labels.MAP_* codes as seen
    garments: list[GarmentLabel]
    layout: Layout                    # the table top in its own coordinates (amodal masks)
    boxes: list = field(default_factory=list)  # per garment (rows, cols) slices holding all it shows
    table: np.ndarray | None = None   # (H, W) bool visible table (side view only)
    table_kind: str = ""
    light_kind: str = ""


class ShirtMaker:
    """Makes synthetic shirt sprites (a :class:`GarmentMaker`); with ``textures``, many of them
    in real cloth (scenes that choose the fabric themselves, touching and same-color, keep theirs)."""

    def __init__(self, textures: PatchSource | None = None) -> None:
        self.textures = textures

    def __call__(self, rng: np.random.Generator, length: float, state: str, fabric: Fabric | None = None,
                 fit: float | None = None) -> Sprite:
        shape = sample_shape(rng, length * SIZE_BOOST[state])
        garment = fold_garment(state, shape, rng)
        if fit is not None:  # fit what lies on the table, after folding
            low, high = extent(garment.pieces)
            scale = fit / float(np.hypot(*(high - low)))
            if scale < 1.0:
                shape, garment = shape.scaled(scale), scale_garment(garment, scale)
        if rng.random() < 0.5 and state != "stack":
            angle = rng.normal(0.0, 0.3)
        else:
            angle = rng.uniform(-np.pi, np.pi)
        fabric = fabric or sample_fabric(rng, textures=self.textures)
        return render_shirt(garment, state, shape, fabric, rng, float(angle))


def _state(rng: np.random.Generator, weights: np.ndarray) -> str:
    return STATES[int(rng.choice(len(STATES), p=weights / weights.sum()))]


def _single(layout: Layout, rng: np.random.Generator, maker: GarmentMaker, first_state: str) -> None:
    H, W = layout.shape
    side = min(H, W)
    sprite = maker(rng, side * rng.uniform(0.5, 0.66), first_state, fit=0.95 * side)
    h, w = sprite.mask.shape
    x = int(np.clip((W - w) / 2 + rng.uniform(-0.25, 0.25) * max(0, W - w), 0, max(0, W - w)))
    y = int(np.clip((H - h) / 2 + rng.uniform(-0.25, 0.25) * max(0, H - h), 0, max(0, H - h)))
    if layout.fits(sprite, x, y):
        layout.drop(sprite, x, y)


def _several(layout: Layout, rng: np.random.Generator, maker: GarmentMaker, first_state: str,
             mode: str) -> None:
    """gaps, touching or same-color: 2 to 4 shirts that do not cover one another."""
    side = min(layout.shape)
    count = int(rng.choice([2, 3, 4], p=[0.4, 0.35, 0.25]))
    length = side * rng.uniform(0.3, 0.38) * {2: 1.15, 3: 1.0, 4: 0.9}[count]
    bases = rng.permutation(len(PALETTE))
    shared = sample_fabric(rng) if mode == "same-color" else None
    for i in range(count):
        state = first_state if i == 0 else _state(rng, STATE_WEIGHTS)
        for attempt in range(3):
            if mode == "same-color":
                fabric = shared
            elif mode == "touching":
                fabric = sample_fabric(rng, base=PALETTE[int(bases[i % len(bases)])])
            else:
                fabric = None
            sprite = maker(rng, length * 0.85 ** attempt, state, fabric, fit=0.6 * side)
            if not layout.placed:
                spot = place_apart(layout, sprite, rng, gap=0.0)
            elif mode == "gaps":
                spot = place_apart(layout, sprite, rng, gap=0.03 * side)
            else:
                spot = place_touching(layout, sprite, rng)
            if spot is not None:
                layout.drop(sprite, *spot)
                break


def _pile(layout: Layout, rng: np.random.Generator, maker: GarmentMaker, first_state: str,
          style: PileStyle = DEFAULT_PILE) -> None:
    """``style.counts`` shirts dropped near one spot, each leaving the ones below partly visible."""
    H, W = layout.shape
    side = min(H, W)
    low, high = style.counts
    count = int(rng.integers(low, high + 1))
    # Bigger piles need smaller shirts to leave room for each (a pile of 6 keeps the old size).
    length = side * rng.uniform(0.34, 0.46) * min(1.0, (6.0 / count) ** 0.3)
    centre = np.array([W / 2.0, H / 2.0]) + rng.uniform(-0.1, 0.1, 2) * side
    for i in range(count):
        state = first_state if i == 0 else _state(rng, PILE_STATE_WEIGHTS)
        sprite = maker(rng, length * rng.uniform(0.85, 1.1), state, None, fit=0.75 * side)
        spot = place_on_pile(layout, sprite, rng, centre, spread=style.spread * side, keep=style.keep)
        if spot is not None:
            layout.drop(sprite, *spot)


def arrange(kind: str, layout: Layout, rng: np.random.Generator, maker: GarmentMaker,
            first_state: str, pile: PileStyle = DEFAULT_PILE) -> None:
    """Drops garments on ``layout`` the way scene ``kind`` wants (side-view excluded)."""
    if kind == "single":
        _single(layout, rng, maker, first_state)
    elif kind in ("gaps", "touching", "same-color"):
        _several(layout, rng, maker, first_state, kind)
    elif kind == "pile":
        _pile(layout, rng, maker, first_state, pile)
    else:
        raise ValueError(f"unknown scene kind {kind!r}; known: {', '.join(SCENE_KINDS)}")
    if not layout.placed:  # never leave an image without a garment
        _single(layout, rng, maker, first_state)


def _garment_labels(layout: Layout) -> list[GarmentLabel]:
    labels = []
    for placed, visible in zip(layout.placed, layout.visible, strict=True):
        sprite = placed.sprite
        full = int(np.count_nonzero(sprite.mask))
        labels.append(GarmentLabel(state=sprite.state, layer="occluded" if visible < full else "top",
                                   history=sprite.history, on_top=sprite.on_top, source=sprite.source,
                                   has_parts=sprite.parts is not None,
                                   covered=round(1.0 - visible / max(1, full), 4)))
    return labels


def _warped_box(box: tuple[slice, slice], homography: np.ndarray, size: int) -> tuple[slice, slice]:
    """Image slices holding the perspective image of a table-top box (with a pixel to spare)."""
    rows, cols = box
    corners = np.float32([[cols.start, rows.start], [cols.stop, rows.start], [cols.stop, rows.stop],
                          [cols.start, rows.stop]])[None]
    seen = cv2.perspectiveTransform(corners, homography)[0]
    x0, y0 = np.clip(np.floor(seen.min(axis=0)).astype(int) - 1, 0, size)
    x1, y1 = np.clip(np.ceil(seen.max(axis=0)).astype(int) + 2, 0, size)
    return slice(int(y0), int(y1)), slice(int(x0), int(x1))


def _lit_layout(layout: Layout, light, side: int) -> np.ndarray:
    return layout.shade * shading.relief(layout.height, light, reach=0.012 * side)


def _side_view(kind: str, rng: np.random.Generator, maker: GarmentMaker, first_state: str, size: int,
               table_kind: str | None, pile: PileStyle) -> Scene:
    """A perspective view of a table top, with the floor and wall around it."""
    table, table_kind = make_table(rng, size, size, table_kind)
    layout = Layout(table)
    arrange(str(rng.choice(["single", "gaps", "touching", "pile"])), layout, rng, maker, first_state, pile)
    light = make_light(rng, size, size)
    plane = shading.tint(layout.rgb, _lit_layout(layout, light, size))
    far, near = rng.uniform(0.1, 0.3) * size, rng.uniform(0.78, 0.93) * size
    cx = size * (0.5 + rng.uniform(-0.06, 0.06))
    near_half = size * rng.uniform(0.46, 0.6)
    far_half = near_half * rng.uniform(0.55, 0.75)
    skew = size * rng.uniform(-0.08, 0.08)
    quad = np.float32([[cx + skew - far_half, far], [cx + skew + far_half, far],
                       [cx + near_half, near], [cx - near_half, near]])
    square = np.float32([[0, 0], [size, 0], [size, size], [0, size]])
    homography = cv2.getPerspectiveTransform(square, quad)
    image = make_room(rng, size, size, horizon=far - rng.uniform(0.02, 0.12) * size)
    thick = rng.uniform(0.025, 0.06) * size
    front = np.float32([quad[3], quad[2], quad[2] + (0, thick), quad[3] + (0, thick)])
    edge = tuple(0.5 * v for v in cv2.mean(table)[:3])
    cv2.fillPoly(image, [np.round(front * 8).astype(np.int32)], edge, cv2.LINE_AA, shift=3)
    cv2.warpPerspective(plane, homography, (size, size), dst=image, flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_TRANSPARENT)
    maps = np.dstack([layout.ids, layout.parts[CONVENTIONS[0]], layout.parts[CONVENTIONS[1]]])
    seen = cv2.warpPerspective(maps, homography, (size, size), flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    region = np.zeros((size, size), np.uint8)
    cv2.fillPoly(region, [np.round(np.vstack([quad, front[2:][::-1]])[[0, 1, 2, 5, 4, 3]] * 8).astype(np.int32)],
                 1, cv2.LINE_8, shift=3)
    ids = np.ascontiguousarray(seen[:, :, 0])
    table_mask = (region > 0) & (ids == 0)
    image = shading.expose(image, np.ones((size, size), np.float32), light, rng, grain=rng.uniform(2, 6))
    if pile.camera:
        image = camera_effects(image, rng)
    return Scene(kind=kind, image=image, ids=ids,
                 parts={CONVENTIONS[0]: np.ascontiguousarray(seen[:, :, 1]),
                        CONVENTIONS[1]: np.ascontiguousarray(seen[:, :, 2])},
                 garments=_garment_labels(layout), layout=layout, table=table_mask,
                 table_kind=table_kind, light_kind=light.kind,
                 boxes=[_warped_box(p.box, homography, size) for p in layout.placed])


def render_scene(kind: str, rng: np.random.Generator, size: int = 640, maker: GarmentMaker | None = None,
                 first_state: str | None = None, table_kind: str | None = None,
                 pile: PileStyle = DEFAULT_PILE) -> Scene:
    """One square scene of ``kind`` (labels.SCENE_KINDS), ``size`` pixels a side.

    ``maker`` (a :class:`~labeller.synthetic.sprite.GarmentMaker`) makes each garment (default:
    synthetic shirts); ``first_state`` fixes the state of the first garment; ``pile`` says how
    ``pile`` scenes are stacked.
    """
    maker = maker or ShirtMaker()
    first_state = first_state or _state(rng, STATE_WEIGHTS)
    if kind == "side-view":
        return _side_view(kind, rng, maker, first_state, size, table_kind, pile)
    table, table_kind = make_table(rng, size, size, table_kind)
    layout = Layout(table)
    arrange(kind, layout, rng, maker, first_state, pile)
    light = make_light(rng, size, size)
    image = shading.expose(layout.rgb, _lit_layout(layout, light, size), light, rng, grain=rng.uniform(2, 6))
    if pile.camera:
        image = camera_effects(image, rng)
    return Scene(kind=kind, image=image, ids=layout.ids, parts=dict(layout.parts),
                 garments=_garment_labels(layout), layout=layout, table_kind=table_kind,
                 light_kind=light.kind, boxes=[p.box for p in layout.placed])
