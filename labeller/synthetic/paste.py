"""Copy-paste mode: real garments cut out of a labelled dataset folder, dropped into new
piles as sprites, so their layer labels come out exact like any synthetic shirt's.

Only ``top`` garments are cut out (an occluded one would arrive with a bite taken out of
it). Parts travel with their garment when the source has them; when the source says it
used the other parts convention, folded garments lose their parts (the two conventions
differ there, and a photo carries no fold history to convert them).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as coco_mask

from common.errors import TeelabError
from common.files import read_json
from labeller.synthetic.labels import MAP_BOTTOM, MAP_COLLAR, MAP_SLEEVE_L, MAP_SLEEVE_R, MAP_TOP
from labeller.synthetic.sprite import Sprite, rotation_about
from model.data.dataset_folder import check_dataset_folder, safe_image_path, task_file

MAX_CUTOUTS = 400
MIN_AREA = 400
FOLDED = ("fold-2", "fold-4", "fold-s")
_PART_CODES = {"collar": MAP_COLLAR, "top-half": MAP_TOP, "bottom-half": MAP_BOTTOM}


@dataclass
class Cutout:
    """One real garment: its pixels, mask, state and (if known) part codes, cropped tight."""

    rgb: np.ndarray
    mask: np.ndarray
    state: str
    parts: np.ndarray | None
    source: str


def decode(segmentation, height: int, width: int) -> np.ndarray:
    """(height, width) bool mask of a COCO polygon list or RLE."""
    if isinstance(segmentation, list):
        polygons = [p for p in segmentation if len(p) >= 6]
        if not polygons:
            return np.zeros((height, width), bool)
        rle = coco_mask.merge(coco_mask.frPyObjects(polygons, height, width))
    elif isinstance(segmentation, dict) and isinstance(segmentation.get("counts"), list):
        rle = coco_mask.frPyObjects(segmentation, height, width)
    else:
        rle = segmentation
    return coco_mask.decode(rle).astype(bool)


def _names(doc: dict | None) -> dict[int, str]:
    return {c["id"]: c["name"] for c in doc["categories"]} if doc else {}


class PastePool:
    """Makes sprites from real garments (a :class:`~labeller.synthetic.sprite.GarmentMaker`).

    ``state`` and ``fabric`` are ignored: a cut-out keeps the state and look it came with.
    """

    def __init__(self, cutouts: list[Cutout], refused: list[dict], skipped: list[dict]):
        if not cutouts:
            reasons = "; ".join(sorted({r["reason"] for r in refused})) or "no garments"
            raise TeelabError(f"no garment to paste from the source ({reasons})")
        self.cutouts = cutouts
        self.refused = refused
        self.skipped = skipped

    @classmethod
    def from_path(cls, path: Path, convention: str = "visual") -> PastePool:
        path = Path(path)
        if (path / "teelab.db").exists():
            raise TeelabError(f"{path}: pasting from a workspace is not supported yet; export it with "
                              "`teelab export DIR --workspace ...` and pass the dataset folder DIR")
        tasks = check_dataset_folder(path)
        if "state" not in tasks:
            raise TeelabError(f"{path}: no state.json, so no garment shapes to cut out")
        state = read_json(task_file(path, "state"))
        layer = read_json(task_file(path, "layer")) if "layer" in tasks else None
        parts = read_json(task_file(path, "parts")) if "parts" in tasks else None
        return cls(*_cut_all(path, state, layer, parts, convention))

    def __call__(self, rng: np.random.Generator, length: float, state: str | None = None,
                 fabric: object = None, fit: float | None = None) -> Sprite:
        cut = self.cutouts[int(rng.integers(len(self.cutouts)))]
        h, w = cut.mask.shape
        scale = length * rng.uniform(1.0, 1.3) / max(h, w)
        if fit is not None:
            scale = min(scale, fit / np.hypot(h, w))
        angle = rng.uniform(-np.pi, np.pi)
        m = rotation_about(np.array([w / 2.0, h / 2.0]), angle, np.zeros(2))
        m[:2, :2] *= scale
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64) @ m[:2, :2].T
        m[:2, 2] = -corners.min(axis=0) + 1.0
        size = np.ceil(corners.max(axis=0) - corners.min(axis=0)).astype(int) + 2
        if rng.random() < 0.5:  # mirror: a shirt seen mirrored is still a shirt
            flip = np.array([[-1.0, 0.0, size[0] - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
            m = flip @ m
        dsize = (int(size[0]), int(size[1]))
        rgb = cv2.warpAffine(cut.rgb, m[:2], dsize, flags=cv2.INTER_LINEAR)
        mask = cv2.warpAffine(cut.mask.view(np.uint8), m[:2], dsize, flags=cv2.INTER_NEAREST) > 0
        if not mask.any():
            mask[dsize[1] // 2, dsize[0] // 2] = True
        box = (slice(*np.flatnonzero(mask.any(axis=1))[[0, -1]] + (0, 1)),
               slice(*np.flatnonzero(mask.any(axis=0))[[0, -1]] + (0, 1)))
        parts = None
        if cut.parts is not None:
            codes = cv2.warpAffine(cut.parts, m[:2], dsize, flags=cv2.INTER_NEAREST)[box]
            parts = {"visual": codes, "actual": codes}
        mask = mask[box]
        return Sprite(rgb=np.ascontiguousarray(rgb[box]), mask=mask, height=mask.astype(np.uint8),
                      shade=np.ones(mask.shape, np.float32), parts=parts, state=cut.state,
                      source=cut.source)


def _cut_all(path: Path, state: dict, layer: dict | None, parts: dict | None,
             convention: str) -> tuple[list[Cutout], list[dict], list[dict]]:
    state_names, layer_names, part_names = _names(state), _names(layer), _names(parts)
    layer_of = {a["id"]: layer_names.get(a["category_id"]) for a in layer["annotations"]} if layer else {}
    parts_of: dict[int, list] = defaultdict(list)
    for ann in parts["annotations"] if parts else []:
        parts_of[ann.get("garment_id")].append(ann)
    source_convention = ((parts or {}).get("info") or {}).get("parts_convention")
    images = {img["id"]: img for img in state["images"]}
    by_image: dict[int, list] = defaultdict(list)
    for ann in state["annotations"]:
        by_image[ann["image_id"]].append(ann)
    cutouts, refused, skipped = [], [], []
    for image_id, anns in by_image.items():
        entry = images.get(image_id)
        if entry is None:
            refused.append({"item": f"annotation {anns[0]['id']}", "reason": f"unknown image id {image_id}"})
            continue
        name = entry["file_name"]
        wanted = [a for a in anns if state_names.get(a["category_id"]) not in (None, "table")]
        for ann in wanted:
            if layer_of.get(ann["id"]) == "occluded":
                refused.append({"item": f"{name} annotation {ann['id']}",
                                "reason": "occluded in the source: its cut-out would be incomplete"})
        wanted = [a for a in wanted if layer_of.get(a["id"]) != "occluded"]
        if not wanted:
            continue
        if len(cutouts) >= MAX_CUTOUTS:
            skipped.append({"item": f"{name}", "reason": f"only the first {MAX_CUTOUTS} garments are used"})
            continue
        image = cv2.imread(str(safe_image_path(path, name)), cv2.IMREAD_COLOR)
        if image is None:
            refused.append({"item": name, "reason": "image missing or unreadable"})
            continue
        h, w = image.shape[:2]
        for ann in wanted:
            item = f"{name} annotation {ann['id']}"
            try:
                mask = decode(ann["segmentation"], h, w)
            except (KeyError, TypeError, ValueError) as exc:
                refused.append({"item": item, "reason": f"bad segmentation ({exc})"})
                continue
            if mask.sum() < MIN_AREA:
                refused.append({"item": item, "reason": f"fewer than {MIN_AREA} mask pixels"})
                continue
            garment_state = state_names[ann["category_id"]]
            codes = _part_codes(parts_of.get(ann["id"], []), part_names, mask, h, w)
            if codes is not None and source_convention not in (None, convention) and garment_state in FOLDED:
                codes = None
            ys, xs = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            box = (slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1))
            cutouts.append(Cutout(rgb=np.ascontiguousarray(image[box]), mask=mask[box].copy(),
                                  state=garment_state, parts=None if codes is None else codes[box].copy(),
                                  source=f"paste:{name}#{ann['id']}"))
    return cutouts, refused, skipped


def _part_codes(anns: list, names: dict, garment: np.ndarray, h: int, w: int) -> np.ndarray | None:
    """(h, w) uint8 part codes inside ``garment``, or None when the source has no parts for it."""
    if not anns:
        return None
    codes = np.zeros((h, w), np.uint8)
    sleeves = 0
    for ann in anns:
        name = names.get(ann["category_id"])
        if name == "sleeve":
            code = (MAP_SLEEVE_L, MAP_SLEEVE_R)[min(sleeves, 1)]
            sleeves += 1
        elif name in _PART_CODES:
            code = _PART_CODES[name]
        else:
            continue
        codes[decode(ann["segmentation"], h, w) & garment] = code
    return codes
