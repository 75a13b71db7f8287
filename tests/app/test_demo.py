"""``teelab demo``: builds the demo workspace once, then reuses it."""

import pytest
from sqlalchemy import func, select

from db.models import Image, Label
from labeller.demo import SHIPPED_VERSION
from labeller.versions import active_model_version
from labeller.workspace import Workspace
from tests.conftest import run_teelab


@pytest.mark.slow
def test_demo_builds_a_pre_annotated_workspace_and_reuses_it(tmp_path):
    workspace = tmp_path / "demo"
    first = run_teelab("demo", "--workspace", workspace, "--no-serve", timeout=900)
    assert first.returncode == 0, first.stderr
    assert "24 photos and 40 synthetic scenes added" in first.stdout
    with Workspace.open(workspace) as ws:
        assert active_model_version(ws).name == SHIPPED_VERSION
        with ws.session() as session:
            images = session.scalar(select(func.count()).select_from(Image))
            proposals = session.scalar(select(func.count()).select_from(Label)
                                       .where(Label.status == "proposed"))
    assert images == 64 and proposals > 0
    again = run_teelab("demo", "--workspace", workspace, "--no-serve", timeout=900)
    assert again.returncode == 0, again.stderr
    assert "0 photos and 0 synthetic scenes added; 0 images pre-annotated" in again.stdout
