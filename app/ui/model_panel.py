"""The model panel: the active model version and its validation mAP per task, the effort
each version's proposals needed (mean actions per reviewed image, from the audit log), the
pre-annotate and retrain buttons with a progress bar and a status line, and the training
curves as a uPlot chart."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser
import viser.uplot as uplot

from app.ui.actions import Action
from app.ui.text import as_text
from labeller import versions
from labeller.effort import effort_by_version
from labeller.workspace import Workspace
from model.checkpoint import checkpoint_paths
from model.train.metrics_log import metrics_path, read_metrics

CURVE_COLORS = ("#e69f00", "#56b4e9", "#009e73", "#d55e00", "#cc79a7", "#0072b2")


@dataclass
class ModelSummary:
    """What the panel shows of the active model."""

    name: str | None
    status: str = ""
    map50: dict[str, float] = field(default_factory=dict)  # task -> mask mAP50 on val
    curves: dict[str, list[float]] = field(default_factory=dict)  # series -> values per epoch
    can_preannotate: bool = False
    note: str = ""
    # (version, status, mean actions per reviewed image, reviews), versions with reviews
    effort: list[tuple[str, str, float, int]] = field(default_factory=list)


def read_curves(metrics_file: Path, limit: int = 6) -> dict[str, list[float]]:
    """Numeric series of a run's ``metrics.jsonl`` (one JSON object per epoch)."""
    series: dict[str, list[float]] = {}
    for row in read_metrics(metrics_file):
        for key, value in _flatten(row).items():
            if key != "epoch" and isinstance(value, (int, float)) and not isinstance(value, bool):
                series.setdefault(key, []).append(float(value))
    longest = max((len(v) for v in series.values()), default=0)
    kept = [k for k, v in series.items() if len(v) == longest]
    return {k: series[k] for k in kept[:limit]}


def _flatten(row: Mapping, prefix: str = "") -> dict:
    flat = {}
    for key, value in row.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f"{name}/"))
        else:
            flat[name] = value
    return flat


def model_summary(ws: Workspace) -> ModelSummary:
    """The active model, its validation mAP50 per task and its run's curves."""
    active = versions.active_model_version(ws)
    if active is None:
        return ModelSummary(None, note="No active model in this workspace yet.",
                            can_preannotate=False)
    checkpoint = active.checkpoint_path(ws)
    run_dir = ws.resolve(active.meta["run_dir"]) if active.meta.get("run_dir") else (
        checkpoint.parent if checkpoint is not None else None)
    curves = read_curves(metrics_path(run_dir)) if run_dir is not None else {}
    reason = model_unusable(ws, active)
    return ModelSummary(active.name, status=active.status,
                        map50=map50_per_task(active.metrics, ws.schema.names), curves=curves,
                        can_preannotate=reason is None,
                        note=f"Pre-annotation: not available ({reason})." if reason else "",
                        effort=version_effort(ws))


def version_effort(ws: Workspace) -> list[tuple[str, str, float, int]]:
    """Per version whose proposals were reviewed: name, status, mean actions per image,
    reviews; oldest version first."""
    efforts = effort_by_version(ws)
    return [(v.name, v.status, efforts[v.name].per_image, efforts[v.name].images)
            for v in versions.list_model_versions(ws) if v.name in efforts]


def model_unusable(ws: Workspace, active) -> str | None:
    """Why the active model cannot pre-annotate or be fine-tuned now, or None where it can."""
    if active is None:
        return "no active model"
    checkpoint = active.checkpoint_path(ws)
    if checkpoint is None or not checkpoint_paths(checkpoint)[0].is_file():
        return f"model {active.name} has no checkpoint file"
    return None


def map50_per_task(metrics: dict, tasks: list[str]) -> dict[str, float]:
    """Mask mAP50 per task, from ``teelab eval --json``'s shape or a flat ``{task: value}``."""
    found = {}
    for task in tasks:
        entry = (metrics.get("tasks") or {}).get(task, metrics.get(task))
        if isinstance(entry, dict):
            entry = (entry.get("segm") or entry).get("map50")
        if isinstance(entry, (int, float)) and not isinstance(entry, bool):
            found[task] = float(entry)
    return found


def summary_markdown(summary: ModelSummary) -> str:
    note = f"\n\n{as_text(summary.note)}" if summary.note else ""
    if summary.name is None:
        return "**Active model:** none yet." + note
    rows = "\n".join(f"| {as_text(task)} | {value:.3f} |" for task, value in summary.map50.items())
    table = f"\n\n| task | val mask mAP50 |\n|---|---|\n{rows}" if rows else ""
    effort = "\n".join(f"| {as_text(name)} | {as_text(status)} | {per_image:.2f} | {reviews} |"
                       for name, status, per_image, reviews in summary.effort)
    if effort:
        effort = ("\n\n| version | status | actions / reviewed image | reviews |\n"
                  f"|---|---|---|---|\n{effort}")
    return (f"**Active model:** {as_text(summary.name)} ({as_text(summary.status)})"
            f"{table}{effort}{note}")


class ModelPanel:
    def __init__(self, gui: viser.GuiApi, act: Callable[..., None]) -> None:
        self.gui = gui
        with gui.add_folder("Model", expand_by_default=False) as self.folder:
            self.summary = gui.add_markdown(summary_markdown(ModelSummary(None)))
            self.preannotate = gui.add_button("Pre-annotate queue")
            self.preannotate.on_click(lambda _e: act(Action.PREANNOTATE))
            self.retrain = gui.add_button("Retrain now")
            self.retrain.on_click(lambda _e: act(Action.RETRAIN))
            self.bar = gui.add_progress_bar(0.0)
            self.status = gui.add_markdown("Idle.")
            self.plot_folder = gui.add_folder(None)
        self._plot: viser.GuiUplotHandle | None = None

    def show(self, summary: ModelSummary) -> None:
        self.summary.content = summary_markdown(summary)
        self._show_curves(summary.curves)

    def set_status(self, text: str, progress: float | None = None) -> None:
        """``text`` is plain text (it often quotes a run's error), shown as it is."""
        self.status.content = as_text(text)
        if progress is not None:
            self.bar.value = float(np.clip(progress, 0.0, 100.0))

    def _show_curves(self, curves: Mapping[str, Sequence[float]]) -> None:
        if self._plot is not None:
            self._plot.remove()
            self._plot = None
        if not curves:
            return
        names = list(curves)
        epochs = np.arange(1, len(curves[names[0]]) + 1, dtype=np.float64)
        data = (epochs, *(np.asarray(curves[n], dtype=np.float64) for n in names))
        series = (uplot.Series(label="epoch"),
                  *(uplot.Series(label=n, stroke=CURVE_COLORS[i % len(CURVE_COLORS)], width=2)
                    for i, n in enumerate(names)))
        with self.plot_folder:
            self._plot = self.gui.add_uplot(data, series, title="Training curves", aspect=1.4,
                                            scales={"x": uplot.Scale(time=False, auto=True)})
