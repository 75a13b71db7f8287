"""The store's status vocabulary: every value a status or source column may hold.

DESIGN section 7 names these words; the store keeps them as plain strings (so a row reads
the same from SQL), and every layer spells them through these names instead of literals.
"""

from __future__ import annotations

from typing import Final


class Review:
    """``Shape.status`` and ``Label.status``: where a proposal stands in review."""

    PROPOSED: Final = "proposed"   # made by a model, nobody has looked at it
    ACCEPTED: Final = "accepted"   # a person (or an import) confirmed it as it was
    EDITED: Final = "edited"       # a person changed it
    REJECTED: Final = "rejected"   # a person dismissed it; kept for the audit and gate
    BY_PERSON: Final = (ACCEPTED, EDITED)
    ALL: Final = (PROPOSED, ACCEPTED, EDITED, REJECTED)


class Source:
    """``Shape.source`` and ``Label.source``: who made it."""

    MODEL: Final = "model"
    PERSON: Final = "person"
    IMPORT: Final = "import"
    ALL: Final = (MODEL, PERSON, IMPORT)


class ImageStatus:
    """``Image.status``: every task of the image reviewed or not."""

    UNREVIEWED: Final = "unreviewed"
    REVIEWED: Final = "reviewed"
    ALL: Final = (UNREVIEWED, REVIEWED)


class VersionStatus:
    """``ModelVersion.status``; exactly one version of a workspace is active at a time."""

    TRAINING: Final = "training"
    CANDIDATE: Final = "candidate"
    ACTIVE: Final = "active"
    REJECTED: Final = "rejected"
    ALL: Final = (TRAINING, CANDIDATE, ACTIVE, REJECTED)


class RunStatus:
    """``TrainingRun.status``: a retrain job from request to end."""

    QUEUED: Final = "queued"
    RUNNING: Final = "running"
    FINISHED: Final = "finished"
    FAILED: Final = "failed"
    OPEN: Final = (QUEUED, RUNNING)
    ENDED: Final = (FINISHED, FAILED)
    ALL: Final = (QUEUED, RUNNING, FINISHED, FAILED)
