"""What the browser tests check afterwards: the store, read through the labeller."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from sqlalchemy import select

from db.models import AuditEntry
from labeller.records import ImageRecord, ShapeRecord, load_image
from labeller.workspace import Workspace


class StoreReader:
    def __init__(self, workspace: Path) -> None:
        self.ws = Workspace.open(workspace)

    def image(self, image_id: int) -> ImageRecord:
        return load_image(self.ws, image_id)

    def audit(self, user: str, image_id: int | None = None) -> list[AuditEntry]:
        with self.ws.session() as session:
            query = select(AuditEntry).where(AuditEntry.user == user).order_by(AuditEntry.id)
            if image_id is not None:
                query = query.where(AuditEntry.image_id == image_id)
            return list(session.scalars(query))

    def wait_for(self, image_id: int, done: Callable[[ImageRecord], bool],
                 timeout_s: float = 15.0) -> ImageRecord:
        """Polls the store until ``done(record)`` holds; the edit travels browser -> server."""
        deadline = time.monotonic() + timeout_s
        record = self.image(image_id)
        while not done(record):
            if time.monotonic() > deadline:
                raise AssertionError(f"image {image_id} did not change as expected in "
                                     f"{timeout_s:.0f} s (version {record.version})")
            time.sleep(0.1)
            record = self.image(image_id)
        return record

    def close(self) -> None:
        self.ws.close()


def garments(record: ImageRecord) -> list[ShapeRecord]:
    return [s for s in record.shapes if s.task == "state" and not s.rejected]


def mask_of(shape: ShapeRecord, width: int, height: int) -> np.ndarray:
    mask = np.zeros((height, width), np.uint8)
    rings = [np.round(np.asarray(r, float).reshape(-1, 2)).astype(np.int32) for r in shape.polygon]
    cv2.fillPoly(mask, rings, 1)
    return mask.astype(bool)


def inner_point(mask: np.ndarray, exclude: np.ndarray | None = None) -> tuple[float, float, float]:
    """The pixel deepest inside ``mask`` (and outside ``exclude``): (x, y, depth in px)."""
    region = mask & ~exclude if exclude is not None else mask.copy()
    region[[0, -1], :] = region[:, [0, -1]] = False  # the image's edge counts as a border
    depth = cv2.distanceTransform(region.astype(np.uint8), cv2.DIST_L2, 5)
    y, x = np.unravel_index(int(np.argmax(depth)), depth.shape)
    return float(x), float(y), float(depth[y, x])


def largest_ring(shape: ShapeRecord) -> np.ndarray:
    rings = [np.asarray(r, float).reshape(-1, 2) for r in shape.polygon]
    return max(rings, key=lambda r: abs(cv2.contourArea(r.astype(np.float32))))
