"""From a fresh clone to a page with proposals: the time ``make demo`` takes, installs included.

Reported, never asserted (issue 9's target is 5 minutes on a 2-core machine without a GPU).
The clone is made from this checkout's HEAD; pip reads whatever wheel cache the machine has.
"""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

from tests.browser import ui
from tests.browser.conftest import CHROMIUM, CHROMIUM_FLAGS, free_port
from tests.browser.store_reads import StoreReader
from tests.conftest import REPO

RESULTS = REPO / "docs" / "bench-results" / "make-demo.json"
LIMIT_S = 900


def _wait_for_page(url: str, make: subprocess.Popen, log: Path) -> None:
    import urllib.request

    deadline = time.monotonic() + LIMIT_S
    while time.monotonic() < deadline:
        if make.poll() is not None:
            raise AssertionError(f"make demo exited {make.returncode}: {log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.5)
    raise AssertionError(f"no page after {LIMIT_S} s: {log.read_text()[-3000:]}")


def test_fresh_clone_make_demo_reaches_a_page_with_proposals(tmp_path):
    from playwright.sync_api import sync_playwright

    clone = tmp_path / "teelab"
    subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
    port, workspace, log = free_port(), tmp_path / "demo-workspace", tmp_path / "make-demo.log"
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    started = time.monotonic()
    with open(log, "w") as out:
        make = subprocess.Popen(["make", "demo", f"DEMO_ARGS=--port {port} --workspace {workspace}"],
                                cwd=clone, stdout=out, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
    try:
        _wait_for_page(f"http://127.0.0.1:{port}/", make, log)
        served = time.monotonic() - started
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            image_id = ui.sign_in(page, f"http://127.0.0.1:{port}/?fixedDpr=1", "newcomer")
            store = StoreReader(workspace)
            record = store.image(image_id)
            proposals = [s for s in record.shapes
                         if any(label.source == "model" for label in s.labels.values())]
            store.close()
            assert proposals, "the first image in the queue has no model proposals"
            _, with_overlay, bare = ui.measure_image(page, record.width, record.height)
            assert np.abs(with_overlay.astype(int) - bare.astype(int)).mean() > 1
            shown = time.monotonic() - started
            browser.close()
    finally:
        os.killpg(make.pid, signal.SIGTERM)
        make.wait(timeout=30)
    load = os.getloadavg()
    report = {"clone_to_served_s": round(served, 1), "clone_to_page_with_proposals_s": round(shown, 1),
              "proposals_on_first_image": len(proposals), "load_average_1_5_15": load,
              "cpus": os.cpu_count()}
    print(f"\nmake demo from a fresh clone: served after {served:.0f} s, page with "
          f"{len(proposals)} proposals after {shown:.0f} s (load {load[0]:.1f})")
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
