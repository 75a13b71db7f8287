"""Class 8 of issue 14: tampered checkpoints end in one line and exit 2, not a traceback."""

import io
import json
import shutil
import zipfile

import pytest
import torch

from tests.conftest import REPO, run_teelab
from tests.security.hostile import assert_one_line_error

SHIPPED = REPO / "static" / "models" / "teelab-tshirt-n"


def _short_storage_pt(path) -> None:
    """A torch zip archive whose 100-element tensor has a storage of 4 elements."""
    buffer = io.BytesIO()
    torch.save({"ema": torch.zeros(100)}, buffer)
    with zipfile.ZipFile(buffer) as source, zipfile.ZipFile(path, "w") as target:
        for info in source.infolist():
            data = source.read(info)
            if info.filename.endswith("/data/0"):
                data = data[:16]
            target.writestr(info.filename, data)


def test_tensor_past_its_storage(tmp_path):
    _short_storage_pt(tmp_path / "short.pt")
    result = run_teelab("compose", "--from", "short.pt", "--backbone-from", "short.pt",
                        "--out", "x", cwd=tmp_path)
    assert_one_line_error(result)
    assert "short.pt" in result.stderr and "runs past the end of its storage" in result.stderr
    assert not (tmp_path / "x.safetensors").exists()


@pytest.mark.parametrize(("key", "value", "says"), [
    ("tasks", "state", "tasks is not a list"),
    ("imgsz", "abc", "imgsz 'abc'"),
    ("tasks", [{"name": "state", "type": "segment", "classes": 7}], "tasks are malformed"),
])
def test_tampered_checkpoint_json(tmp_path, key, value, says):
    meta = json.loads(SHIPPED.with_suffix(".json").read_text())
    meta[key] = value
    (tmp_path / "m.json").write_text(json.dumps(meta))
    shutil.copy(SHIPPED.with_suffix(".safetensors"), tmp_path / "m.safetensors")
    (tmp_path / "photos").mkdir()
    shutil.copy(next((REPO / "static" / "demo").rglob("*.jpg")), tmp_path / "photos" / "a.jpg")
    for args in (("predict", "photos", "--weights", "m", "--out", "preds"),
                 ("compose", "--from", "m", "--backbone-from", "m", "--out", "x")):
        result = run_teelab(*args, cwd=tmp_path)
        assert_one_line_error(result)
        assert "m.json" in result.stderr and says in result.stderr, result.stderr
    assert not (tmp_path / "x.json").exists()
