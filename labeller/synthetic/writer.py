"""Scenes to a dataset folder (DESIGN section 3): images/, state.json, layer.json, parts.json.

Every image is a pure function of (seed, index), JPEG encoding is deterministic and the
JSON carries no time stamps, so the same arguments give byte-identical files.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from common.errors import TeelabError
from common.files import write_json_atomic
from labeller.synthetic.grasp_truth import GraspTruth
from labeller.synthetic.labels import (
    CONVENTIONS,
    MAP_CLASS,
    MAP_CODES,
    SCENE_KINDS,
    STATES,
    category_id,
    schema_classes,
)
from labeller.synthetic.polygons import crop_box, mask_box, mask_polygons, smooth_mask
from labeller.synthetic.scene import DEFAULT_PILE, PileStyle, Scene, render_scene
from labeller.synthetic.sprite import GarmentMaker
from model.data.dataset_folder import AMODAL_KEY, IMAGES_DIR, coco_document, task_file

JPEG_QUALITY = 90


@dataclass
class SynthReport:
    """What ``generate_dataset`` wrote, skipped and refused (each with a reason)."""

    out: Path
    written: int = 0
    annotations: dict[str, int] = field(default_factory=lambda: {"state": 0, "layer": 0, "parts": 0})
    skipped: list[dict] = field(default_factory=list)
    refused: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"out": str(self.out), "written": self.written, "skipped": len(self.skipped),
                "refused": len(self.refused), "annotations": dict(self.annotations),
                "reasons": [{"status": "skipped", **r} for r in self.skipped]
                + [{"status": "refused", **r} for r in self.refused]}


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The generator for image ``index``: independent of every other image."""
    return np.random.default_rng([int(seed), int(index)])


