"""What the UI shows of one image, read from the store: plain data, no viser, no database.

Every panel draws from these objects; :mod:`app.ui.store_views` is the one module that
builds them from the labeller's functions. Polygons are in full-resolution pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.status import Review

ALL_TASKS = "all"


@dataclass(frozen=True)
class LabelView:
    """One task's label on a shape."""

    task: str
    class_name: str
    score: float | None
    source: str  # "model" or "person"
    status: str  # proposed, accepted, edited or rejected
    model_version: str | None = None

    @property
    def is_proposal(self) -> bool:
        return self.status == Review.PROPOSED


@dataclass
class ShapeView:
    """A garment or a part: its rings (each (P, 2) float, x/y pixels) and its labels.
    ``task`` is the task that owns the shape (``state`` for garments, ``parts`` for parts)."""

    shape_id: int
    task: str
    rings: list[np.ndarray]
    labels: dict[str, LabelView]
    parent_id: int | None = None
    order: int = 0  # stacking order in a pile: higher lies on top

    @property
    def polygon(self) -> np.ndarray:
        """The ring a person edits: the largest one."""
        return max(self.rings, key=lambda ring: abs(ring_area(ring)))

    def label(self, task: str) -> LabelView | None:
        return self.labels.get(task)


@dataclass(frozen=True)
class Notice:
    """A notification for the annotator: title, body (plain text) and colour."""

    title: str
    body: str
    color: str = "blue"


@dataclass(frozen=True)
class GraspView:
    """A grasp proposal (a keypoints shape): where a robot action takes hold of a garment.
    ``points`` (K, 2) float, x/y pixels; ``rule`` is what made it."""

    shape_id: int
    action: str
    points: np.ndarray
    garment_id: int | None
    score: float | None
    status: str  # the action label's: proposed, accepted, edited or rejected
    moved: bool  # a person moved a point
    rule: str = ""

    @property
    def is_proposal(self) -> bool:
        return self.status == Review.PROPOSED


@dataclass(frozen=True)
class FindingView:
    """A consistency finding: what is wrong, and which shapes it is about."""

    kind: str
    shape_ids: tuple[int, ...]
    message: str


@dataclass
class ImageView:
    """One image as the annotator sees it. ``pixels`` is RGB uint8 at the size the browser
    gets (at most ``imaging.MAX_SIDE`` per side); ``width`` and ``height`` are the full
    size, which polygons use."""

    image_id: int
    version: int
    file_name: str
    width: int
    height: int
    split: str
    status: str
    pixels: np.ndarray
    shapes: list[ShapeView] = field(default_factory=list)
    findings: list[FindingView] = field(default_factory=list)
    grasps: list[GraspView] = field(default_factory=list)

    def grasp(self, shape_id: int | None) -> GraspView | None:
        return next((g for g in self.grasps if g.shape_id == shape_id), None)

    def shape(self, shape_id: int | None) -> ShapeView | None:
        return next((s for s in self.shapes if s.shape_id == shape_id), None)

    def shapes_for(self, task: str) -> list[ShapeView]:
        """Shapes drawn in a task's view, bottom first; the ``all`` view has every shape."""
        if task == ALL_TASKS:
            chosen = list(self.shapes)
        else:
            chosen = [s for s in self.shapes if task in s.labels]
        # Parts lie on their garments, so they sort above every garment.
        return sorted(chosen, key=lambda s: (s.parent_id is not None, s.order, s.shape_id))


def ring_area(ring: np.ndarray) -> float:
    """Signed shoelace area of a (P, 2) ring."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
