"""The store's clock: one time format for every row and file the store writes."""

from __future__ import annotations

from datetime import UTC, datetime


def utcnow() -> datetime:
    """Naive UTC, the one time format the store keeps."""
    return datetime.now(UTC).replace(tzinfo=None)
