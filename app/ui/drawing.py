"""Draw mode (click points, Enter closes, Escape cancels) and the polygon arithmetic of
vertex editing. Points are full-resolution pixels."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from app.ui.imaging import pick, render_id_map
from common.errors import TeelabError
from labeller import edits
from labeller.grabcut import box_to_mask, mask_polygon

if TYPE_CHECKING:
    from app.ui.session import AnnotatorSession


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
    """The polygon being drawn in one session, and what Enter stores."""

    def __init__(self, session: AnnotatorSession) -> None:
        self.session = session
        self.active = False
        self.points: list[tuple[float, float]] = []

    def start(self) -> None:
        s = self.session
        self.active, self.points = True, []
        part = s.layout.owner(s.task) == s.layout.parts_task
        s.instances.set_draft_kind("part" if part else "garment")
        self.show()

    def add(self, x: float, y: float) -> None:
        view = self.session.view
        self.points.append((float(np.clip(x, 0, view.width)), float(np.clip(y, 0, view.height))))
        self.show()

    def drop_last(self) -> None:
        if self.points:
            self.points.pop()
            self.show()

    def cancel(self) -> None:
        self.active, self.points = False, []
        self.show()

    def show(self) -> None:
        s = self.session
        s.canvas.set_draft(self.points)
        garments = [g for g in s.view.shapes if g.task == s.layout.garment_task] if s.view else []
        s.instances.show_draft(self.active, len(self.points), garments)

    def box_to_mask(self) -> None:
        """Two drawn points are opposite corners of a box: GrabCut's outline replaces them.

        The polygon stays a draft, so the annotator can fix it before Enter stores it.
        """
        if len(self.points) != 2:
            raise TeelabError("box to mask: click two opposite corners of a box, then press B")
        (x1, y1), (x2, y2) = self.points
        bgr = np.ascontiguousarray(self.session.view.pixels[..., ::-1])
        ring = mask_polygon(box_to_mask(bgr, (x1, y1, x2, y2)), epsilon=1.5)
        if len(ring) < 6:
            raise TeelabError("box to mask found nothing inside that box")
        self.points = [(ring[i], ring[i + 1]) for i in range(0, len(ring), 2)]
        self.show()

    def task(self) -> str:
        """The task whose classes number keys set while drawing."""
        s = self.session
        part = s.instances.draft_labels().kind == "part"
        owner = s.layout.parts_task if part else s.layout.garment_task
        return s.task if s.layout.owner(s.task) == owner else owner

    def finish(self) -> int | None:
        """Stores the polygon with the labels the panel asks for; returns the new id."""
        if len(self.points) < 3:
            raise TeelabError("a polygon needs at least 3 points")
        s = self.session
        view = s.view
        labels = s.instances.draft_labels()
        ring = [flat_ring(self.points)]
        if labels.kind == "part":
            garment = labels.garment_id or self._garment_under(np.mean(self.points, axis=0))
            if garment is None:
                raise TeelabError("a part needs its garment: pick one under 'in garment'")
            result = edits.add_part(s.ws, s.user, view.image_id, view.version, garment, ring,
                                    labels.classes[s.layout.parts_task])
        else:
            result = edits.add_shape(s.ws, s.user, view.image_id, view.version,
                                     s.layout.garment_task, ring, labels.classes)
        self.cancel()
        return result.shape_ids[0] if result.shape_ids else None

    def _garment_under(self, point: np.ndarray) -> int | None:
        s = self.session
        garments = sorted((g for g in s.view.shapes if g.task == s.layout.garment_task),
                          key=lambda g: g.order)
        id_map = render_id_map(garments, s.canvas.display)
        hit = pick(id_map, garments, s.canvas.display, float(point[0]), float(point[1]))
        return hit.shape_id if hit is not None else None
