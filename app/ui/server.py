"""Starts viser and wires the panels together, one set of handles per client.

Each browser tab that connects gets its own scene and GUI, built in
``on_client_connect`` after :mod:`app.ui.auth` has let it in; nothing is added at server
scope, so a tab without the token receives no image and no store data. The :class:`Hub`
holds what the tabs share (the workspace, decoded photos, who is connected) behind a
lock, because plain ``def`` callbacks run in viser's thread pool.
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import viser

from app import retrain
from app.ui import auth
from app.ui.actions import Action
from app.ui.model_panel import (
    ModelSummary,
    model_summary,
    model_unusable,
)
from app.ui.session import AnnotatorSession
from app.ui.store_views import PixelCache, TaskLayout
from app.ui.text import as_text
from app.ui.views import Notice
from common.errors import TeelabError
from common.status import RunStatus
from labeller import locks, queue, versions
from labeller.opening import open_workspace
from labeller.preannotate import preannotate as preannotate_queue
from labeller.workspace import Workspace

LOOPBACK = {"127.0.0.1", "localhost", "::1"}
LOCK_RENEW_S = 120.0
RUN_POLL_S = 2.0


def run_status_line(run: retrain.RunInfo) -> str:
    """One line on a retrain run for the model panel."""
    progress = run.progress
    if run.status == RunStatus.FAILED:
        return f"Run {run.id} failed: {run.error or 'no reason given'}"
    if run.status == RunStatus.FINISHED:
        verdict = progress.get("reason") or ("promoted" if progress.get("promoted") else "")
        return f"Run {run.id} finished: {run.result_version or ''} {verdict}".strip()
    phase = progress.get("phase", run.status)
    parts = [f"Run {run.id}: {phase}"]
    if progress.get("epochs"):
        parts.append(f"epoch {progress.get('epoch', 0)}/{progress['epochs']}")
    if progress.get("loss") is not None:
        parts.append(f"loss {progress['loss']:.3f}")
    if progress.get("eta_s") is not None:
        parts.append(f"ETA {progress['eta_s'] / 60:.0f} min")
    return ", ".join(parts)


MIN_TOKEN_CHARS = 16


def check_bind(host: str, token: str | None) -> None:
    """Refuses to expose the UI beyond this machine without an access token, or with one
    short enough to guess."""
    if host in LOOPBACK:
        return
    if not token:
        raise TeelabError(f"binding {host} needs an access token: set TEELAB_TOKEN or pass "
                          "--token-file")
    if len(token) < MIN_TOKEN_CHARS:
        raise TeelabError(f"binding {host} needs an access token of at least "
                          f"{MIN_TOKEN_CHARS} characters (this one has {len(token)})")


class Hub:
    """What every client shares. ``lock`` guards ``sessions``."""

    def __init__(self, ws: Workspace, token: str | None,
                 event_loop: asyncio.AbstractEventLoop | None = None, queue: str = "label") -> None:
        self.ws, self.token, self.queue = ws, token, queue
        self.event_loop = event_loop  # viser's, where sessions wait for a message window
        self.layout = TaskLayout.of(ws)
        self.pixels = PixelCache(ws)
        self.lock = threading.Lock()
        self.sessions: dict[int, AnnotatorSession] = {}
        self.background: threading.Thread | None = None

    # -- clients -------------------------------------------------------------------------
    def connect(self, client: viser.ClientHandle) -> None:
        if not self.token:  # nothing to hide from a tab on this machine
            client.gui.add_markdown(f"**teelab** · workspace {as_text(self.ws.path.name)}")
        auth.admit(client, self.token, self.start)

    def start(self, client: viser.ClientHandle, user: str) -> None:
        session = AnnotatorSession(self, client, user)
        with self.lock:
            self.sessions[client.client_id] = session
        session.build()

    def disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def renew_locks(self) -> None:
        """Keeps each open image held while its tab stays connected."""
        with self.lock:
            held = [(s.user, s.view.image_id) for s in self.sessions.values() if s.view]
        for user, image_id in held:
            try:
                locks.lock_image(self.ws, user, image_id)
            except TeelabError:
                pass  # lost it (expired and taken); the next edit says so

    # -- shared reads --------------------------------------------------------------------
    def progress(self) -> dict[str, tuple[int, int]]:
        counts = queue.progress(self.ws)
        return {split: (c["reviewed"], c["total"]) for split, c in counts["splits"].items()}

    def model_summary(self) -> ModelSummary:
        return model_summary(self.ws)

    # -- side panels ---------------------------------------------------------------------
    def preannotate(self, session: AnnotatorSession) -> None:
        """Runs the active model over every unreviewed image, in the background."""
        panel = session.model_panel
        active = versions.active_model_version(self.ws)
        reason = model_unusable(self.ws, active)
        if reason:
            panel.set_status(f"Pre-annotation is not available: {reason}.", 0.0)
            return
        with self.lock:
            if self.background is not None and self.background.is_alive():
                panel.set_status("A pre-annotation run is going already.")
                return
            self.background = threading.Thread(
                target=self._preannotate, args=(session, active.name), daemon=True)
            self.background.start()

    def _preannotate(self, session: AnnotatorSession, version: str) -> None:
        panel = session.model_panel
        panel.bar.animated = True

        def progress(done: int, total: int) -> None:
            panel.set_status(f"Pre-annotating the queue with {version}: {done} of {total} "
                             "images …", 100.0 * done / total if total else 100.0)
        try:
            report = preannotate_queue(self.ws, version, on_progress=progress)
        except TeelabError as exc:
            panel.set_status(f"Pre-annotation failed: {exc}", 0.0)
            return
        finally:
            panel.bar.animated = False
        counts = ", ".join(f"{n} {task}" for task, n in sorted(report.proposals.items()))
        panel.set_status(f"Pre-annotated {report.stored} images ({counts or 'no proposals'}); "
                         f"{report.unchanged} already had {version}'s proposals.", 100.0)
        session.act(Action.RELOAD_IMAGE)

    def show_run_progress(self) -> None:
        """Puts the newest run's progress on every model panel (called every few seconds)."""
        run = retrain.run_status(self.ws)
        if run is None or not run.is_open:
            return
        text = run_status_line(run)
        with self.lock:
            sessions = list(self.sessions.values())
        for session in sessions:
            session.model_panel.set_status(text, 100.0 * run.fraction)

    def run_changed(self, run: retrain.RunInfo) -> None:
        """A run appeared, finished or failed: tell every annotator, refresh the panels."""
        text = run_status_line(run)
        color = {RunStatus.FINISHED: "green", RunStatus.FAILED: "red"}.get(run.status, "blue")
        summary = model_summary(self.ws)
        with self.lock:
            sessions = list(self.sessions.values())
        for session in sessions:
            session.model_panel.set_status(text, 100.0 * run.fraction)
            session.model_panel.show(summary)
            if run.status in (RunStatus.FINISHED, RunStatus.FAILED):
                session.notify(Notice(f"Retrain run {run.id} {run.status}", text, color))


