"""Class 7 of issue 14: tokens and secrets. Short tokens are refused off localhost,
``--token`` warns, wrong tokens from one address are slowed down, and the workspace keeps
no database password, in a file only its owner can read."""

from __future__ import annotations

import json
import stat
import subprocess

import pytest
from sqlalchemy.engine import make_url

from tests.browser import ui
from tests.browser.conftest import (  # noqa: F401
    browser,
    free_port,
    page,
    playwright_driver,
    start_server,
)
from tests.conftest import run_teelab
from tests.security.hostile import annotation, good_images, state_file
from tests.store_support import new_database

TOKEN = "a-long-enough-token-1234"


def _data(tmp_path):
    data = tmp_path / "data"
    state_file(data, good_images(data, ["a.png", "b.png"]), [annotation(1, 1)])


def test_short_token_refused_off_localhost_and_token_flag_warns(tmp_path):
    _data(tmp_path)
    assert run_teelab("import", "data", "--workspace", "ws", cwd=tmp_path).returncode == 0
    port = str(free_port())
    try:
        short = run_teelab("serve", "--workspace", "ws", "--host", "0.0.0.0", "--port", port,
                           cwd=tmp_path, env={"TEELAB_TOKEN": "short-token"}, timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail("teelab serve started with an 11-character token on 0.0.0.0")
    assert short.returncode == 2 and "Traceback" not in short.stderr
    assert short.stderr.strip() == ("teelab: error: binding 0.0.0.0 needs an access token of "
                                    "at least 16 characters (this one has 11)")
    flagged = run_teelab("serve", "--workspace", "ws", "--host", "0.0.0.0", "--port", port,
                         "--token", "short-token", cwd=tmp_path, timeout=30)
    assert flagged.returncode == 2
    assert "teelab: warning: --token shows the token to every user" in flagged.stderr


@pytest.mark.slow
@pytest.mark.browser
def test_wrong_tokens_are_slowed_down(tmp_path, page, start_server):  # noqa: F811
    _data(tmp_path)
    assert run_teelab("import", "data", "--workspace", "ws", cwd=tmp_path).returncode == 0
    server = start_server(tmp_path / "ws", env={"TEELAB_TOKEN": TOKEN})
    server.wait_ready()
    page.goto(server.url)
    ui.wait_text(page, "needs an access token")
    for attempt in range(3):  # three are answered at once; then 1 s, 2 s, 4 s ... apart
        ui.fill(page, "Token", f"guess-{attempt}")
        ui.button(page, "Enter").click()
        ui.wait_text(page, rf"Wrong token \({attempt + 1} in a row\)")
    ui.fill(page, "Token", TOKEN)  # even the right one waits its turn
    ui.button(page, "Enter").click()
    ui.wait_text(page, r"Too many wrong tokens: try again in 1 s")
    assert "Annotator name" not in ui.panel_text(page)
    page.wait_for_timeout(1200)
    ui.button(page, "Enter").click()
    ui.wait_text(page, "Annotator name")


def test_workspace_keeps_no_database_password(tmp_path):
    _data(tmp_path)
    url = make_url(new_database()).set(password="hunter2-secret")
    typed = url.render_as_string(hide_password=False)
    result = run_teelab("import", "data", "--workspace", "ws", "--db", typed, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    config = tmp_path / "ws" / "workspace.json"
    assert "hunter2" not in config.read_text()
    assert make_url(json.loads(config.read_text())["db"]).database == url.database
    assert stat.S_IMODE(config.stat().st_mode) == 0o600
    again = run_teelab("export", "out", "--workspace", "ws", cwd=tmp_path,
                       env={"PGPASSWORD": "hunter2-secret"})
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "out" / "state.json").read_text())["images"]
