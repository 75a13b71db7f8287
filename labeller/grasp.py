"""Grasp proposals from a garment's state, layer and parts, by rules that are data.

A grasp profile (``static/schema/grasp-tshirt.json``; a workspace may hold its own
``grasp-profile.json``) names robot actions. Each action says which garments qualify (by
layer and state) and where to take hold: a part's centre (``centre``), its innermost
point (``peak``), the ends of its instances (``ends``: one per sleeve) or its two far
corners (``far-corners``). Where that part is missing or scored under
``min_part_score`` (the profile's, or the rule's own), the rule's ``fallback`` reads the garment's mask instead
(``axis-top``, ``peak``, ``extremes``, ``far-corners``; ``halves-top`` first tries the
top and bottom halves, the model's surest parts, and then ``axis-top``) and the
proposal's ``rule`` says so.

:func:`propose` is pure: the instances of one image in, proposals out. A point always
lies on the garment's *visible* region (pixels another garment claims are taken away
first), at least ``margin`` times the garment's size from its edge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from labeller import grasp_geometry as geo

# The profile's own module (no NumPy or OpenCV: every Workspace.open reads the profile);
# its names stay importable from here.
from labeller.grasp_profile import (  # noqa: F401
    FALLBACKS,
    PROFILE_FILE,
    TAKES,
    WORKSPACE_PROFILE,
    Action,
    GraspProfile,
    Rule,
    grasp_categories,
    load_profile,
    parse_profile,
)
from model.instance_match import match_instances

MIN_PIXELS = 9  # a visible region smaller than this gives no grasp
PART_FLOOR = 0.05  # parts under this score are not even named as seen-but-unsure


@dataclass
class Part:
    name: str
    score: float
    mask: np.ndarray  # (H, W) bool, whole image


@dataclass
class Garment:
    """One garment of one image: ``mask`` (H, W) bool as seen; scores in 0..1."""

    id: int
    state: str
    layer: str
    mask: np.ndarray
    score: float = 1.0
    layer_score: float = 1.0
    parts: list[Part] = field(default_factory=list)


@dataclass
class MaskInstance:
    """An instance as :func:`garments_from_predictions` reads it, where it comes from a
    file or the store rather than the Predictor: class, score, box (x1, y1, x2, y2), mask."""

    class_name: str
    score: float
    box: tuple[float, float, float, float]
    mask: np.ndarray


@dataclass
class Proposal:
    action: str
    points: list[tuple[float, float]]
    garment_id: int
    score: float
    rule: str
    fallback: bool = False

    def to_json(self) -> dict:
        return {"points": [[round(x, 2), round(y, 2)] for x, y in self.points],
                "garment_id": int(self.garment_id), "score": round(float(self.score), 6), "rule": self.rule}


def as_garment(item: Garment | dict) -> Garment:
    """A :class:`Garment`, or a plain dict with the same keys (parts as dicts too)."""
    if isinstance(item, Garment):
        return item
    parts = [p if isinstance(p, Part) else Part(str(p["name"]), float(p.get("score", 1.0)),
                                                np.asarray(p["mask"], bool))
             for p in item.get("parts", [])]
    return Garment(int(item["id"]), str(item["state"]), str(item["layer"]), np.asarray(item["mask"], bool),
                   float(item.get("score", 1.0)), float(item.get("layer_score", 1.0)), parts)


def visible_regions(garments: list[Garment]) -> list[np.ndarray]:
    """Each garment's mask less the pixels a garment ranked above it also claims: top
    layer first, then the higher score. The model's masks may overlap; a pixel two
    garments claim belongs to the one most likely to lie on top."""
    order = sorted(range(len(garments)), key=lambda i: (garments[i].layer != "top", -garments[i].score))
    taken = np.zeros_like(garments[0].mask, dtype=bool) if garments else None
    regions: list[np.ndarray] = [np.zeros(0, bool)] * len(garments)
    for i in order:
        regions[i] = garments[i].mask & ~taken
        taken |= garments[i].mask
    return regions


class _Frame:
    """One garment's visible region, cropped to its box, with its size and margin."""

    def __init__(self, region: np.ndarray, margin_share: float):
        rows, cols = np.nonzero(region)
        self.y0, self.x0 = int(rows.min()), int(cols.min())
        self.crop = (slice(self.y0, int(rows.max()) + 1), slice(self.x0, int(cols.max()) + 1))
        self.region = region[self.crop]
        size = float(np.hypot(rows.max() - self.y0 + 1, cols.max() - self.x0 + 1))  # geo.diagonal
        self.margin = max(1.0, margin_share * size)
        self.distance = geo.inside_distance(self.region)
        self.centre = np.array([cols.mean() - self.x0 + 0.5, rows.mean() - self.y0 + 0.5])

    def cut(self, mask: np.ndarray) -> np.ndarray:
        return mask[self.crop] & self.region

    def place(self, points: list[np.ndarray | None]) -> list[tuple[float, float]] | None:
        """Points pulled in by the margin, in image pixels; None if one cannot be placed."""
        out = []
        for point in points:
            settled = None if point is None else geo.settle(point, self.region, self.margin, self.distance)
            if settled is None:
                return None
            out.append((float(settled[0] + self.x0), float(settled[1] + self.y0)))
        return out


