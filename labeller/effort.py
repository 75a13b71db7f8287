"""Effort per model version: how many actions a reviewed image took, from the audit log.

Every image's log is read in order. A pre-annotation row (written by ``model:VERSION``)
says whose proposals the image holds from then on; every row a person writes after it
(accept, relabel, redraw, reject, draw, undo, ...) is an action, and the ``mark_reviewed``
row (the "done") closes the review, counted as one action too. That review's actions go
to the version whose proposals the image held. Undoing the "done" opens that review again
(its actions carry on, the undo among them) and redoing it closes it again, so an image
counts once per review. Reviews of images no model pre-annotated count for no version. The simulated annotator writes the same rows as a person, so its
reviews count the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select

from db.models import AuditEntry
from labeller.audit import MODEL_USER_PREFIX
from labeller.workspace import Workspace

REVIEWED = "mark_reviewed"
READ_BATCH = 50_000


@dataclass
class VersionEffort:
    images: int = 0     # reviews of images holding this version's proposals
    actions: int = 0    # the actions those reviews took, "done" included

    @property
    def per_image(self) -> float | None:
        return self.actions / self.images if self.images else None

    def to_json(self) -> dict:
        per_image = self.per_image
        return {"reviewed_images": self.images, "actions": self.actions,
                "actions_per_image": None if per_image is None else round(per_image, 3)}


def effort_by_version(ws: Workspace) -> dict[str, VersionEffort]:
    """Model version name -> the effort its proposals needed in real reviews."""
    efforts: dict[str, VersionEffort] = {}
    holding: dict[int, tuple[str | None, int]] = {}  # image -> (version, actions so far)
    done_rows: set[int] = set()                       # every "done" row seen
    closed: dict[int, tuple[str | None, int]] = {}   # "done" row -> the review it counts
    last = 0
    while True:  # in id order, a batch at a time, so a long log never sits in memory whole
        with ws.session() as session:
            rows = session.execute(
                select(AuditEntry.id, AuditEntry.image_id, AuditEntry.user, AuditEntry.action,
                       AuditEntry.target_id)
                .where(AuditEntry.image_id.is_not(None), AuditEntry.id > last)
                .order_by(AuditEntry.id).limit(READ_BATCH)).all()
        if not rows:
            return efforts
        last = rows[-1].id
        for row_id, image_id, user, action, target in rows:
            version, actions = holding.get(image_id, (None, 0))
            if user.startswith(MODEL_USER_PREFIX):
                holding[image_id] = (user[len(MODEL_USER_PREFIX):], 0)
                continue
            actions += 1
            done = row_id if action == REVIEWED else None
            if action == "redo" and target in done_rows and target not in closed:
                done = target  # the "done" is back: the same review closes again
            if action == "undo" and target in closed:  # the review is open again
                version, counted = closed.pop(target)
                _count(efforts, version, -1, -counted)
                actions += counted
            elif done is not None:
                _count(efforts, version, 1, actions)
                done_rows.add(done)
                closed[done] = (version, actions)
                actions = 0
            holding[image_id] = (version, actions)


def _count(efforts: dict[str, VersionEffort], version: str | None, images: int,
           actions: int) -> None:
    if version is None:
        return
    effort = efforts.setdefault(version, VersionEffort())
    effort.images += images
    effort.actions += actions
