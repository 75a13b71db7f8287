"""The review queue: each mode's order, and two annotators never get the same image."""

import json
import shutil

import pytest

from common.errors import TeelabError
from common.files import write_json_atomic
from labeller import edits
from labeller.importer import import_source
from labeller.locks import lock_image
from labeller.preannotate import import_predictions
from labeller.queue import next_image, progress, set_priorities
from labeller.records import load_image
from model.data import dataset_folder as dsf
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401

N = 6
SCORES = [0.9, 0.3, 0.7, 0.5, 0.95, 0.6]  # per image; image 2 is the most uncertain


@pytest.fixture
def proposed(workspace, tmp_path):  # noqa: F811
    src = make_dataset(tmp_path / "src", n=N)
    shutil.copytree(src / "images", tmp_path / "plain")
    ids = import_source(workspace, tmp_path / "plain").image_ids
    out = tmp_path / "pred"
    out.mkdir()
    for task in ("state", "layer", "parts"):
        doc = json.loads(dsf.task_file(src, task).read_text())
        for ann in doc["annotations"]:
            ann["score"] = SCORES[ann["image_id"] - 1]
        write_json_atomic(dsf.task_file(out, task), doc)
    import_predictions(workspace, out, "v1")
    return workspace, ids


def test_label_mode_gives_the_most_uncertain_unreviewed_image_first(proposed):
    ws, ids = proposed
    order = sorted(range(N), key=lambda i: SCORES[i])
    expected = [ids[i] for i in order]
    seen = []
    for _ in range(N):
        seen.append(next_image(ws, "ann", "label", skip=seen))
    assert seen == expected
    assert next_image(ws, "ann", "label", skip=seen) is None
    rec = load_image(ws, expected[0])
    edits.mark_reviewed(ws, "ann", rec.id, rec.version)
    assert next_image(ws, "ann", "label") == expected[1]


def test_label_mode_takes_higher_priority_first_then_the_most_uncertain(proposed):
    ws, ids = proposed
    surest, second_surest = ids[4], ids[0]  # scores 0.95 and 0.9
    version = load_image(ws, surest).version
    set_priorities(ws, {surest: 2, second_surest: 1})
    by_uncertainty = [ids[i] for i in sorted(range(N), key=lambda i: SCORES[i])]
    rest = [i for i in by_uncertainty if i not in (surest, second_surest)]
    seen = []
    for _ in range(N):
        seen.append(next_image(ws, "ann", "label", skip=seen))
    assert seen == [surest, second_surest, *rest]
    assert load_image(ws, surest).version == version  # a priority is not an edit


def test_two_annotators_never_get_the_same_image(proposed):
    ws, ids = proposed
    first = next_image(ws, "ann", "label")
    second = next_image(ws, "bob", "label")
    assert first != second
    assert load_image(ws, first).locked_by == "ann"
    assert load_image(ws, second).locked_by == "bob"
    third = next_image(ws, "ann", "label", skip=[first])
    assert third not in (first, second)
    assert load_image(ws, first).locked_by is None  # ann let go of the image she left
    assert next_image(ws, "ann", "label") == first  # and may come back to it


def test_review_errors_finds_disagreements_and_failed_checks(proposed):
    ws, ids = proposed
    assert next_image(ws, "ann", "review-errors") is None
    rec = load_image(ws, ids[0])
    garment = next(s for s in rec.shapes if s.task == "state")
    edits.relabel(ws, "ann", rec.id, rec.version, garment.id, "state", "fold-s")  # changed class
    rec = load_image(ws, ids[3])
    part = next(s for s in rec.shapes if s.task == "parts")
    v = edits.reject(ws, "ann", rec.id, rec.version, part.id)  # spurious
    edits.add_shape(ws, "ann", rec.id, v.version, "state", [[1, 1, 9, 1, 9, 9, 1, 9]],
                    {"state": "stack", "layer": "top"})  # missed by the model
    rec = load_image(ws, ids[4])
    part = next(s for s in rec.shapes if s.task == "parts")
    edits.replace_polygon(ws, "ann", rec.id, rec.version, part.id, [[1, 1, 9, 1, 9, 9]])
    assert load_image(ws, ids[3]).error_count == 2
    got = []
    for _ in range(4):
        got.append(next_image(ws, "ann", "review-errors", skip=got))
    # Most problems first; ids[4]'s moved part is both a redrawn polygon and outside its garment.
    assert got[:2] in ([ids[3], ids[4]], [ids[4], ids[3]]) and got[2] == ids[0]
    assert got[3] is None


def test_occluded_piles_gives_only_piles(proposed):
    ws, ids = proposed
    piles = [ids[i] for i in range(N) if i % 3 == 1]  # make_dataset's pile scenes
    got = []
    while (image_id := next_image(ws, "ann", "occluded-piles", skip=got)) is not None:
        got.append(image_id)
    assert sorted(got) == sorted(piles)
    assert got == sorted(piles, key=lambda i: SCORES[ids.index(i)])


def test_random_mode_reaches_every_image_and_respects_locks(proposed):
    ws, ids = proposed
    lock_image(ws, "bob", ids[0])
    seen = set()
    for _ in range(200):
        seen.add(next_image(ws, "ann", "random"))
    assert seen == set(ids[1:])
    with pytest.raises(TeelabError, match="unknown queue mode"):
        next_image(ws, "ann", "hardest")


def test_progress_counts_reviewed_of_total_by_split(proposed):
    ws, ids = proposed
    rec = load_image(ws, ids[0])
    edits.mark_reviewed(ws, "ann", rec.id, rec.version)
    assert progress(ws) == {"total": N, "reviewed": 1,
                            "splits": {"none": {"total": N, "reviewed": 1}}}
