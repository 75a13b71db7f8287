"""A workspace's retrain settings (``retrain.json`` in its folder) and the schedule's rule:
when enough newly reviewed images came in, and not too soon after the last run.

    settings = load_settings(ws)         # RetrainSettings (defaults where the file is silent)
    schedule_state(ws, settings)         # ScheduleState: due or not, and why
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from datetime import datetime, timedelta

from common.clock import utcnow
from common.errors import TeelabError
from common.files import write_json_atomic
from labeller import training_runs as runs
from labeller.promotion import DEFAULT_THRESHOLD
from labeller.versions import active_model_version
from labeller.workspace import Workspace

SETTINGS_FILE = "retrain.json"


@dataclass
class RetrainSettings:
    """Per-workspace retrain settings (``retrain.json``); every key is optional there."""

    schedule: bool = True            # retrain on its own when enough new reviews came in
    every_reviews: int = 50          # N: newly reviewed images since the last finished run
    min_interval_min: float = 30.0   # M: at most one scheduled run per this many minutes
    threshold: float = DEFAULT_THRESHOLD  # the largest mask mAP50-95 drop that still promotes
    epochs: int = 30
    batch: int = 16
    imgsz: int | None = None         # None: the active model's
    # A fine-tune on a few dozen reviewed piles (teelab bench loop, README): AdamW at 1e-3
    # forgot more than it learned, and BatchNorm following eight images a step cost points
    # with no weight change at all; SGD at 1e-3 with frozen BatchNorm raised both tasks.
    optimizer: str = "sgd"
    lr: float = 1e-3
    freeze_bn: bool = True           # BatchNorm keeps the active model's statistics
    workers: int = 2
    nproc: int = 1                   # > 1: under torchrun
    device: str | None = None        # None: CUDA when present, else CPU
    threads: int | None = None       # OMP_NUM_THREADS of the run (None: torch's default)
    nice: int = 10                   # the run yields the CPU to the UI
    preannotate: bool = True         # pre-annotate the queue after a promotion
    extra_args: list[str] = field(default_factory=list)  # more ``teelab train`` arguments


def load_settings(ws: Workspace) -> RetrainSettings:
    path = ws.path / SETTINGS_FILE
    if not path.is_file():
        return RetrainSettings()
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        raise TeelabError(f"{path}: malformed JSON") from None
    if not isinstance(stored, dict):
        raise TeelabError(f"{path}: expected a JSON object of settings")
    known = {f.name for f in fields(RetrainSettings)}
    unknown = sorted(set(stored) - known)
    if unknown:
        raise TeelabError(f"{path}: unknown setting {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(known))})")
    settings = RetrainSettings(**stored)
    problem = settings_problem(settings)
    if problem:
        raise TeelabError(f"{path}: {problem}")
    return settings


def settings_problem(settings: RetrainSettings) -> str | None:
    """What is wrong with ``settings`` (read from a file anyone may edit), or None."""
    numbers = {"every_reviews": settings.every_reviews, "lr": settings.lr,
               "min_interval_min": settings.min_interval_min, "threshold": settings.threshold}
    for name, value in numbers.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"{name} must be a number, got {value!r}"
    if settings.every_reviews < 1 or settings.min_interval_min < 0:
        return "every_reviews must be at least 1 and min_interval_min at least 0"
    if not settings.lr > 0:
        return f"lr must be positive, got {settings.lr!r}"
    if settings.optimizer not in ("adamw", "sgd"):
        return f"optimizer is adamw or sgd, got {settings.optimizer!r}"
    if not isinstance(settings.freeze_bn, bool):
        return f"freeze_bn is true or false, got {settings.freeze_bn!r}"
    if not 0 <= settings.threshold < 1:
        return f"threshold is a fraction in 0..1, got {settings.threshold}"
    return None


def save_settings(ws: Workspace, settings: RetrainSettings) -> None:
    problem = settings_problem(settings)
    if problem:
        raise TeelabError(problem)
    write_json_atomic(ws.path / SETTINGS_FILE, asdict(settings))


@dataclass(frozen=True)
class ScheduleState:
    due: bool
    reason: str
    new_reviews: int
    every_reviews: int
    next_allowed: datetime | None   # naive UTC; None when nothing holds it back in time

    def to_json(self) -> dict:
        return {"due": self.due, "reason": self.reason, "new_reviews": self.new_reviews,
                "every_reviews": self.every_reviews,
                "next_allowed": self.next_allowed.isoformat(timespec="seconds")
                if self.next_allowed else None}


def schedule_state(ws: Workspace, settings: RetrainSettings | None = None,
                   now: datetime | None = None) -> ScheduleState:
    """Whether the schedule wants a run ``now`` (naive UTC, default the clock)."""
    settings = settings or load_settings(ws)
    now = now or utcnow()
    last_finished = runs.latest_run(ws, status="finished")
    since = (last_finished.progress.get("reviewed_images", 0) if last_finished else 0)
    new_reviews = max(0, runs.reviewed_images(ws) - since)
    last = runs.latest_run(ws)
    next_allowed = (last.created_at + timedelta(minutes=settings.min_interval_min)
                    if last else None)

    def state(due: bool, reason: str) -> ScheduleState:
        return ScheduleState(due, reason, new_reviews, settings.every_reviews, next_allowed)
    if not settings.schedule:
        return state(False, "the schedule is off")
    if active_model_version(ws) is None:
        return state(False, "no active model version to fine-tune")
    if last is not None and last.is_open:
        return state(False, f"run {last.id} is {last.status}")
    if new_reviews < settings.every_reviews:
        return state(False, f"{new_reviews} of {settings.every_reviews} newly reviewed images")
    if next_allowed is not None and now < next_allowed:
        return state(False, f"the last run started less than {settings.min_interval_min:g} "
                            "minutes ago")
    return state(True, f"{new_reviews} newly reviewed images")
