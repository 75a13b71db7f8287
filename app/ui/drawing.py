"""Draw mode (click points, Enter closes, Escape cancels) and the polygon arithmetic of
vertex editing. Points are full-resolution pixels."""

from __future__ import annotations

import numpy as np

from app.ui.imaging import Display, pick, render_id_map
from app.ui.views import ImageView
from common.errors import TeelabError
from labeller.grabcut import box_to_mask, mask_polygon


def nearest_on_edges(ring: np.ndarray, x: float, y: float) -> tuple[int, np.ndarray, float]:
    """The edge of a closed (P, 2) ring nearest to (x, y): (edge index i, meaning the
    edge from vertex i to i + 1; the nearest point on it; its distance)."""
    a = np.asarray(ring, dtype=np.float64)
    ab = np.roll(a, -1, axis=0) - a
    point = np.array([x, y])
    t = np.clip(((point - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-9), 0.0, 1.0)
    nearest = a + ab * t[:, None]
    distances = np.hypot(*(nearest - point).T)
    edge = int(np.argmin(distances))
    return edge, nearest[edge], float(distances[edge])


def flat_ring(points) -> list[float]:
    """A ring as the store takes it: ``[x1, y1, x2, y2, ...]`` rounded to 0.01 px."""
    return np.round(np.asarray(points, dtype=np.float64), 2).reshape(-1).tolist()


class DrawMode:
    """The polygon being drawn in one session: plain state, shown and stored by the session."""

    def __init__(self) -> None:
        self.active = False
        self.points: list[tuple[float, float]] = []

    def start(self) -> None:
        self.active, self.points = True, []

    def add(self, x: float, y: float, width: int, height: int) -> None:
        """Adds a point, kept inside the ``width`` x ``height`` image."""
        self.points.append((float(np.clip(x, 0, width)), float(np.clip(y, 0, height))))

    def drop_last(self) -> None:
        if self.points:
            self.points.pop()

    def cancel(self) -> None:
        self.active, self.points = False, []

    def box_to_mask(self, pixels: np.ndarray) -> None:
        """Two drawn points are opposite corners of a box: GrabCut's outline of the RGB
        ``pixels`` replaces them. The polygon stays a draft, so the annotator can fix it
        before Enter stores it."""
        if len(self.points) != 2:
            raise TeelabError("box to mask: click two opposite corners of a box, then press B")
        (x1, y1), (x2, y2) = self.points
        bgr = np.ascontiguousarray(pixels[..., ::-1])
        ring = mask_polygon(box_to_mask(bgr, (x1, y1, x2, y2)), epsilon=1.5)
        if len(ring) < 6:
            raise TeelabError("box to mask found nothing inside that box")
        self.points = [(ring[i], ring[i + 1]) for i in range(0, len(ring), 2)]

    def ring(self) -> list[float]:
        """The drawn polygon as the store takes it."""
        if len(self.points) < 3:
            raise TeelabError("a polygon needs at least 3 points")
        return flat_ring(self.points)


def garment_under(view: ImageView, garment_task: str, display: Display,
                  point: tuple[float, float]) -> int | None:
    """The id of the top-most garment of ``view`` under a full-resolution point, or None."""
    garments = sorted((g for g in view.shapes if g.task == garment_task), key=lambda g: g.order)
    hit = pick(render_id_map(garments, display), garments, display, *point)
    return hit.shape_id if hit is not None else None
