"""The learning queue orders on a hand-built store: each serves what it claims.

Proposals and the model's image signals are stored through pre-annotation's own path
(:func:`labeller.preannotate.store_proposals`), with the numbers chosen here."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from db.models import Image
from labeller import edits
from labeller.diversity import rank_queue
from labeller.doubt import image_doubt
from labeller.importer import import_source
from labeller.locks import release_image
from labeller.preannotate import ImageSignals, PreannotateReport, Proposal, store_proposals
from labeller.queue import next_image
from labeller.records import load_image
from labeller.versions import register_model_version
from tests.store_support import db_url, workspace  # noqa: F401

SQUARE = [[10.0, 10.0, 50.0, 10.0, 50.0, 50.0, 10.0, 50.0]]
ELSEWHERE = [[52.0, 52.0, 62.0, 52.0, 62.0, 62.0, 52.0, 62.0]]


def _images(ws, tmp_path, names: list[str]) -> dict[str, int]:
    folder = tmp_path / "plain"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name in names:
        cv2.imwrite(str(folder / f"{name}.png"), rng.integers(0, 255, (64, 64, 3), np.uint8))
    report = import_source(ws, folder, "images")
    by_file = {load_image(ws, i).file_name: i for i in report.image_ids}
    return {name: by_file[f"{name}.png"] for name in names}


def _store(ws, image_id: int, score: float = 0.95, margin: float | None = None,
           quality: float | None = None, layer: str = "same", low: int | None = None,
           pooled=None, nothing: bool = False) -> None:
    proposals = [] if nothing else [Proposal("state", 0, score, SQUARE, None, margin, quality)]
    if layer != "none" and not nothing:
        proposals.append(Proposal("layer", 0, score, SQUARE if layer == "same" else ELSEWHERE))
    signals = ImageSignals(None if pooled is None else np.asarray(pooled, float), low)
    store_proposals(ws, image_id, 1, proposals, PreannotateReport("v1"), signals=signals)


def _serve(ws, order: str, count: int) -> list[int]:
    served: list[int] = []
    for _ in range(count):
        served.append(next_image(ws, "ann", order, skip=served))
    return served


def _review(ws, image_id: int) -> None:
    record = load_image(ws, image_id)
    edits.mark_reviewed(ws, "ann", image_id, record.version)


def test_uncertain_serves_the_images_the_model_was_least_sure_of_first(workspace, tmp_path):  # noqa: F811
    ws = workspace
    register_model_version(ws, "v1", status="active")
    ids = _images(ws, tmp_path, ["sure", "tie", "layers", "mask", "guesses", "empty"])
    _store(ws, ids["sure"], margin=0.9, quality=0.95, low=0)
    _store(ws, ids["tie"], margin=0.05, quality=0.95, low=0)        # two classes nearly tie
    _store(ws, ids["layers"], margin=0.9, quality=0.95, low=0, layer="elsewhere")
    _store(ws, ids["mask"], margin=0.9, quality=0.3, low=0)         # a blurry mask
    _store(ws, ids["guesses"], margin=0.9, quality=0.95, low=6)     # many low-confidence guesses
    _store(ws, ids["empty"], nothing=True, low=0)                   # found nothing at all
    served = _serve(ws, "uncertain", 6)
    assert served[0] == ids["empty"] and served[-1] == ids["sure"]
    assert set(served[1:5]) == {ids[k] for k in ("tie", "layers", "mask", "guesses")}
    with ws.session() as session:
        stored = [session.get(Image, i).doubt for i in served]
    assert stored == sorted(stored, reverse=True) and len(set(served)) == 6
    assert stored[-1] == pytest.approx(image_doubt(
        [Proposal("state", 0, 0.95, SQUARE, None, 0.9, 0.95),
         Proposal("layer", 0, 0.95, SQUARE)], [1.0], 0))
    _review(ws, ids["empty"])
    assert next_image(ws, "ann", "uncertain") == served[1]  # reviewed images leave the order


def _clustered(ws, tmp_path):
    """Three looks: a (four images, one reviewed), b (two), c (one); doubt by score."""
    names = ["a1", "a2", "a3", "a4", "b1", "b2", "c1"]
    ids = _images(ws, tmp_path, names)
    rng = np.random.default_rng(1)
    looks = {"a": np.eye(8)[0], "b": np.eye(8)[3], "c": np.eye(8)[6]}
    scores = {"a1": 0.9, "a2": 0.9, "a3": 0.2, "a4": 0.9, "b1": 0.9, "b2": 0.5, "c1": 0.9}
    for name in names:
        pooled = looks[name[0]] + rng.normal(0.0, 0.02, 8)
        _store(ws, ids[name], score=scores[name], layer="none", pooled=pooled)
    _review(ws, ids["a1"])
    rank_queue(ws)
    return ids


def test_diverse_serves_images_unlike_the_reviewed_ones_first(workspace, tmp_path):  # noqa: F811
    ws = workspace
    register_model_version(ws, "v1", status="active")
    ids = _clustered(ws, tmp_path)
    served = _serve(ws, "diverse", 6)
    # b and c, the looks nobody reviewed, each get one image before anything repeats a look.
    assert {served[0], served[1]} in ({ids["b1"], ids["c1"]}, {ids["b2"], ids["c1"]})
    assert ids["a1"] not in served and len(set(served)) == 6
    _review(ws, ids["c1"])
    rank_queue(ws)  # c is reviewed now too: b comes first, then the nearest repeats
    assert next_image(ws, "carl", "diverse") in (ids["b1"], ids["b2"])


def test_mix_serves_unsure_images_among_the_unlike_ones(workspace, tmp_path):  # noqa: F811
    ws = workspace
    register_model_version(ws, "v1", status="active")
    ids = _clustered(ws, tmp_path)
    # a3 is the least sure of all, but looks like the reviewed a1: uncertain takes it first,
    # mix takes the unsure image of a look nobody reviewed (b2).
    served = _serve(ws, "mix", 6)
    assert served[0] == ids["b2"] and served.index(ids["c1"]) < served.index(ids["a2"])
    release_image(ws, "ann")
    assert next_image(ws, "carl", "uncertain") == ids["a3"]
