"""A contact sheet of a dataset folder: images with their masks and labels drawn over,
read back from the written files so that it shows exactly what a trainer will see."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from common.errors import TeelabError
from common.files import read_json
from model.data.dataset_folder import safe_image_path, task_file

STATE_COLOURS = {"flat": (80, 200, 80), "strip": (230, 160, 40), "fold-2": (40, 200, 230),
                 "fold-4": (200, 80, 220), "fold-s": (60, 120, 250), "stack": (240, 240, 60),
                 "table": (150, 150, 150)}
LAYER_COLOURS = {"top": (255, 255, 255), "occluded": (0, 140, 255)}
PART_COLOURS = {"collar": (255, 255, 0), "sleeve": (255, 0, 255), "top-half": (0, 255, 255),
                "bottom-half": (255, 90, 0)}


def _scaled(segmentation: list, scale: float) -> list[np.ndarray]:
    return [np.round(np.asarray(p, np.float64).reshape(-1, 2) * scale * 8).astype(np.int32)
            for p in segmentation if len(p) >= 6]


def _label(img: np.ndarray, text: str, at: tuple[int, int], colour) -> None:
    font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.36
    (tw, th), _ = cv2.getTextSize(text, font, size, 1)
    x = int(np.clip(at[0] - tw // 2, 1, img.shape[1] - tw - 1))
    y = int(np.clip(at[1] + th // 2, th + 1, img.shape[0] - 2))
    cv2.putText(img, text, (x, y), font, size, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), font, size, colour, 1, cv2.LINE_AA)


def _inside_point(polys: list[np.ndarray], shape: tuple[int, int]) -> tuple[int, int]:
    """The point deepest inside the shape, where a label stays on it."""
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, polys, 1, cv2.LINE_8, 3)
    if not m.any():
        return 0, 0
    dist = cv2.distanceTransform(m, cv2.DIST_L2, 3)
    y, x = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(x), int(y)


def draw_tile(image: np.ndarray, state_anns: list, layer_of: dict, part_anns: list,
              state_names: dict, part_names: dict, tile: int) -> np.ndarray:
    """One image scaled to ``tile`` pixels wide with its labels drawn over."""
    h, w = image.shape[:2]
    scale = tile / float(max(h, w))
    out = cv2.resize(image, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_AREA)
    fill = out.copy()
    for ann in state_anns:
        name = state_names[ann["category_id"]]
        cv2.fillPoly(fill, _scaled(ann["segmentation"], scale), STATE_COLOURS.get(name, (200, 200, 200)),
                     cv2.LINE_AA, 3)
    out = cv2.addWeighted(out, 0.78, fill, 0.22, 0)  # light enough to see the cloth through
    for ann in part_anns:
        colour = PART_COLOURS.get(part_names[ann["category_id"]], (255, 255, 255))
        cv2.polylines(out, _scaled(ann["segmentation"], scale), True, colour, 1, cv2.LINE_AA, 3)
    for ann in state_anns:
        polys = _scaled(ann["segmentation"], scale)
        layer = layer_of.get(ann["id"])
        name = state_names[ann["category_id"]]
        colour = LAYER_COLOURS.get(layer, (160, 160, 160))
        cv2.polylines(out, polys, True, colour, 2 if layer == "top" else 1, cv2.LINE_AA, 3)
        text = name if layer is None else f"{name} {'top' if layer == 'top' else 'occ'}"
        _label(out, text, _inside_point(polys, out.shape[:2]), STATE_COLOURS.get(name, (255, 255, 255)))
    return out


def _legend(width: int) -> np.ndarray:
    bar = np.full((22, width, 3), 24, np.uint8)
    x = 6
    entries = [(f"state {k}", c) for k, c in STATE_COLOURS.items()] + \
              [(f"part {k}", c) for k, c in PART_COLOURS.items()] + \
              [("outline: top", LAYER_COLOURS["top"]), ("occluded", LAYER_COLOURS["occluded"])]
    for text, colour in entries:
        cv2.rectangle(bar, (x, 6), (x + 10, 16), colour, -1)
        cv2.putText(bar, text, (x + 14, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (230, 230, 230), 1, cv2.LINE_AA)
        x += 20 + cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.33, 1)[0][0]
        if x > width - 60:
            break
    return bar


def contact_sheet(dataset: Path, out_png: Path, count: int = 24, columns: int = 6, tile: int = 240) -> int:
    """Writes a PNG grid of the first ``count`` images of ``dataset``; returns how many it shows."""
    dataset = Path(dataset)
    state = read_json(task_file(dataset, "state"))
    layer = read_json(task_file(dataset, "layer")) if task_file(dataset, "layer").exists() else None
    parts = read_json(task_file(dataset, "parts")) if task_file(dataset, "parts").exists() else None
    state_names = {c["id"]: c["name"] for c in state["categories"]}
    layer_names = {c["id"]: c["name"] for c in layer["categories"]} if layer else {}
    part_names = {c["id"]: c["name"] for c in parts["categories"]} if parts else {}
    layer_of = {a["id"]: layer_names[a["category_id"]] for a in layer["annotations"]} if layer else {}
    by_image: dict[int, list] = defaultdict(list)
    for ann in state["annotations"]:
        by_image[ann["image_id"]].append(ann)
    parts_by_image: dict[int, list] = defaultdict(list)
    for ann in parts["annotations"] if parts else []:
        parts_by_image[ann["image_id"]].append(ann)
    tiles = []
    for entry in state["images"][:count]:
        image = cv2.imread(str(safe_image_path(dataset, entry["file_name"])), cv2.IMREAD_COLOR)
        if image is None:
            raise TeelabError(f"{entry['file_name']}: cannot read image")
        t = draw_tile(image, by_image[entry["id"]], layer_of, parts_by_image[entry["id"]],
                      state_names, part_names, tile)
        canvas = np.zeros((tile, tile, 3), np.uint8)
        canvas[:t.shape[0], :t.shape[1]] = t
        tiles.append(canvas)
    if not tiles:
        raise TeelabError(f"{dataset}: no images to show")
    while len(tiles) % columns:
        tiles.append(np.zeros((tile, tile, 3), np.uint8))
    rows = [np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)]
    # Dropping the lowest bit of each channel is invisible but takes sensor grain out of
    # the PNG, which then compresses about a tenth better.
    sheet = np.vstack(rows + [_legend(columns * tile)]) & np.uint8(0xFE)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_png), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise TeelabError(f"{out_png}: cannot write PNG")
    return min(count, len(state["images"]))
