"""MODEL_CARD.md's commands still work: every line of its "Commands (exact)" block, run in
order for 1 epoch on tiny data, ends in a shipped checkpoint that loads and predicts.

The block is read from the card, so this test follows the card when it changes. Each
line is rewritten as follows, and only so:

- a leading ``VAR=value`` (``OMP_NUM_THREADS=1``) goes into the command's environment;
- every ``/tmp/...`` path moves under pytest's ``tmp_path``, also after ``TASK=`` (``--task-from``)
  and in a comma-separated list (``--data A,B``);
- ``--epochs N`` becomes ``--epochs 1``, and ``--n N`` (scenes to draw) becomes ``--n 8``;
- a ``--fresh RECIPE`` file is copied under ``tmp_path`` with its ``/tmp/...`` paths moved the
  same way and every part's ``n`` cut to 4;
- the photo source ``../shared/data/cc0-tshirts/images`` (absent in CI) becomes a folder
  holding the first 6 demo photos of ``static/demo/images``, and ``--exclude DIR`` then
  points at an empty folder (excluding the demo photos by name would leave nothing);
- the ship destination ``static/models/NAME`` becomes ``tmp_path/shipped/NAME``, so the
  shipped files in the repository are never overwritten.

``teelab ...`` runs in-process through ``app.cli.main`` (with its ``OMP_NUM_THREADS``
applied as torch's thread count); ``python -m ...`` runs as a subprocess of this venv's
interpreter with the environment above.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import torch
from safetensors import safe_open

from app.cli import main as teelab_main
from model.checkpoint import load_checkpoint
from model.predictor import Predictor
from tests.conftest import REPO

CARD = REPO / "static/models/MODEL_CARD.md"
DEMO_IMAGES = REPO / "static/demo/images"
PHOTO_SOURCE = "../shared/data/cc0-tshirts/images"
SHIP_PREFIX = "static/models/"
PHOTOS = 6
SCENES = "8"


def card_commands(text: str) -> list[str]:
    """The lines of the first fenced block under the "## Commands (exact)" heading."""
    section = re.search(r"^## Commands \(exact\).*?^```[^\n]*\n(.*?)^```", text, re.M | re.S)
    assert section, f"{CARD}: no fenced block under '## Commands (exact)'"
    return [line.strip() for line in section.group(1).splitlines() if line.strip()]


def split_env(line: str) -> tuple[dict[str, str], list[str]]:
    """``A=1 B=2 prog args`` -> ({"A": "1", "B": "2"}, ["prog", "args"])."""
    words, env = shlex.split(line), {}
    while words and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", words[0]):
        name, value = words.pop(0).split("=", 1)
        env[name] = value
    return env, words


class Rewriter:
    """Turns the card's words into ones that run in ``tmp_path`` (see the module docstring)."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp = tmp_path
        self.photos = tmp_path / "photos"
        self.nothing = tmp_path / "exclude-none"
        self.shipped = tmp_path / "shipped"

    def prepare(self) -> None:
        self.photos.mkdir()
        self.nothing.mkdir()
        self.shipped.mkdir()
        for photo in sorted(DEMO_IMAGES.glob("*.jpg"))[:PHOTOS]:
            shutil.copyfile(photo, self.photos / photo.name)

    def path(self, word: str) -> str:
        named = re.fullmatch(r"([A-Za-z_-]+)=(/tmp/.*)", word)  # --task-from parts=/tmp/...
        if named:
            return f"{named.group(1)}={self.path(named.group(2))}"
        if word.startswith("/tmp/") and "," in word:  # --data A,B: a list of folders
            return ",".join(self.path(part) for part in word.split(","))
        if word.startswith("/tmp/"):
            return str(self.tmp / word.removeprefix("/tmp/"))
        if word.rstrip("/") == PHOTO_SOURCE:
            return str(self.photos)
        if word.startswith(SHIP_PREFIX):
            return str(self.shipped / word.removeprefix(SHIP_PREFIX))
        return word

    def recipe(self, path: Path) -> str:
        doc = json.loads((REPO / path).read_text(encoding="utf-8"))
        for part in doc["parts"]:
            part["n"] = 4
            for key, value in part.items():
                if isinstance(value, str):
                    part[key] = self.path(value)
        copy = self.tmp / "recipes" / path.name
        copy.parent.mkdir(exist_ok=True)
        copy.write_text(json.dumps(doc), encoding="utf-8")
        return str(copy)

    def words(self, words: list[str]) -> list[str]:
        out: list[str] = []
        for word in words:
            previous = out[-1] if out else None
            if previous == "--epochs":
                out.append("1")
            elif previous == "--n":
                out.append(SCENES)
            elif previous == "--exclude":
                out.append(str(self.nothing))
            elif previous == "--fresh":
                out.append(self.recipe(Path(word)))
            else:
                out.append(self.path(word))
        return out


