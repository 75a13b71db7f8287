"""The training loop's progress on the run's row, for the UI and ``teelab models runs``."""

from __future__ import annotations

import time
from pathlib import Path

from labeller import training_runs as runs
from labeller.workspace import Workspace
from model.train.metrics_log import read_metrics

PROGRESS_EVERY_S = 1.0


class ProgressWriter:
    """Writes the training loop's progress to the run row, at most once a second (and at
    every new epoch, with that epoch's losses and val mAP from ``metrics.jsonl``)."""

    def __init__(self, ws: Workspace, run_id: int, metrics_file: Path) -> None:
        self.ws, self.run_id, self.metrics_file = ws, run_id, metrics_file
        self.last_write, self.last_epoch = 0.0, 0

    def __call__(self, progress: dict) -> None:
        now = time.monotonic()
        new_epoch = progress.get("epoch", 0) != self.last_epoch
        if not new_epoch and now - self.last_write < PROGRESS_EVERY_S \
                and progress.get("step") != progress.get("steps"):
            return
        update = {"phase": "training", **progress,
                  "eta_s": round(float(progress.get("eta_s", 0.0)), 1)}
        if "loss" in progress:
            update["loss"] = round(float(progress["loss"]), 5)
        if new_epoch:
            update.update(self.epoch_summary())
        if runs.update_run(self.ws, self.run_id, update, best_effort=True):
            self.last_write, self.last_epoch = now, progress.get("epoch", 0)

    def epoch_summary(self) -> dict:
        """The last finished epoch's losses and val mAP per task (from ``metrics.jsonl``)."""
        rows = read_metrics(self.metrics_file)
        if not rows:
            return {}
        row = rows[-1]
        return {"epochs_done": row.get("epoch"), "losses": row.get("loss", {}),
                "val": row.get("val", {}), "epoch_time_s": row.get("time_s")}
