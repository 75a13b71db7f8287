"""The learning queue orders on a hand-built store: each serves what it claims.

Proposals and the model's image signals are stored through pre-annotation's own path
(:func:`labeller.preannotate.store_proposals`), with the numbers chosen here."""

from __future__ import annotations

import pytest

from db.models import Image
from labeller.diversity import rank_queue
from labeller.doubt import image_doubt
from labeller.locks import release_image
from labeller.preannotate import Proposal
from labeller.queue import next_image
from labeller.versions import register_model_version
from tests.queue_store import SQUARE, clustered, images, review, store
from tests.store_support import db_url, workspace  # noqa: F401


def _serve(ws, order: str, count: int) -> list[int]:
    served: list[int] = []
    for _ in range(count):
        served.append(next_image(ws, "ann", order, skip=served))
    return served


def test_uncertain_serves_the_images_the_model_was_least_sure_of_first(workspace, tmp_path):  # noqa: F811
    ws = workspace
    register_model_version(ws, "v1", status="active")
    ids = images(ws, tmp_path, ["sure", "tie", "layers", "mask", "guesses", "empty"])
    store(ws, ids["sure"], margin=0.9, quality=0.95, low=0)
    store(ws, ids["tie"], margin=0.05, quality=0.95, low=0)        # two classes nearly tie
    store(ws, ids["layers"], margin=0.9, quality=0.95, low=0, layer="elsewhere")
    store(ws, ids["mask"], margin=0.9, quality=0.3, low=0)         # a blurry mask
    store(ws, ids["guesses"], margin=0.9, quality=0.95, low=6)     # many low-confidence guesses
    store(ws, ids["empty"], nothing=True, low=0)                   # found nothing at all
    served = _serve(ws, "uncertain", 6)
    assert served[0] == ids["empty"] and served[-1] == ids["sure"]
    assert set(served[1:5]) == {ids[k] for k in ("tie", "layers", "mask", "guesses")}
    with ws.session() as session:
        stored = [session.get(Image, i).doubt for i in served]
    assert stored == sorted(stored, reverse=True) and len(set(served)) == 6
    assert stored[-1] == pytest.approx(image_doubt(
        [Proposal("state", 0, 0.95, SQUARE, None, 0.9, 0.95),
         Proposal("layer", 0, 0.95, SQUARE)], [1.0], 0))
    review(ws, ids["empty"])
    assert next_image(ws, "ann", "uncertain") == served[1]  # reviewed images leave the order


def test_diverse_serves_images_unlike_the_reviewed_ones_first(workspace, tmp_path):  # noqa: F811
    ws = workspace
    register_model_version(ws, "v1", status="active")
    ids = clustered(ws, tmp_path)
    served = _serve(ws, "diverse", 6)
    # b and c, the looks nobody reviewed, each get one image before anything repeats a look.
    assert {served[0], served[1]} in ({ids["b1"], ids["c1"]}, {ids["b2"], ids["c1"]})
    assert ids["a1"] not in served and len(set(served)) == 6
    review(ws, ids["c1"])
    rank_queue(ws)  # c is reviewed now too: b comes first, then the nearest repeats
    assert next_image(ws, "carl", "diverse") in (ids["b1"], ids["b2"])


def test_mix_serves_unsure_images_among_the_unlike_ones(workspace, tmp_path):  # noqa: F811
    ws = workspace
    register_model_version(ws, "v1", status="active")
    ids = clustered(ws, tmp_path)
    # a3 is the least sure of all, but looks like the reviewed a1: uncertain takes it first,
    # mix takes the unsure image of a look nobody reviewed (b2).
    served = _serve(ws, "mix", 6)
    assert served[0] == ids["b2"] and served.index(ids["c1"]) < served.index(ids["a2"])
    release_image(ws, "ann")
    assert next_image(ws, "carl", "uncertain") == ids["a3"]
