"""The store's one time format, in a module of its own so that reading the store's
records (versions, runs, locks) does not import the shape geometry (OpenCV, pycocotools)."""

from __future__ import annotations

from datetime import UTC, datetime


def utcnow() -> datetime:
    """Naive UTC, the one time format the store keeps."""
    return datetime.now(UTC).replace(tzinfo=None)
