"""Effort per model version, from the audit log: the actions each reviewed image took,
for the version whose proposals it held; ``teelab models list`` shows them."""

from __future__ import annotations

import json
import shutil

from labeller import edits
from labeller.effort import effort_by_version
from labeller.importer import import_source
from labeller.preannotate import import_predictions
from labeller.records import load_image
from labeller.simulated_annotator import SimulatedAnnotator, read_truth
from labeller.synthetic import generate_dataset
from model.data import dataset_folder as dsf
from tests.conftest import run_teelab
from tests.store_support import db_url, workspace  # noqa: F401


def _guesses(truth, out, keep: int):
    """Predictions from the truth: the first ``keep`` garments of each image, exact."""
    out.mkdir()
    for task in ("state", "layer", "parts"):
        doc = json.loads(dsf.task_file(truth, task).read_text())
        firsts: dict[int, list] = {}
        for ann in doc["annotations"]:
            firsts.setdefault(ann["image_id"], []).append(ann)
        doc["annotations"] = [{**a, "score": 0.9} for anns in firsts.values() for a in anns[:keep]]
        if task == "parts":
            doc["annotations"] = []
        (out / f"{task}.json").write_text(json.dumps(doc))
    return out


def test_each_version_gets_the_actions_its_proposals_needed(workspace, tmp_path):  # noqa: F811
    ws = workspace
    truth = tmp_path / "truth"
    generate_dataset(truth, 4, seed=5, imgsz=160, scenes=["gaps"])
    shutil.copytree(truth / "images", tmp_path / "photos")
    ids = import_source(ws, tmp_path / "photos", "images").image_ids
    truths = read_truth(truth, ws)
    annotator = SimulatedAnnotator(ws)

    import_predictions(ws, _guesses(truth, tmp_path / "weak", keep=0), "weak")
    weak = [annotator.review(i, truths[load_image(ws, i).file_name]) for i in ids[:2]]
    import_predictions(ws, _guesses(truth, tmp_path / "good", keep=9), "good")  # the rest only
    good = [annotator.review(i, truths[load_image(ws, i).file_name]) for i in ids[2:3]]
    # A person reviews the last image: accepts what the good model proposed, undoes, redoes.
    record = load_image(ws, ids[3])
    edits.mark_reviewed(ws, "ann", record.id, record.version)
    edits.undo(ws, "ann")
    edits.redo(ws, "ann")

    efforts = effort_by_version(ws)
    assert efforts["weak"].images == 2
    assert efforts["weak"].actions == sum(sum(c.values()) for c in weak)
    assert efforts["good"].images == 2  # the simulated review and the person's
    assert efforts["good"].actions == sum(sum(c.values()) for c in good) + 3
    assert efforts["weak"].per_image > efforts["good"].per_image

    result = run_teelab("models", "list", "--workspace", ws.path, "--json")
    assert result.returncode == 0, result.stderr
    rows = {r["name"]: r["effort"] for r in json.loads(result.stdout)["versions"]}
    assert rows["weak"]["actions_per_image"] == round(efforts["weak"].per_image, 3)
    text = run_teelab("models", "list", "--workspace", ws.path).stdout
    assert f"actions/image {efforts['good'].per_image:.2f} over 2 reviews" in text
