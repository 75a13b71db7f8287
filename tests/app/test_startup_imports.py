"""Commands that need no network start without importing torch or the model.

Each command runs as ``teelab`` does (``python -m app.cli``) in a child process; an exit
hook writes the names of the modules it imported, whatever the exit status.
"""

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tests.conftest import REPO

CHILD = (
    "import atexit, json, os, runpy, sys\n"
    "atexit.register(lambda: open(os.environ['MODULES_OUT'], 'w').write(json.dumps(sorted(sys.modules))))\n"
    "sys.argv = ['teelab', *sys.argv[1:]]\n"
    "runpy.run_module('app.cli', run_name='__main__', alter_sys=True)\n"
)
# What a command that never runs the network must not pay for.
NETWORK = ("torch", "model.net.multitask", "model.predictor", "model.checkpoint", "model.net.build")


def imported(tmp_path, *args: str) -> tuple[subprocess.CompletedProcess, set[str]]:
    out = tmp_path / "modules.json"
    env = {**os.environ, "MODULES_OUT": str(out), "PYTHONPATH": str(REPO)}
    result = subprocess.run([sys.executable, "-c", CHILD, *args], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=300)
    return result, set(json.loads(out.read_text()))


@pytest.fixture
def workspace_with_photos(tmp_path):
    """``photos/`` of three plain images, imported into the relative workspace ``ws``."""
    (tmp_path / "photos").mkdir()
    for i in range(3):
        cv2.imwrite(str(tmp_path / "photos" / f"p{i}.png"), np.full((20, 30, 3), 40 * i, np.uint8))
    result, modules = imported(tmp_path, "import", "photos", "--workspace", "ws")
    assert result.returncode == 0, result.stderr
    return tmp_path, modules


@pytest.mark.parametrize("args", [
    ("--help",), ("predict", "--help"), ("train", "--help"), ("serve", "--help"),
    ("train", "--epochs", "-3"), ("no-such-command",),
    ("predict", "missing-folder", "--weights", "x", "--out", "y"),
])
def test_help_and_argument_errors_import_no_network(tmp_path, args):
    result, modules = imported(tmp_path, *args)
    assert result.returncode in (0, 2), result.stderr
    assert "Traceback" not in result.stderr
    assert not modules & set(NETWORK), sorted(modules & set(NETWORK))
    # The parser was built (the check saw the CLI), with the named command's arguments only.
    named = {f"app.commands.{args[0]}"} if args[0] in ("predict", "train", "serve") else set()
    assert "app.commands" in modules and named <= modules
    assert {m for m in modules if m.startswith("app.commands.")} - named <= {
        "app.commands.workspace_args"}, sorted(modules)


def test_store_commands_import_no_network(workspace_with_photos):
    folder, import_modules = workspace_with_photos
    assert not import_modules & set(NETWORK)
    for args in (("models", "list", "--workspace", "ws"), ("models", "runs", "--workspace", "ws"),
                 ("export", "out", "--workspace", "ws")):
        result, modules = imported(folder, *args)
        assert result.returncode == 0, (args, result.stderr)
        assert not modules & set(NETWORK), (args, sorted(modules & set(NETWORK)))
    assert sorted(p.name for p in (folder / "out" / "images").iterdir()) == ["p0.png", "p1.png", "p2.png"]


def test_listing_versions_of_a_migrated_store_imports_no_alembic_or_opencv(workspace_with_photos):
    """A store already at the newest migration is opened without Alembic, and listing its
    versions needs neither OpenCV, pycocotools nor NumPy."""
    folder, _ = workspace_with_photos
    result, modules = imported(folder, "models", "list", "--workspace", "ws")
    assert result.returncode == 0, result.stderr
    heavy = {m.split(".")[0] for m in modules} & {"alembic", "cv2", "pycocotools", "numpy"}
    assert not heavy, sorted(heavy)