def _take(take: str, frame: _Frame, regions: list[np.ndarray]) -> list[np.ndarray | None] | None:
    """Points of rule ``take`` on part ``regions`` (best first); None if they do not give them."""
    if take == "centre":
        return [geo.centroid(regions[0])]
    if take == "peak":
        return [geo.peak(regions[0])]
    if take == "ends":
        if len(regions) < 2:
            return None
        return sorted((geo.farthest(geo.pixels(r), frame.centre) for r in regions[:2]), key=lambda p: tuple(p))
    return geo.far_corners(regions[0], frame.centre)


def _best_part(garment: Garment, name: str, frame: _Frame, min_score: float) -> tuple[Part, np.ndarray] | None:
    """The best-scored ``name`` part that is seen (cut to the visible region) and sure enough."""
    for part in sorted((p for p in garment.parts if p.name == name), key=lambda p: -p.score):
        mask = frame.cut(part.mask)
        if part.score >= min_score and np.count_nonzero(mask) >= MIN_PIXELS:
            return part, mask
    return None


def _fallback(rule: Rule, frame: _Frame, found: list[np.ndarray], garment: Garment,
              profile: GraspProfile) -> tuple[list[np.ndarray | None] | None, list[Part], str]:
    """(points, parts used, what they came from) of a rule's fallback."""
    region, fallback = frame.region, rule.fallback
    if fallback == "halves-top":
        halves = [_best_part(garment, n, frame, profile.part_floor(rule)) for n in ("top-half", "bottom-half")]
        if all(halves):
            (top, top_mask), (bottom, bottom_mask) = halves
            return [geo.beyond(top_mask, bottom_mask)], [top, bottom], "halves-top of top-half and bottom-half"
        fallback = "axis-top"
    if fallback == "axis-top":
        return [geo.axis_top(region, rule.step)], [], "axis-top of garment mask"
    if fallback == "peak":
        return [geo.peak(region)], [], "peak of garment mask"
    if fallback == "extremes" and found:  # one sleeve seen: the other end lies across from it
        end = geo.farthest(geo.pixels(found[0]), frame.centre)
        return [end, geo.opposite(region, frame.centre, end)], [], "extremes of garment mask"
    if fallback == "extremes":
        return geo.extremes(region), [], "extremes of garment mask"
    return geo.far_corners(region, frame.centre), [], "far-corners of garment mask"


