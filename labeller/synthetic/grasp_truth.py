"""Grasp ground truth for synthetic scenes: ``grasp.json``, COCO keypoints, one category
per action of the grasp profile.

The synthesiser knows every garment exactly: its visible pixels, its state and layer,
and which cloth part each pixel shows. The profile's rules run on those exact regions
(each part at score 1), so a true point is the collar's centre, a sleeve's end or a hem
corner of the garment as drawn, pulled in by the profile's margin. Visibility is COCO's:
2 where the point lies on the garment's visible pixels. A garment an action does not
take (an occluded one, a state outside its rules) gets no annotation for that action;
a garment whose parts are unknown (paste mode) gets none at all.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.files import write_json_atomic
from labeller.grasp import Garment, GraspProfile, Part, grasp_categories, load_profile, propose
from labeller.synthetic.labels import MAP_CLASS
from labeller.synthetic.polygons import smooth_mask
from model.data.dataset_folder import GRASP_TASK, coco_document, task_file


class GraspTruth:
    """Collects the grasp annotations while a :class:`DatasetWriter` writes images."""

    def __init__(self, profile: GraspProfile | None = None) -> None:
        self.profile = profile or load_profile()
        self.annotations: list[dict] = []

    def add(self, image_id: int, ann_id: int, state: str, layer: str, box: tuple[slice, slice],
            mask: np.ndarray, codes: np.ndarray) -> None:
        """One garment: its visible ``mask`` and part ``codes`` (labels.MAP_*) cut out at ``box``."""
        # Smoothed as the writer smooths parts.json's shapes, so truth and labels agree.
        parts = [Part(MAP_CLASS[int(code)], 1.0, smooth_mask(codes == code)) for code in np.unique(codes) if code]
        garment = Garment(ann_id, state, layer, mask, parts=parts)
        x0, y0 = box[1].start, box[0].start
        bbox = [float(x0), float(y0), float(mask.shape[1]), float(mask.shape[0])]
        for category, action in enumerate(self.profile.actions, start=1):
            for proposal in propose([garment], self.profile, action.name):
                points = [(x + x0, y + y0) for x, y in proposal.points]
                keypoints = []
                for x, y in points:
                    keypoints += [round(x, 2), round(y, 2), 2 if mask[int(y - y0), int(x - x0)] else 1]
                self.annotations.append({
                    "id": len(self.annotations) + 1, "image_id": image_id, "category_id": category,
                    "garment_id": ann_id, "keypoints": keypoints, "num_keypoints": len(points),
                    "bbox": bbox, "area": float(np.count_nonzero(mask)), "iscrowd": 0,
                    "state": state, "rule": proposal.rule})

    def write(self, out: Path, images: list[dict], info: dict) -> int:
        """Writes ``out/grasp.json``; ``images`` are the parts file's entries (same ``labelled``).

        Nothing is written when no garment has grasp truth (pasted real garments have no parts):
        an empty truth file would make ``teelab eval`` score grasp points against nothing.
        """
        if not self.annotations:
            return 0
        doc = coco_document([dict(i) for i in images], self.annotations, [], {**info, "task": GRASP_TASK,
                                                                               "kind": "keypoints"})
        doc["categories"] = grasp_categories(self.profile)
        write_json_atomic(task_file(out, GRASP_TASK), doc)
        return len(self.annotations)
