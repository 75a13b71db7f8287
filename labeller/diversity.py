"""The ``diverse`` and ``mix`` queue orders: images unlike those already reviewed.

At pre-annotation each image gets an embedding: the backbone's features pooled over the
image (:class:`model.predictor.ReviewPrediction`), scaled to length 1 and cut to ``DIMS``
numbers by a fixed random orthonormal projection (distances survive it up to the usual
Johnson-Lindenstrauss spread), then scaled to length 1 again.

A ranking pass (:func:`rank_queue`, run at the end of pre-annotation) then orders the
unreviewed images once, so each order stays one indexed query on the image rows:

- ``diverse_rank``: greedy farthest-point order (k-center): each next image is the one
  farthest from every reviewed image and every image ranked before it, so a run through
  the queue covers what the images look like before it repeats itself;
- ``mix_rank``: the same walk, but each next image maximises ``doubt x distance``: unsure
  images, among those unlike what is reviewed or ranked already.

Only the first ``GREEDY_PICKS`` places are walked one at a time (each costs a pass over all
images); the rest follow by their distance after that walk. Reviewed images keep the
embedding of the version that pre-annotated them, so a later version's images are compared
with an earlier one's: fine-tuning moves the pooled features little, and the next ranking
after a review in another order places the queue again.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sqlalchemy import select, update

from common.status import ImageStatus
from db.models import RANK_LAST, Image, ImageEmbedding
from labeller.workspace import Workspace

DIMS = 32
PROJECTION_SEED = 16
GREEDY_PICKS = 2048
WRITE_BATCH = 1000


def embedding(pooled: np.ndarray) -> list[float]:
    """The stored embedding of pooled backbone features (any length): ``DIMS`` floats."""
    features = np.asarray(pooled, dtype=np.float64).ravel()
    features = features / (np.linalg.norm(features) or 1.0)
    vector = features @ _projection(features.size)
    vector /= np.linalg.norm(vector) or 1.0
    return [round(float(v), 5) for v in vector]


def _projection(size: int) -> np.ndarray:
    """(size, DIMS): a fixed random rotation onto ``DIMS`` axes (orthonormal columns, so
    short vectors keep their distances exactly and long ones are cut down evenly)."""
    gaussian = np.random.default_rng(PROJECTION_SEED).standard_normal((max(size, DIMS), DIMS))
    basis, _ = np.linalg.qr(gaussian)
    return basis[:size]


def greedy_order(candidates: np.ndarray, seeds: np.ndarray, weights: np.ndarray | None = None,
                 picks: int = GREEDY_PICKS) -> list[int]:
    """Indices of ``candidates`` (n, d) in farthest-point order from ``seeds`` (m, d), the
    first ``picks`` one by one and the rest by distance; with ``weights`` (n,) each pick
    maximises ``weight x distance``. Without seeds the first pick is the heaviest, and of
    equal weights the one nearest the mean (the most typical image)."""
    count = len(candidates)
    if count == 0:
        return []
    weights = np.ones(count) if weights is None else np.asarray(weights, dtype=np.float64)
    taken = np.zeros(count, dtype=bool)
    order: list[int] = []
    if len(seeds):
        nearest = np.full(count, np.inf)
        for chunk in range(0, len(seeds), 4096):
            nearest = np.minimum(nearest, _distances(candidates, seeds[chunk:chunk + 4096]).min(1))
    else:
        typical = _distances(candidates, candidates.mean(axis=0, keepdims=True))[:, 0]
        first = int(np.lexsort((typical, -weights))[0])
        order.append(first)
        taken[first] = True
        nearest = _distances(candidates, candidates[first:first + 1])[:, 0]
    while len(order) < min(picks, count):
        best = int(np.argmax(np.where(taken, -np.inf, weights * nearest)))
        order.append(best)
        taken[best] = True
        nearest = np.minimum(nearest, _distances(candidates, candidates[best:best + 1])[:, 0])
    rest = np.flatnonzero(~taken)
    order += rest[np.argsort(-(weights * nearest)[rest], kind="stable")].tolist()
    return order


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    squared = (a * a).sum(1)[:, None] - 2.0 * a @ b.T + (b * b).sum(1)[None, :]
    return np.sqrt(np.clip(squared, 0.0, None))


def rank_queue(ws: Workspace, picks: int = GREEDY_PICKS) -> int:
    """Writes ``diverse_rank`` and ``mix_rank`` of every unreviewed image that has an
    embedding (the others get ``RANK_LAST``); returns how many it ranked."""
    with ws.session() as session:
        rows = session.execute(select(Image.id, Image.status, Image.doubt, ImageEmbedding.vector)
                               .outerjoin(ImageEmbedding, ImageEmbedding.image_id == Image.id)
                               .order_by(Image.id)).all()
    seeds = np.array([r.vector for r in rows if r.status == ImageStatus.REVIEWED and r.vector],
                     dtype=np.float64).reshape(-1, DIMS)
    todo = [r for r in rows if r.status != ImageStatus.REVIEWED and r.vector]
    unranked = [r.id for r in rows if r.status != ImageStatus.REVIEWED and not r.vector]
    vectors = np.array([r.vector for r in todo], dtype=np.float64).reshape(-1, DIMS)
    diverse = _ranks(greedy_order(vectors, seeds, picks=picks))
    mix = _ranks(greedy_order(vectors, seeds, np.array([r.doubt for r in todo]) + 1e-6, picks))
    values = [{"id": r.id, "diverse_rank": int(d), "mix_rank": int(m)}
              for r, d, m in zip(todo, diverse, mix, strict=True)]
    values += [{"id": i, "diverse_rank": RANK_LAST, "mix_rank": RANK_LAST} for i in unranked]
    for start in range(0, len(values), WRITE_BATCH):
        with ws.write() as session:  # by primary key; not an edit, so no version bump
            session.execute(update(Image), values[start:start + WRITE_BATCH])
    return len(todo)


def _ranks(order: Sequence[int]) -> np.ndarray:
    ranks = np.empty(len(order), dtype=np.int64)
    ranks[np.asarray(order, dtype=np.int64)] = np.arange(len(order))
    return ranks
