"""Learning-rate schedules: a linear warm-up, then cosine or step decay."""

from __future__ import annotations

import math


def learning_rate(step: int, total_steps: int, base_lr: float, warmup_steps: int,
                  schedule: str = "cosine", final_fraction: float = 0.01,
                  step_milestones: tuple[float, ...] = (0.6, 0.85), step_gamma: float = 0.1) -> float:
    """The learning rate at optimiser ``step`` (0-based) of ``total_steps``.

    ``step`` decay multiplies by ``step_gamma`` at each milestone, given as fractions of
    the run (the seed paper used a step schedule from 1e-3).
    """
    if warmup_steps and step < warmup_steps:
        return base_lr * (step + 1) / warmup_steps
    progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
    progress = min(max(progress, 0.0), 1.0)
    if schedule == "cosine":
        cosine = 0.5 * (1 + math.cos(math.pi * progress))
        return base_lr * (final_fraction + (1 - final_fraction) * cosine)
    if schedule == "step":
        drops = sum(progress >= milestone for milestone in step_milestones)
        return base_lr * step_gamma ** drops
    raise ValueError(f"unknown schedule {schedule!r}")
