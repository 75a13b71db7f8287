"""Scores grasp proposals against a dataset's ``grasp.json`` (COCO keypoints per action).

Per action:
- ``pck``: the share of true garments (those with a true grasp) that get a proposal
  whose points all lie within ``PCK_SHARE`` (5 %) of the garment's size (its box
  diagonal) of the true points (pairs in either order);
- ``wrong_share``: the share of proposals whose points are not all on one garment that
  the action takes (on the table, across two garments, or on a garment the truth does
  not grasp for this action, e.g. an occluded one for ``pick-top``);
- ``occluded_share``: the share of proposals on an occluded garment (layer truth);
- ``reached``: how many true garments got any proposal at all (PCK's recall part).
Each is given with the profile's mask fallback (``with_fallback``) and without it
(``parts_only``), and PCK per state of the true garment. Where the data folder has its true
parts (``parts.json``, as ``teelab synth`` writes it), ``true_parts`` scores the model's own
garments, states and layers with those parts in place of the predicted ones (each at score
1, fallback on): what a perfect parts branch would give this model.

Predictions come from a predictions folder (state, layer and parts files with a score on
every annotation), so ``eval --weights`` and ``eval --predictions`` score the same way.
"""

from __future__ import annotations

from itertools import permutations
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from common.errors import TeelabError
from common.files import read_json
from labeller.grasp import (
    GraspProfile,
    MaskInstance,
    Proposal,
    garments_from_predictions,
    load_profile,
    propose,
)
from model.data import dataset_folder as df

PCK_SHARE = 0.05
MODES = {"with_fallback": True, "parts_only": False}
TRUE_PARTS = "true_parts"


def _mask(segmentation, height: int, width: int) -> np.ndarray:
    if isinstance(segmentation, dict):
        rle = segmentation
        if isinstance(rle.get("counts"), str):
            rle = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
        elif isinstance(rle.get("counts"), list):
            rle = mask_utils.frPyObjects(rle, height, width)
    else:
        rle = mask_utils.merge(mask_utils.frPyObjects(segmentation, height, width))
    return mask_utils.decode(rle).astype(bool)


def _by_image(doc: dict) -> tuple[dict[str, dict], dict[int, list[dict]]]:
    images = {img["file_name"]: img for img in doc.get("images", [])}
    anns: dict[int, list[dict]] = {}
    for ann in doc.get("annotations", []):
        anns.setdefault(ann["image_id"], []).append(ann)
    return images, anns


def _instances(doc: dict, image: dict, anns: dict[int, list[dict]]) -> list[MaskInstance]:
    names = {c["id"]: c["name"] for c in doc.get("categories", [])}
    h, w = int(image["height"]), int(image["width"])
    out = []
    for ann in anns.get(image["id"], []):
        if not ann.get("segmentation"):
            continue
        x, y, bw, bh = ann["bbox"]
        out.append(MaskInstance(names.get(ann["category_id"], "?"), float(ann.get("score", 1.0)),
                          (x, y, x + bw, y + bh), _mask(ann["segmentation"], h, w)))
    return out


def _close(points: list, truth: list, tolerance: float) -> bool:
    if len(points) != len(truth):
        return False
    return any(all(np.hypot(p[0] - t[0], p[1] - t[1]) <= tolerance for p, t in zip(order, truth, strict=True))
               for order in permutations(points))


class _Tally:
    def __init__(self) -> None:
        self.garments: dict[str, list[int]] = {}  # state -> [true garments, matched]
        self.proposals = self.wrong = self.occluded = self.reached = 0

    def to_json(self) -> dict:
        total = [sum(v[0] for v in self.garments.values()), sum(v[1] for v in self.garments.values())]
        share = (lambda n: n / self.proposals) if self.proposals else (lambda n: 0.0)
        return {"pck": total[1] / total[0] if total[0] else 0.0, "garments": total[0], "matched": total[1],
                "reached": self.reached, "proposals": self.proposals, "wrong_share": share(self.wrong),
                "occluded_share": share(self.occluded),
                "per_state": {s: {"pck": m / n if n else 0.0, "garments": n}
                              for s, (n, m) in sorted(self.garments.items())}}


def _score(tally: _Tally, proposals: list[Proposal], truth: dict[int, dict], owner: np.ndarray,
           occluded: set[int], sizes: dict[int, float]) -> None:
    """Adds one image: ``truth`` garment id -> its grasp annotation; ``owner`` the garment id
    under each pixel (0: none)."""
    hits: dict[int, list[list]] = {}
    h, w = owner.shape
    for proposal in proposals:
        tally.proposals += 1
        under = {int(owner[min(h - 1, max(0, int(y))), min(w - 1, max(0, int(x)))]) for x, y in proposal.points}
        garment = under.pop() if len(under) == 1 else 0
        if garment in occluded:
            tally.occluded += 1
        if garment not in truth:
            tally.wrong += 1
            continue
        hits.setdefault(garment, []).append(proposal.points)
    for garment, ann in truth.items():
        points = np.asarray(ann["keypoints"], float).reshape(-1, 3)[:, :2].tolist()
        row = tally.garments.setdefault(ann.get("state", "?"), [0, 0])
        row[0] += 1
        tolerance = PCK_SHARE * sizes[garment]
        tally.reached += garment in hits
        row[1] += any(_close(p, points, tolerance) for p in hits.get(garment, []))