def serve(workspace: Path, db_url: str | None, host: str, port: int, token: str | None,
          stop: threading.Event | None = None, queue: str = "label") -> None:
    """Runs the UI until ``stop`` is set (or forever); annotators start in queue order
    ``queue``."""
    check_bind(host, token)
    ws = open_workspace(workspace, db_url, create=True)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    hub = Hub(ws, token, server.get_event_loop(), queue)
    server.gui.configure_theme(titlebar_content=None, control_layout="fixed",
                               control_width="large", show_share_button=False)
    # Image rows run along +y; with -y up, the camera at -z shows them top to bottom.
    server.scene.set_up_direction("-y")
    # Browsers without a GPU render in software, where shadow passes and the HDR
    # environment's set-up cost a lot. The photo and overlay are unlit; the vertex quads
    # use a toon material, which the default lights alone light.
    server.scene.configure_default_lights(enabled=True, cast_shadow=False)
    server.scene.configure_environment_map(None)
    server.on_client_connect(hub.connect)
    server.on_client_disconnect(hub.disconnect)

    stop = stop or threading.Event()

    def renew() -> None:
        while not stop.wait(LOCK_RENEW_S):
            hub.renew_locks()

    def watch_runs() -> None:
        while not stop.wait(RUN_POLL_S):
            try:
                hub.show_run_progress()
            except TeelabError as exc:
                print(f"teelab: retrain status: {exc}", flush=True)

    threading.Thread(target=renew, name="teelab-lock-renewal", daemon=True).start()
    threading.Thread(target=watch_runs, name="teelab-run-progress", daemon=True).start()
    scheduler = retrain.RetrainScheduler(ws, on_change=hub.run_changed).start()
    model = hub.model_summary()
    usable = "" if model.can_preannotate else f" ({model.note or 'not usable'})"
    print(f"teelab: serving {workspace} at http://{host}:{port}; queue order {queue}; "
          f"active model: {model.name or 'none'}{usable}", flush=True)
    try:
        stop.wait()
    finally:
        scheduler.stop()
        server.stop()
        ws.close()
