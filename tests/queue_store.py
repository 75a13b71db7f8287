"""A hand-built store for the queue-order tests: small images whose proposals and model
signals (scores, margins, mask qualities, pooled features) are chosen by the test and stored
through pre-annotation's own path (:func:`labeller.preannotate.store_proposals`)."""

from __future__ import annotations

import cv2
import numpy as np

from labeller import edits
from labeller.diversity import rank_queue
from labeller.importer import import_source
from labeller.preannotate import ImageSignals, PreannotateReport, Proposal, store_proposals
from labeller.records import load_image

SQUARE = [[10.0, 10.0, 50.0, 10.0, 50.0, 50.0, 10.0, 50.0]]
ELSEWHERE = [[52.0, 52.0, 62.0, 52.0, 62.0, 62.0, 52.0, 62.0]]


def images(ws, tmp_path, names: list[str]) -> dict[str, int]:
    """Imports one small noise image per name; name -> image id."""
    folder = tmp_path / "plain"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name in names:
        cv2.imwrite(str(folder / f"{name}.png"), rng.integers(0, 255, (64, 64, 3), np.uint8))
    report = import_source(ws, folder, "images")
    by_file = {load_image(ws, i).file_name: i for i in report.image_ids}
    return {name: by_file[f"{name}.png"] for name in names}


def store(ws, image_id: int, score: float = 0.95, margin: float | None = None,
          quality: float | None = None, layer: str = "same", low: int | None = None,
          pooled=None, nothing: bool = False) -> None:
    """One garment proposal (and its layer: on the same shape, ``elsewhere`` or ``none``)
    from version id 1, with the image's ``low`` guesses and ``pooled`` features."""
    proposals = [] if nothing else [Proposal("state", 0, score, SQUARE, None, margin, quality)]
    if layer != "none" and not nothing:
        proposals.append(Proposal("layer", 0, score, SQUARE if layer == "same" else ELSEWHERE))
    signals = ImageSignals(None if pooled is None else np.asarray(pooled, float), low)
    store_proposals(ws, image_id, 1, proposals, PreannotateReport("v1"), signals=signals)


def review(ws, image_id: int) -> None:
    record = load_image(ws, image_id)
    edits.mark_reviewed(ws, "ann", image_id, record.version)


def clustered(ws, tmp_path):
    """Three looks: a (four images, one reviewed), b (two), c (one); doubt by score."""
    names = ["a1", "a2", "a3", "a4", "b1", "b2", "c1"]
    ids = images(ws, tmp_path, names)
    rng = np.random.default_rng(1)
    looks = {"a": np.eye(8)[0], "b": np.eye(8)[3], "c": np.eye(8)[6]}
    scores = {"a1": 0.9, "a2": 0.9, "a3": 0.2, "a4": 0.9, "b1": 0.9, "b2": 0.5, "c1": 0.9}
    for name in names:
        pooled = looks[name[0]] + rng.normal(0.0, 0.02, 8)
        store(ws, ids[name], score=scores[name], layer="none", pooled=pooled)
    review(ws, ids["a1"])
    rank_queue(ws)
    return ids
