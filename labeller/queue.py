"""The review queue: which image an annotator sees next.

Each mode is one indexed query over the per-image summary columns (see
:mod:`labeller.summary` and the ``ix_images_*_queue`` indexes), followed by a conditional
UPDATE that takes the image's lock, so two annotators never get the same image.

- ``label``: images nobody has reviewed, highest ``priority`` first (0 unless set with
  :func:`set_priorities`), then most uncertain first.
- ``uncertain``: unreviewed images the model was least sure of when it pre-annotated them
  first (``doubt``, :mod:`labeller.doubt`).
- ``diverse``: unreviewed images unlike those already reviewed first (``diverse_rank``,
  :mod:`labeller.diversity`).
- ``mix``: unsure images among those unlike what is reviewed (``mix_rank``).
- ``review-errors``: images where a person and the model disagree, or a consistency
  check fails; most problems first.
- ``occluded-piles``: unreviewed images with an occluded garment, most uncertain first.
- ``random``: any image, uniformly, for unbiased spot checks.
"""

from __future__ import annotations

import random as _random
from collections import Counter
from collections.abc import Collection, Mapping

from sqlalchemy import func, or_, select, update
from sqlalchemy.orm import Session

from common.clock import utcnow
from common.errors import TeelabError
from common.status import ImageStatus
from db.models import Image
from labeller.locks import LOCK_TTL_S, try_lock
from labeller.workspace import Workspace

MODES = ("label", "uncertain", "diverse", "mix", "review-errors", "occluded-piles", "random")
# What each order serves first, in a line (the queue panel shows it).
MODE_HELP = {
    "label": "unreviewed images, priority first, then the least sure proposal",
    "uncertain": "unreviewed images the model was least sure of (scores, class ties, "
                 "masks, state/layer disagreement, low-confidence guesses)",
    "diverse": "unreviewed images most unlike those already reviewed",
    "mix": "unsure images among those most unlike what is reviewed",
    "review-errors": "images where a person and the model disagree, or a check fails",
    "occluded-piles": "unreviewed piles with an occluded garment",
    "random": "any image, uniformly at random",
}
# Candidates read per query; a few may be taken by others between the read and the lock.
CANDIDATES = 8
RANDOM_DRAWS = 32
RANDOM_KEEP = 1


def _candidates(session: Session, user: str, mode: str, skip: Collection[int]) -> list[int]:
    now = utcnow()
    free = or_(Image.locked_until.is_(None), Image.locked_until < now, Image.locked_by == user)
    query = select(Image.id).where(free)
    if skip:
        query = query.where(Image.id.not_in(list(skip)))
    if mode == "label":
        query = query.where(Image.status == ImageStatus.UNREVIEWED).order_by(
            Image.priority.desc(), Image.uncertainty.desc(), Image.id)
    elif mode == "uncertain":
        query = query.where(Image.status == ImageStatus.UNREVIEWED).order_by(Image.doubt.desc(), Image.id)
    elif mode == "diverse":
        query = query.where(Image.status == ImageStatus.UNREVIEWED).order_by(Image.diverse_rank, Image.id)
    elif mode == "mix":
        query = query.where(Image.status == ImageStatus.UNREVIEWED).order_by(Image.mix_rank, Image.id)
    elif mode == "review-errors":
        query = query.where(Image.error_count > 0).order_by(Image.error_count.desc(), Image.id)
    elif mode == "occluded-piles":
        query = query.where(Image.n_occluded > 0, Image.status == ImageStatus.UNREVIEWED).order_by(
            Image.uncertainty.desc(), Image.id)
    elif mode == "random":
        return _random_candidates(session, query, skip)
    else:
        raise TeelabError(f"unknown queue mode {mode!r}; modes: {', '.join(MODES)}")
    return list(session.scalars(query.limit(CANDIDATES)))


def _random_candidates(session: Session, query, skip: Collection[int]) -> list[int]:
    """Uniform over images: draw ids in the id range and keep those that exist and are
    free (images are never deleted, so the range is nearly dense and few draws miss).
    Only when many draws miss does it fall back to the first free id after a draw."""
    # Two queries: SQLite answers a lone min() or max() from the index, but scans for both.
    low = session.scalar(select(func.min(Image.id)))
    high = session.scalar(select(func.max(Image.id)))
    if low is None:
        return []
    found: list[int] = []
    for _draw in range(RANDOM_DRAWS):
        pick = _random.randint(low, high)
        if pick in skip or pick in found:
            continue
        if session.scalar(query.where(Image.id == pick)) is not None:
            found.append(pick)
            if len(found) == RANDOM_KEEP:
                return found
    if not found:
        pick = _random.randint(low, high)
        found = list(session.scalars(query.where(Image.id >= pick).order_by(Image.id).limit(1)))
        found = found or list(session.scalars(query.order_by(Image.id).limit(1)))
    return found


def next_image(ws: Workspace, user: str, mode: str = "label", skip: Collection[int] = (),
               ttl_s: float = LOCK_TTL_S) -> int | None:
    """The id of the next image for ``user`` in ``mode``, now locked for them (and their
    previous lock let go); None where the queue is empty. ``skip``: ids to pass over, such
    as the image on screen when the user presses "next"."""
    if not user:
        raise TeelabError("the queue needs a user name")
    for _attempt in range(4):
        with ws.session() as session:
            ids = _candidates(session, user, mode, skip)
        if not ids:
            return None
        for image_id in ids:
            with ws.write() as session:
                if try_lock(session, image_id, user, ttl_s):
                    return image_id
    return None


def progress(ws: Workspace) -> dict:
    """Reviewed of total, overall and per split (images with no split count as "none")."""
    with ws.session() as session:
        rows = session.execute(select(Image.split, Image.status, func.count())
                               .group_by(Image.split, Image.status)).all()
    total, reviewed = Counter(), Counter()
    for split, status, count in rows:
        total[split or "none"] += count
        if status == ImageStatus.REVIEWED:
            reviewed[split or "none"] += count
    return {"total": sum(total.values()), "reviewed": sum(reviewed.values()),
            "splits": {s: {"total": total[s], "reviewed": reviewed[s]} for s in sorted(total)}}


def set_priorities(ws: Workspace, priorities: Mapping[int, int]) -> None:
    """Sets the ``label`` order's priority of images (id -> priority; higher comes first).
    Not an edit: the image's version and its summary stay as they are."""
    with ws.write() as session:
        for priority in set(priorities.values()):
            ids = [i for i, p in priorities.items() if p == priority]
            session.execute(update(Image).where(Image.id.in_(ids)).values(priority=priority))
