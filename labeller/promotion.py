"""Gated promotion: a retrained candidate replaces the active model only where it helps.

The candidate and the active model are scored on the same frozen validation split. The
candidate is promoted when its mask mAP50-95 rises on average over the tasks and no task
falls by more than it may: ``threshold`` (a fraction: 0.005 is half a point), or, where the
split is small, the noise of a split that size. Tasks without masks (detect, pose) are
compared by box mAP50-95. A task the active model lacks counts as rising from 0.

The noise: between two near-identical models, mAP50-95 on a split of n instances differs by
about ``NOISE / sqrt(n)`` (ten points on 5 garments; 2.6 points on 57, from a fine-tune at
lr 1e-8). A workspace's split is a fifth of its reviewed images, 8 to 11 piles after 24 to
32 reviews: there the half-point rule kept out every candidate whose state score wobbled by
a point, also those 1 to 8 points better on 16 held-out piles (``teelab bench loop``,
README). A fall within the noise does not block; the average must still rise.

A task is judged only where the validation split holds at least ``MIN_INSTANCES`` of its
instances (three or four piles). A young workspace's split is a fifth of a few reviewed
images, sometimes one: on its five garments mAP50-95 swings by ten points between
near-identical models. Read as a fall, that kept out a candidate that scored better on forty
held-out piles; read as a rise, it promoted candidates 37 points worse there (``teelab bench
loop``, README). So on too few instances neither a fall nor a rise counts: the task is named
in the reason as too few to judge, and where no task can be judged the candidate waits for
more reviews. A task the active model lacks is judged on any number (it can only gain).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

DEFAULT_THRESHOLD = 0.005
MIN_INSTANCES = 15
NOISE = 0.2  # mAP50-95 difference x sqrt(instances) between near-identical models


@dataclass(frozen=True)
class TaskComparison:
    task: str
    metric: str          # "segm" or "bbox"
    candidate: float
    active: float

    @property
    def delta(self) -> float:
        return self.candidate - self.active

    def to_json(self) -> dict:
        return {"metric": self.metric, "candidate": round(self.candidate, 6),
                "active": round(self.active, 6), "delta": round(self.delta, 6)}


@dataclass(frozen=True)
class GateDecision:
    promote: bool
    reason: str
    threshold: float
    tasks: list[TaskComparison] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"promote": self.promote, "reason": self.reason, "threshold": self.threshold,
                "tasks": {c.task: c.to_json() for c in self.tasks}}


def task_score(metrics: dict, task: str) -> tuple[str, float] | None:
    """(metric, mAP50-95) of ``task`` in ``teelab eval --json``'s shape, or None."""
    entry = (metrics.get("tasks") or {}).get(task)
    if not isinstance(entry, dict):
        return None
    for metric in ("segm", "bbox"):
        if isinstance(entry.get(metric), dict) and "map" in entry[metric]:
            return metric, float(entry[metric]["map"])
    return None


def _points(value: float) -> str:
    return f"{value * 100:.2f}"


def decide(candidate: dict, active: dict, tasks: Sequence[str],
           threshold: float = DEFAULT_THRESHOLD) -> GateDecision:
    """Whether ``candidate``'s metrics may replace ``active``'s (both eval-shaped)."""
    comparisons = []
    for task in tasks:
        mine = task_score(candidate, task)
        if mine is None:
            continue
        theirs = task_score(active, task)
        comparisons.append(TaskComparison(task, mine[0], mine[1],
                                          theirs[1] if theirs and theirs[0] == mine[0] else 0.0))
    if not comparisons:
        return GateDecision(False, "kept as candidate: no task could be scored on the "
                            "validation split (review more images)", threshold)
    images = [((candidate.get("tasks") or {}).get(c.task) or {}).get("images") for c in comparisons]
    if all(n == 0 for n in images if n is not None) and any(n is not None for n in images):
        return GateDecision(False, "kept as candidate: the validation split has no labelled "
                            "images yet", threshold, comparisons)
    counts = {c.task: _instances(candidate, c.task) for c in comparisons}
    unjudged = [c for c in comparisons if _too_few(counts[c.task]) and task_score(active, c.task)]
    judged = [c for c in comparisons if c not in unjudged]
    notes = "".join(f"; {c.task} is on {counts[c.task]} validation instances, too few to judge "
                    f"(fewer than {MIN_INSTANCES})" for c in unjudged)
    if not judged:
        return GateDecision(False, f"kept as candidate: the validation split is too small to "
                            f"judge (review more images){notes}", threshold, comparisons)
    allowed = {c.task: allowed_fall(threshold, counts[c.task]) for c in judged}
    drops = [c for c in judged if c.delta < -allowed[c.task]]
    if drops:
        worst = min(drops, key=lambda c: c.delta)
        kind = "mask" if worst.metric == "segm" else "box"
        return GateDecision(False, (
            f"kept as candidate: {worst.task} {kind} mAP50-95 fell {_points(-worst.delta)} "
            f"points ({_points(worst.active)} -> {_points(worst.candidate)}), more than the "
            f"allowed {_points(allowed[worst.task])}"), threshold, comparisons)
    mean = sum(c.delta for c in judged) / len(judged)
    if mean <= 0:
        return GateDecision(False, f"kept as candidate: no gain on average over the tasks on "
                            f"the validation split ({'+' if mean >= 0 else ''}{_points(mean)} "
                            f"points){notes}", threshold, comparisons)
    summary = ", ".join(f"{c.task} {'+' if c.delta >= 0 else ''}{_points(c.delta)}"
                        for c in judged)
    return GateDecision(True, f"promoted: mAP50-95 points {summary}{notes}", threshold,
                        comparisons)


def allowed_fall(threshold: float, instances: int | None) -> float:
    """The largest fall of a task's mAP50-95 that still promotes: ``threshold``, or the
    noise of a split of ``instances`` where that is larger."""
    if not instances:
        return threshold
    return max(threshold, NOISE / math.sqrt(instances))


def _too_few(count: int | None) -> bool:
    return count is not None and count < MIN_INSTANCES


def _instances(metrics: dict, task: str) -> int | None:
    """How many of ``task``'s instances the validation split held (None where unknown)."""
    count = ((metrics.get("tasks") or {}).get(task) or {}).get("instances")
    return int(count) if isinstance(count, int) else None