def evaluate_grasp(data: Path, predictions: Path, split: str | None = "val",
                   profile: GraspProfile | None = None) -> dict:
    """PCK and the wrong and occluded shares per action, for the images both folders list."""
    data, predictions = Path(data), Path(predictions)
    grasp_doc = read_json(df.task_file(data, df.GRASP_TASK))
    profile = profile or load_profile()
    actions = {c["id"]: c["name"] for c in grasp_doc.get("categories", [])}
    unknown = sorted(set(actions.values()) - set(profile.names))
    if unknown:
        raise TeelabError(f"{data}/grasp.json: actions {', '.join(unknown)} are not in the grasp profile")
    gt_state, gt_layer = (read_json(df.task_file(data, t)) for t in ("state", "layer"))
    gt_parts = read_json(df.task_file(data, "parts")) if df.task_file(data, "parts").is_file() else None
    parts_index = _by_image(gt_parts) if gt_parts is not None else None
    pred = {t: read_json(df.task_file(predictions, t)) for t in ("state", "layer", "parts")
            if df.task_file(predictions, t).is_file()}
    if "state" not in pred:
        raise TeelabError(f"{predictions}: no state.json to build grasp proposals from")
    state_images, state_anns = _by_image(gt_state)
    _, layer_anns = _by_image(gt_layer)
    grasp_images, grasp_anns = _by_image(grasp_doc)
    indexed = {task: _by_image(doc) for task, doc in pred.items()}
    layer_names = {c["id"]: c["name"] for c in gt_layer.get("categories", [])}
    modes = [*MODES, TRUE_PARTS] if gt_parts is not None else list(MODES)
    tallies = {a: {m: _Tally() for m in modes} for a in actions.values()}
    scored = 0
    for name, image in grasp_images.items():
        if (split not in (None, "all") and df.image_split(image) != split) or not df.is_labelled(image) \
                or name not in indexed["state"][0] or name not in state_images:
            continue
        scored += 1
        h, w = int(image["height"]), int(image["width"])
        owner = np.zeros((h, w), np.int64)
        sizes = {}
        for ann in state_anns.get(state_images[name]["id"], []):
            owner[_mask(ann["segmentation"], h, w)] = ann["id"]
            sizes[ann["id"]] = float(np.hypot(ann["bbox"][2], ann["bbox"][3]))
        occluded = {a["id"] for a in layer_anns.get(state_images[name]["id"], [])
                    if layer_names.get(a["category_id"]) == "occluded"}
        per_task = {task: _instances(pred[task], images[name], anns)
                    for task, (images, anns) in indexed.items() if name in images}
        garments = garments_from_predictions(per_task, min_score=profile.min_garment_score)
        with_true_parts = None
        if parts_index is not None:
            true_parts = _instances(gt_parts, parts_index[0][name], parts_index[1]) if name in parts_index[0] else []
            with_true_parts = garments_from_predictions({**per_task, "parts": true_parts},
                                                        min_score=profile.min_garment_score)
        for category, action in actions.items():
            truth = {a["garment_id"]: a for a in grasp_anns.get(image["id"], []) if a["category_id"] == category}
            for mode, fallback in MODES.items():
                proposals = propose(garments, profile, action, fallback=fallback)
                _score(tallies[action][mode], proposals, truth, owner, occluded, sizes)
            if with_true_parts is not None:
                _score(tallies[action][TRUE_PARTS], propose(with_true_parts, profile, action), truth, owner,
                       occluded, sizes)
    if not scored:
        raise TeelabError(f"{predictions}: no image of split {split} in common with {data}/grasp.json")
    return {"images": scored, "pck_share": PCK_SHARE, "min_garment_score": profile.min_garment_score,
            "actions": {a: {m: t.to_json() for m, t in modes.items()} for a, modes in tallies.items()}}


def format_grasp(report: dict) -> list[str]:
    """Text lines for ``teelab eval``: one line per action and mode, then PCK per state."""
    lines = [f"grasp: {report['images']} images, PCK within {report['pck_share']:.0%} of the garment's size"]
    for action, modes in report["actions"].items():
        for mode, row in modes.items():
            states = "  ".join(f"{s} {v['pck']:.2f} ({v['garments']})" for s, v in row["per_state"].items())
            lines.append(f"  {action:<12}{mode:<14} PCK {row['pck']:.3f} ({row['matched']}/{row['garments']},"
                         f" {row['reached']} with a proposal)  proposals {row['proposals']}  wrong {row['wrong_share']:.3f}"
                         f"  occluded {row['occluded_share']:.3f}   {states}")
    return lines