def _propose_one(garment: Garment, region: np.ndarray, rule: Rule, action: Action, profile: GraspProfile,
                 fallback: bool) -> Proposal | None:
    frame = _Frame(region, profile.margin)
    wanted = sorted((p for p in garment.parts if p.name == rule.part), key=lambda p: -p.score)
    cut = [(p, frame.cut(p.mask)) for p in wanted]
    seen = [(p, m) for p, m in cut if np.count_nonzero(m) >= MIN_PIXELS]
    floor = profile.part_floor(rule)
    usable = [(p, m) for p, m in seen if p.score >= floor]
    base = garment.score * garment.layer_score
    prefix = f"{action.name}: {garment.state}"
    points = _take(rule.take, frame, [m for _, m in usable]) if usable else None
    placed = frame.place(points) if points else None
    if placed is not None:
        used = usable[:TAKES[rule.take]] if rule.take == "ends" else usable[:1]
        score = base * float(np.prod([p.score for p, _ in used]))
        return Proposal(action.name, placed, garment.id, score, f"{prefix}, {rule.take} of {rule.part}")
    if not fallback:
        return None
    if usable:
        why = f"{len(usable)} {rule.part} seen, {rule.take} needs {TAKES[rule.take]}"
    elif seen:
        why = f"{rule.part} score {seen[0][0].score:.2f} < {floor:g}"
    else:
        why = f"no visible {rule.part}"
    found = [m for _, m in usable] if rule.fallback == "extremes" else []
    points, used, source = _fallback(rule, frame, found, garment, profile)
    placed = frame.place(points or [None])
    if placed is None:
        return None
    used = used + [p for p, _ in usable[:1]] if found else used
    score = base * float(np.prod([p.score for p in used]))
    return Proposal(action.name, placed, garment.id, score, f"{prefix}, fallback {source} ({why})", fallback=True)


def propose(garments: list[Garment | dict], profile: GraspProfile, action: str,
            fallback: bool = True) -> list[Proposal]:
    """Grasp proposals of ``action`` for the garments of one image, best score first.

    ``fallback=False`` gives only proposals built from parts (for measuring what the
    fallback adds)."""
    act = profile.action(action)
    items = [as_garment(g) for g in garments]
    regions = visible_regions(items)
    proposals = []
    for garment, region in zip(items, regions, strict=True):
        rule = act.rule_for(garment.state)
        if rule is None or garment.layer not in act.layers or garment.layer_score < profile.min_layer_score \
                or np.count_nonzero(region) < MIN_PIXELS:
            continue
        proposal = _propose_one(garment, region, rule, act, profile, fallback)
        if proposal is not None:
            proposals.append(proposal)
    return sorted(proposals, key=lambda p: -p.score)


def garments_from_predictions(per_task: dict, min_score: float = 0.25, min_part: float = PART_FLOOR,
                              duplicate: float = 0.5) -> list[Garment]:
    """The model's ``{task: [Instance]}`` of one image as garments: each state instance
    (tables left out) with the layer instance of the same shape, both scored at least
    ``min_score``, and the parts scored at least ``min_part`` lying mostly inside it (the
    rules judge a part's score themselves). A garment whose mask lies mostly inside a
    better-scored one is the same cloth under another class and is dropped."""
    def sure(task: str) -> list:
        floor = min_part if task == "parts" else min_score
        return sorted((i for i in per_task.get(task, []) if i.score >= floor), key=lambda i: -i.score)

    states = [i for i in sure("state") if i.class_name != "table"]
    kept: list = []
    for inst in states:
        area = max(1, int(np.count_nonzero(inst.mask)))
        if all(np.count_nonzero(inst.mask & k.mask) <= duplicate * area for k in kept):
            kept.append(inst)
    layers = sure("layer")
    layer_of = {j: layers[i] for i, j in enumerate(match_instances(layers, kept)) if j is not None}
    garments = [Garment(k + 1, inst.class_name, layer_of[k].class_name if k in layer_of else "unknown",
                        np.asarray(inst.mask, bool), float(inst.score),
                        float(layer_of[k].score) if k in layer_of else 0.0)
                for k, inst in enumerate(kept)]
    for part in sure("parts"):
        mask = np.asarray(part.mask, bool)
        overlaps = [int(np.count_nonzero(mask & g.mask)) for g in garments]
        if overlaps and max(overlaps) >= duplicate * max(1, int(np.count_nonzero(mask))):
            garments[int(np.argmax(overlaps))].parts.append(Part(part.class_name, float(part.score), mask))
    return garments