def expected_heads(commands: list[list[str]], tasks: list[str]) -> dict[str, str]:
    """Each task's head variant after the card's train commands: the first train's
    ``--head`` (default hyctas), then each ``--task-heads TASK=HEAD,...`` on top."""
    heads: dict[str, str] = {}
    for words in commands:
        if words[:2] != ["teelab", "train"]:
            continue
        options = dict(zip(words[2::], words[3::], strict=False))
        if not heads:
            heads = dict.fromkeys(tasks, options.get("--head", "hyctas"))
        for pair in filter(None, options.get("--task-heads", "").split(",")):
            task, variant = pair.split("=")
            heads[task] = variant
    return heads


def run_line(env: dict[str, str], words: list[str], cwd: Path) -> None:
    if words[0] == "teelab":
        threads = torch.get_num_threads()
        if "OMP_NUM_THREADS" in env:
            torch.set_num_threads(int(env["OMP_NUM_THREADS"]))
        try:
            code = teelab_main(words[1:])
        finally:
            torch.set_num_threads(threads)
        assert code == 0, f"exit {code}: {shlex.join(words)}"
        return
    assert words[:2] == ["python", "-m"], f"the card runs something new: {shlex.join(words)}"
    result = subprocess.run([sys.executable, *words[1:]], cwd=cwd, capture_output=True, text=True,
                            timeout=600, env={**os.environ, **env})
    assert result.returncode == 0, f"{shlex.join(words)}\n{result.stdout}\n{result.stderr}"


@pytest.mark.slow
def test_model_card_commands_run_for_one_epoch(tmp_path, monkeypatch):
    lines = card_commands(CARD.read_text(encoding="utf-8"))
    parsed = [split_env(line) for line in lines]
    programs = [" ".join(words[:2]) for _, words in parsed]
    assert "teelab train" in programs and programs[-1] == "python -m", programs
    assert any(PHOTO_SOURCE in line for line in lines), "the card no longer masks the CC0 photos"
    assert parsed[-1][1][2] == "model.ship", "the card's last command must ship the checkpoint"

    rewriter = Rewriter(tmp_path)
    rewriter.prepare()
    runs = [(env, rewriter.words(words)) for env, words in parsed]
    for _, words in runs:  # nothing may touch the repository's model or look outside it
        assert not any(w.startswith((SHIP_PREFIX, "../")) for w in words), words
        paths = [w.split("=", 1)[-1] for w in words if w.startswith("/tmp/") or "=/tmp/" in w]
        assert all(Path(w).is_relative_to(tmp_path) for w in paths), words
    monkeypatch.chdir(REPO)  # the card's relative paths start at the repository root
    for env, words in runs:
        run_line(env, words, REPO)

    ship_words = parsed[-1][1]
    shipped = Path(rewriter.words(ship_words)[4])  # python -m model.ship SRC DST [options]
    assert shipped.parent == rewriter.shipped
    model, meta = load_checkpoint(shipped)
    if "--predict-imgsz" in ship_words:
        size = int(ship_words[ship_words.index("--predict-imgsz") + 1])
        assert meta["predict_imgsz"] == size and Predictor(shipped).imgsz == size
    if "--predict-iou" in ship_words:
        iou = float(ship_words[ship_words.index("--predict-iou") + 1])
        assert meta["predict_iou"] == iou and Predictor(shipped).iou == iou
    if "--parts-crops" in ship_words:
        size = int(ship_words[ship_words.index("--parts-crops") + 1])
        assert meta["parts_crops_imgsz"] == size and Predictor(shipped).parts_crops == size
    assert sorted(model.specs) == ["layer", "parts", "state"]
    assert meta["dtype"] == "float16"
    with safe_open(str(shipped.with_name(shipped.name + ".safetensors")), "pt") as weights:
        dtypes = {weights.get_slice(key).get_dtype() for key in weights.keys()}
    assert "F16" in dtypes and "F32" not in dtypes, dtypes
    heads = {task: branch.head.variant for task, branch in model.tasks.items()}
    assert heads == expected_heads([words for _, words in parsed], list(model.specs)), heads

    photo = cv2.imread(str(sorted(DEMO_IMAGES.glob("*.jpg"))[0]))
    result = Predictor(shipped, conf=0.001).predict(photo)
    assert len(result) == 1 and sorted(result[0]) == ["layer", "parts", "state"]
    for instances in result[0].values():
        assert all(inst.mask.shape == photo.shape[:2] for inst in instances)
