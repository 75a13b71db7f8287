"""What the model and export panels' buttons do: start a retrain run, write an export.

Plain functions of the workspace, the annotator and the panel that shows the outcome; the
session runs them like any other action (one at a time per tab, refusals as notices).
Pre-annotation runs in a thread the :class:`app.ui.server.Hub` owns, because only one
may run per server.
"""

from __future__ import annotations

import viser

from app import retrain
from app.ui.export_panel import ExportPanel, result_markdown
from app.ui.model_panel import ModelPanel, model_unusable
from app.ui.text import as_text
from common.errors import TeelabError
from labeller import exporter, versions
from labeller.workspace import Workspace

EXPORTS = "exports"


def retrain_now(ws: Workspace, user: str, panel: ModelPanel) -> None:
    """Starts a retrain run in its own process; the UI only watches its row."""
    reason = model_unusable(ws, versions.active_model_version(ws))
    if reason:
        panel.set_status(f"Retrain cannot start: {reason}.", 0.0)
        return
    try:
        run = retrain.request_retrain(ws, user, reason=f"button ({user})")
    except retrain.RetrainBusy as busy:
        panel.set_status(f"A retrain run is already going (run {busy.run.id}, "
                         f"{busy.run.status}).")
        return
    except TeelabError as exc:
        panel.set_status(f"Retrain cannot start: {exc}", 0.0)
        return
    panel.set_status(f"Retrain run {run.id} started.", 0.0)


def export_store(ws: Workspace, client: viser.ClientHandle, panel: ExportPanel, name: str,
                 fmt: str, reviewed_only: bool) -> None:
    """Writes ``WORKSPACE/exports/<name>``; the browser names the export, not a path."""
    where = ws.path / EXPORTS / name
    panel.show_result(f"Exporting to {as_text(where)} …")
    client.flush()
    report = exporter.export_store(ws, where, fmt, reviewed_only=reviewed_only)
    panel.show_result(result_markdown(str(where), report.to_json()))
