"""The simulated annotator leaves exactly the ground truth in the store, through the UI's edits."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from sqlalchemy import func, select

from db.models import AuditEntry
from labeller.exporter import export_store
from labeller.importer import import_source
from labeller.preannotate import import_predictions
from labeller.records import image_ids, load_image
from labeller.simulated_annotator import ACCEPT_IOU, SimulatedAnnotator, read_truth
from labeller.synthetic import generate_dataset
from tests.store_support import db_url, workspace  # noqa: F401

pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
TASKS = ("state", "layer", "parts")


def _shrunk(polygon: list, factor: float) -> list:
    out = []
    for ring in polygon:
        xy = np.asarray(ring, float).reshape(-1, 2)
        centre = xy.mean(axis=0)
        out.append(((xy - centre) * factor + centre).round(2).ravel().tolist())
    return out


def _predictions(truth_dir, out):
    """A model's guesses made from the truth: per image the first garment exact, the second
    with the wrong state, the third too small (IoU ~0.64), the rest missed; one spurious
    square; parts of the first garment exact, the rest missed."""
    docs = {t: json.loads((truth_dir / f"{t}.json").read_text()) for t in TASKS}
    kept: dict[str, list] = {t: [] for t in TASKS}
    by_image: dict[int, list] = {}
    for ann in docs["state"]["annotations"]:
        by_image.setdefault(ann["image_id"], []).append(ann)
    exact_garments = set()
    for image_id, anns in by_image.items():
        for k, ann in enumerate(anns[:3]):
            guess = {**ann, "score": 0.9}
            if k == 1:
                guess["category_id"] = 5 if ann["category_id"] != 5 else 6
            if k == 2:
                guess["segmentation"] = _shrunk(ann["segmentation"], 0.8)
            kept["state"].append(guess)
            if k == 0:
                exact_garments.add(ann["id"])
        kept["state"].append({"id": 10_000 + image_id, "image_id": image_id, "category_id": 1, "score": 0.5,
                              "segmentation": [[1, 1, 9, 1, 9, 9, 1, 9]], "iscrowd": 0})
    guessed = {a["id"]: a for a in kept["state"]}
    for ann in docs["layer"]["annotations"]:
        if ann["id"] in guessed:
            kept["layer"].append({**ann, "segmentation": guessed[ann["id"]]["segmentation"], "score": 0.8})
    kept["parts"] = [{**a, "score": 0.7} for a in docs["parts"]["annotations"] if a["garment_id"] in exact_garments]
    out.mkdir()
    for task in TASKS:
        (out / f"{task}.json").write_text(json.dumps({**docs[task], "annotations": kept[task]}))
    return out


def _mask(polygon, h, w):
    return mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polygon, h, w))).astype(bool)


def test_the_store_ends_holding_the_truth_and_every_action_is_an_edit(workspace, tmp_path):  # noqa: F811
    ws = workspace
    truth_dir = tmp_path / "truth"
    generate_dataset(truth_dir, 4, seed=9, imgsz=192, scenes=["gaps", "pile"])
    shutil.copytree(truth_dir / "images", tmp_path / "photos")
    import_source(ws, tmp_path / "photos", "images")
    import_predictions(ws, _predictions(truth_dir, tmp_path / "preds"), "guess-v1")

    annotator = SimulatedAnnotator(ws)
    truths = read_truth(truth_dir, ws)
    for image_id in image_ids(ws):
        annotator.review(image_id, truths[load_image(ws, image_id).file_name])
    counts = annotator.actions
    assert counts["accept"] >= 4 and counts["reject"] >= 4 and counts["done"] == 4
    assert counts["fix_class"] >= 4 and counts["redraw"] >= 1 and counts["draw"] >= 1
    with ws.session() as session:
        rows = session.scalar(select(func.count()).select_from(AuditEntry).where(AuditEntry.user == "simulated"))
    assert rows == sum(counts.values())  # one edit per counted action, nothing else

    export_store(ws, tmp_path / "out", reviewed_only=True)
    for task in TASKS:
        true_doc = json.loads((truth_dir / f"{task}.json").read_text())
        got_doc = json.loads((tmp_path / "out" / f"{task}.json").read_text())
        names = {c["id"]: c["name"] for c in true_doc["categories"]}
        got_names = {c["id"]: c["name"] for c in got_doc["categories"]}
        true_files = {i["id"]: i["file_name"] for i in true_doc["images"]}
        got_files = {i["id"]: i["file_name"] for i in got_doc["images"]}
        sizes = {i["file_name"]: (i["height"], i["width"]) for i in true_doc["images"]}
        for file_name, (h, w) in sizes.items():
            want = [(names[a["category_id"]], _mask(a["segmentation"], h, w)) for a in true_doc["annotations"]
                    if true_files[a["image_id"]] == file_name]
            have = [(got_names[a["category_id"]], _mask(a["segmentation"], h, w)) for a in got_doc["annotations"]
                    if got_files[a["image_id"]] == file_name]
            assert len(have) == len(want), (task, file_name)
            for name, mask in want:  # each true shape has its own stored twin with its class
                ious = [(m & mask).sum() / (m | mask).sum() for n, m in have if n == name]
                assert ious and max(ious) >= ACCEPT_IOU - 0.02, (task, file_name, name, ious)
