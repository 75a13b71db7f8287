"""While a retrain run trains, clicking through the UI stays responsive (issue 8).

The run is real: the model panel's "Retrain now" button starts ``teelab train --workspace W
--from-active`` in its own process (niced, one torch thread), on a workspace with a weak
one-epoch model and 40 reviewed images. Once that process is in its training loop,
garments are clicked in turn and each click is timed until the panel names the garment.
The run must still be training after the last click, with its step count and CPU time
moved on meanwhile, so the clicks really competed with it.

Reported, never asserted as a timing (the convention of test_speed.py): the median is
printed with the server's own share and the machine's load.
"""

from __future__ import annotations

import os
import statistics
import time

import pytest

from app import retrain
from labeller.retrain import settings as retrain_settings
from labeller.workspace import Workspace
from tests.browser import ui
from tests.browser.conftest import RENDERERS, Server
from tests.browser.store_reads import StoreReader, clear_points
from tests.retrain_workspace import build_retrain_workspace

pytestmark = pytest.mark.slow
CLICKS = 10  # each way, per browser; 20 until 2026-12-23 (the suite had to fit 20 minutes)
USER = "clicker"
SETTINGS = retrain_settings.RetrainSettings(schedule=False, epochs=50, batch=4, workers=0,
                                            threads=1, preannotate=False)


@pytest.fixture(scope="module")
def retrain_server(tmp_path_factory):
    path = build_retrain_workspace(tmp_path_factory.mktemp("responsive"), n_images=60,
                                   n_reviewed=40, imgsz=160, tasks=["state", "layer"])
    with Workspace.open(path) as ws:
        retrain_settings.save_settings(ws, SETTINGS)  # what "Retrain now" runs with
    server = Server(path, env={"TEELAB_UI_TRACE": "1"})
    server.wait_ready()
    yield server, path
    server.stop()


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of process ``pid`` so far."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_training(ws: Workspace, timeout_s: float = 600) -> retrain.RunInfo:
    """The open run, once its process has taken a training step."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run = retrain.run_status(ws)
        assert run is not None, "Retrain now started no run"
        assert run.is_open, f"run {run.id} ended before training: {run.status} {run.error}"
        if run.progress.get("phase") == "training" and (run.progress.get("step") or 0) >= 1:
            return run
        time.sleep(0.5)
    raise AssertionError(f"run never started training: {retrain.run_status(ws)}")


def stop_run(ws: Workspace, timeout_s: float = 120) -> None:
    """Cancels the open run and waits until it is marked done (failed: cancelled)."""
    retrain.cancel_run(ws)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run = retrain.run_status(ws)
        if run is None or not run.is_open:
            return
        time.sleep(0.5)
    raise AssertionError(f"run did not stop after SIGTERM: {retrain.run_status(ws)}")


def _open_targets(page, server, store: StoreReader, user: str):
    """Signs ``user`` in, opens the reviewed image with the most garments a click can tell
    apart, and returns (record, [(garment_id, screen point)])."""
    ui.sign_in(page, server.url, user)
    candidates = {}
    for image_id in store.image_ids():
        record = store.image(image_id)
        if record.status == "reviewed":
            points = {g: p for g, p in clear_points(record).items() if p[2] >= 4}
            candidates[image_id] = (record, points)
    image_id = max(candidates, key=lambda i: len(candidates[i][1]))
    record, points = candidates[image_id]
    assert len(points) >= 2, "no reviewed image with two garments to click"
    ui.fill(page, "Go to image", str(image_id))
    ui.button(page, "Open").click()
    ui.wait_text(page, rf"image #{image_id}\b")
    screen, _, _ = ui.measure_image(page, record.width, record.height)
    return record, [(garment_id, screen.to_screen(x, y)) for garment_id, (x, y, _) in points.items()]


def test_clicks_stay_responsive_while_a_run_trains(request, retrain_server):
    """One run; the clicks are timed in DESIGN's browser, then in the SwiftShader-GL one."""
    server, path = retrain_server
    store = StoreReader(path)
    contexts = {renderer: request.getfixturevalue(fixture).new_context(
        viewport={"width": 1280, "height": 800}) for renderer, fixture in RENDERERS.items()}
    users = {renderer: f"{USER}-{renderer}" for renderer in RENDERERS}
    try:
        first = next(iter(RENDERERS))
        page = contexts[first].new_page()
        record, targets = _open_targets(page, server, store, users[first])
        ui.open_folder(page, "Model")
        ui.button(page, "Retrain now").click()
        # The launch message, or the run's own status line: the server's run watcher replaces
        # the first with the second within RUN_POLL_S, so a loaded browser could miss it
        # (it did twice in CI, 2026-12-21 and 12-23). Not a click, so not timed.
        ui.wait_text(page, r"Retrain run \d+ started|Run \d+: ", timeout_ms=120_000)
        before = wait_training(store.ws)
        cpu_before = cpu_seconds(before.pid)
        load = os.getloadavg()

        medians = {}
        for renderer, context in contexts.items():
            if renderer != first:
                page.close()
                page = context.new_page()
                record, targets = _open_targets(page, server, store, users[renderer])
            order = [targets[i % len(targets)] for i in range(CLICKS)]
            clicks = ui.time_clicks(page, order)
            paced = ui.time_clicks(page, order, pause_s=ui.PERSON_PAUSE_S)
            assert len(clicks) == len(paced) == CLICKS
            medians[renderer] = (statistics.median(clicks) * 1000, min(clicks) * 1000,
                                 max(clicks) * 1000, statistics.median(paced) * 1000)

        after = retrain.run_status(store.ws)
        assert after.id == before.id and after.status == "running", after
        assert after.progress["phase"] == "training", after.progress
        assert after.progress["step"] > before.progress["step"], "the run made no progress"
        assert cpu_seconds(after.pid) > cpu_before + 1.0, "the training process sat idle"
        for renderer, (median, low, high, paced_median) in medians.items():
            served = server.action_medians(users[renderer])
            print(f"\n[ui while training, {renderer}] click -> selection: median {median:.0f} ms "
                  f"over {CLICKS} clicks back to back (min {low:.0f}, max {high:.0f}), "
                  f"{paced_median:.0f} ms {ui.PERSON_PAUSE_S:g} s apart (server "
                  f"{served.get('click', float('nan')):.1f} ms) on a {record.width}x"
                  f"{record.height} image")
        print(f"run {after.id} went from step {before.progress['step']} to "
              f"{after.progress['step']} meanwhile; load average {load[0]:.2f} before the "
              f"clicks, {os.getloadavg()[0]:.2f} after")
    finally:
        stop_run(store.ws)
        store.close()
        for context in contexts.values():
            context.close()