def plan(index: int, scenes: list[str]) -> tuple[str, str]:
    """(scene kind, first garment's state) of image ``index``: kinds in turn, states rotating
    so that any run of len(scenes) * 6 images shows every state in every kind."""
    kind = scenes[index % len(scenes)]
    return kind, STATES[(index // len(scenes) + index % len(scenes)) % len(STATES)]


def check_scenes(scenes: list[str] | None) -> list[str]:
    scenes = list(scenes or SCENE_KINDS)
    unknown = [s for s in scenes if s not in SCENE_KINDS]
    if unknown:
        raise TeelabError(f"unknown scene kind(s) {', '.join(unknown)}; known: {', '.join(SCENE_KINDS)}")
    return scenes


def label_boxes(ids: np.ndarray) -> dict[int, tuple[slice, slice]]:
    """label -> (rows, cols) slices around its pixels, for every nonzero label of ``ids``."""
    counts = np.bincount(ids.ravel(), minlength=256)
    boxes = {}
    for label in np.flatnonzero(counts[1:]).tolist():
        box = crop_box(ids == label + 1)
        if box is not None:
            boxes[label + 1] = box
    return boxes


def _shape(mask: np.ndarray, box: tuple[slice, slice]) -> dict | None:
    """COCO segmentation, area, bbox and iscrowd of ``mask`` cut out at ``box``; None if empty."""
    offset = (box[1].start, box[0].start)
    polygons = mask_polygons(mask, offset) if mask.any() else []
    if not polygons:
        return None
    return {"segmentation": polygons, "area": float(np.count_nonzero(mask)), "bbox": mask_box(mask, offset),
            "iscrowd": 0}


class DatasetWriter:
    """Collects the three COCO files while images are written one by one."""

    def __init__(self, out: Path, convention: str, info: dict, split: str | None = None):
        if convention not in CONVENTIONS:
            raise TeelabError(f"parts convention must be one of {', '.join(CONVENTIONS)}, got {convention!r}")
        self.out = Path(out)
        self.convention = convention
        self.info = info
        self.split = split  # None: the file-name hash decides (DESIGN section 3)
        self.images: dict[str, list] = {task: [] for task in ("state", "layer", "parts")}
        self.annotations: dict[str, list] = {task: [] for task in ("state", "layer", "parts")}
        self.next_garment = 1
        self.next_part = 1
        self.grasp = GraspTruth()
        (self.out / IMAGES_DIR).mkdir(parents=True, exist_ok=True)

    def add(self, scene: Scene, file_name: str, image_id: int) -> list[dict]:
        """Writes the image and its labels; returns skip notes for garments with nothing visible."""
        ok, data = cv2.imencode(".jpg", scene.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise TeelabError(f"{file_name}: JPEG encoding failed")
        (self.out / IMAGES_DIR / file_name).write_bytes(data.tobytes())
        h, w = scene.ids.shape
        entry = {"id": image_id, "file_name": file_name, "width": int(w), "height": int(h),
                 "synth": {"scene": scene.kind, "table": scene.table_kind, "light": scene.light_kind}}
        if self.split is not None:
            entry["split"] = self.split
        notes, parts_known = [], True
        boxes = scene.boxes or [label_boxes(scene.ids).get(i + 1) for i in range(len(scene.garments))]
        for index, garment in enumerate(scene.garments):
            box = boxes[index]
            mask = smooth_mask(scene.ids[box] == index + 1) if box else None
            shape = _shape(mask, box) if box else None
            if shape is None:
                notes.append({"item": f"{file_name} garment {index + 1}", "reason": "nothing left visible"})
                continue
            ann_id = self.next_garment
            self.next_garment += 1
            # How much of the garment others hide: the pile benchmark's recall bins read it.
            base = {"id": ann_id, "image_id": image_id, **shape, "occluded_fraction": garment.covered}
            state = {**base, "category_id": category_id("state", garment.state),
                     "fold_history": garment.history, "source": garment.source}
            whole = scene.layout.placed[index].sprite.mask
            # Seen from above, the image is the table top's own frame and the box the sprite's.
            if scene.table is None and scene.boxes and whole.shape == mask.shape:
                amodal = _shape(smooth_mask(whole), box)
                if amodal is not None:
                    state[AMODAL_KEY] = amodal["segmentation"]
            if garment.on_top:
                state["on_top"] = garment.on_top
            self.annotations["state"].append(state)
            self.annotations["layer"].append({**base, "category_id": category_id("layer", garment.layer)})
            if not garment.has_parts:
                parts_known = False
                continue
            codes = np.where(mask, scene.parts[self.convention][box], 0)
            self.grasp.add(image_id, ann_id, garment.state, garment.layer, box, mask, codes)
            for code in MAP_CODES:
                part = _shape(smooth_mask(codes == code), box)
                if part is not None:
                    self.annotations["parts"].append({
                        "id": self.next_part, "image_id": image_id, **part, "garment_id": ann_id,
                        "category_id": category_id("parts", MAP_CLASS[code])})
                    self.next_part += 1
        if scene.table is not None:
            box = crop_box(scene.table)
            table = _shape(scene.table[box], box) if box else None
            if table is not None:
                self.annotations["state"].append({"id": self.next_garment, "image_id": image_id, **table,
                                                  "category_id": category_id("state", "table")})
                self.next_garment += 1
        self.images["state"].append(entry)
        self.images["layer"].append(dict(entry))
        self.images["parts"].append(dict(entry) if parts_known else {**entry, "labelled": False})
        return notes

    def finish(self) -> dict[str, int]:
        classes = schema_classes()
        for task in ("state", "layer", "parts"):
            info = {**self.info, "task": task}
            if task == "parts":
                info["parts_convention"] = self.convention
            write_json_atomic(task_file(self.out, task),
                              coco_document(self.images[task], self.annotations[task], classes[task], info))
        counts = {task: len(anns) for task, anns in self.annotations.items()}
        counts["grasp"] = self.grasp.write(self.out, self.images["parts"], self.info)
        return counts


def prepare_out(out: Path, force: bool) -> None:
    """Refuses to write into a non-empty folder unless ``force``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise TeelabError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise TeelabError(f"{out}: folder is not empty; pass --force to write into it")


def generate_dataset(out: Path, n: int, seed: int = 0, imgsz: int = 640, scenes: list[str] | None = None,
                     parts_convention: str = "visual", maker: GarmentMaker | None = None, force: bool = False,
                     progress: bool = False, source: str = "synthetic",
                     on_scene: Callable[[int, Scene], None] | None = None,
                     pile: PileStyle = DEFAULT_PILE, split: str | None = None) -> SynthReport:
    """Writes ``n`` synthetic scenes to the dataset folder ``out``.

    ``maker`` replaces the synthetic shirt maker (paste mode passes one that cuts real
    garments out of a dataset). Scene kinds run in turn through ``scenes``; ``pile`` says how
    pile scenes are stacked; ``split`` puts every image in that split (default: the name hash).
    ``on_scene``, if given, sees every rendered scene (index, scene) before it is written.
    """
    scenes = check_scenes(scenes)
    if n < 1:
        raise TeelabError(f"--n must be at least 1, got {n}")
    prepare_out(out, force)
    report = SynthReport(out=Path(out))
    writer = DatasetWriter(out, parts_convention,
                           {"description": "teelab synthetic t-shirt scenes", "generator": "teelab synth",
                            "seed": int(seed), "imgsz": int(imgsz), "scenes": scenes, "source": source,
                            "pile": {"counts": list(pile.counts), "keep": pile.keep, "spread": pile.spread,
                                     "camera": pile.camera}},
                           split=split)
    digits = max(6, len(str(n - 1)))
    for index in tqdm(range(n), desc="synth", unit="img", disable=not progress, file=sys.stderr):
        kind, state = plan(index, scenes)
        scene = render_scene(kind, scene_rng(seed, index), imgsz, maker=maker, first_state=state, pile=pile)
        if on_scene is not None:
            on_scene(index, scene)
        report.skipped.extend(writer.add(scene, f"synth_{index:0{digits}d}.jpg", index + 1))
        report.written += 1
    report.annotations = writer.finish()
    return report
