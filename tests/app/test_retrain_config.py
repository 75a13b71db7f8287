"""A workspace retrain has one configuration: ``teelab train --workspace`` resolves the run's
TrainConfig, saves it once beside the run, and every torchrun rank trains with that file.

The run is tiny (8 drawn images trained at 64 px, two optimiser steps, one thread a rank): it checks
what the ranks trained with, not what they learned.
"""

import json
import re

import pytest

from labeller.versions import get_model_version
from labeller.workspace import Workspace
from model.checkpoint import read_meta
from tests.conftest import run_teelab
from tests.store_datasets import make_dataset

pytestmark = pytest.mark.slow

RANK_LINE = re.compile(r"rank (\d+) trains with (\S+): (\{.*\})$")
# Each of these differs from teelab train's default, and each was once dropped on the way
# to the torchrun ranks.
NON_DEFAULT = {"augment": "light", "head": "yolov8", "val_images": 2, "max_steps": 2,
               "threads": 1, "parts_crops": False, "val_every": 2, "scale": "s"}


def test_every_torchrun_rank_trains_with_the_runs_saved_config(tmp_path):
    make_dataset(tmp_path / "src", n=8)
    imported = run_teelab("import", "src", "--workspace", "ws", cwd=tmp_path)
    assert imported.returncode == 0, imported.stderr
    result = run_teelab(
        "train", "--workspace", "ws", "--nproc", "2", "--tasks", "state,parts", "--imgsz", "64",
        "--epochs", "1", "--batch", "4", "--workers", "0", "--device", "cpu", "--augment",
        "light", "--head", "yolov8", "--val-images", "2", "--max-steps", "2", "--threads", "1",
        "--no-parts-crops", "--val-every", "2", "--scale", "s", "--no-preannotate", "--json",
        cwd=tmp_path, env={"OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    run = json.loads(result.stdout)
    folder = tmp_path / "ws" / "runs" / f"run-{run['run']}"

    saved = json.loads((folder / "config.json").read_text())
    assert {key: saved[key] for key in NON_DEFAULT} == NON_DEFAULT
    assert saved["lr"] is None  # unset stays unset: the optimiser's default, not "None"
    assert (saved["tasks"], saved["imgsz"], saved["epochs"]) == (["state", "parts"], 64, 1)
    assert saved["data"] == str((folder / "data").resolve())

    # Each rank said which file it read and what it held: the saved config, both of them.
    log = (folder / "torchrun.log").read_text()
    ranks = {int(m[1]): (m[2], json.loads(m[3]))
             for m in map(RANK_LINE.match, log.splitlines()) if m}
    assert sorted(ranks) == [0, 1], log[-3000:]
    for path, config in ranks.values():
        assert path == str((folder / "config.json").resolve())
        assert config == saved

    # The ranks trained together, so: two processes, two steps, the yolov8 heads at scale s.
    meta = read_meta(folder / "train" / "last")
    assert (meta["run"]["world_size"], meta["run"]["steps"]) == (2, 2)
    assert {key: meta["train"][key] for key in NON_DEFAULT} == NON_DEFAULT
    with Workspace.open(tmp_path / "ws") as ws:
        version = get_model_version(ws, run["version"])
        published = read_meta(version.checkpoint_path(ws))
    assert (published["head"], published["scale"]) == ("yolov8", "s")


def test_a_fine_tune_takes_lr_and_frozen_batchnorm_from_the_workspace_unless_told(tmp_path):
    make_dataset(tmp_path / "src", n=8)
    assert run_teelab("import", "src", "--workspace", "ws", cwd=tmp_path).returncode == 0
    tiny = ["--tasks", "state", "--imgsz", "64", "--epochs", "1", "--batch", "4", "--workers",
            "0", "--device", "cpu", "--val-images", "1", "--max-steps", "1", "--threads", "1",
            "--no-parts-crops", "--no-preannotate", "--json"]

    def saved_config(*args: str) -> dict:
        result = run_teelab("train", "--workspace", "ws", *args, *tiny, cwd=tmp_path,
                            env={"OMP_NUM_THREADS": "1"})
        assert result.returncode == 0, result.stderr[-3000:]
        run = json.loads(result.stdout)["run"]
        return json.loads((tmp_path / "ws" / "runs" / f"run-{run}" / "config.json").read_text())

    def chosen(*args: str) -> tuple:
        config = saved_config(*args)
        return config["optimizer"], config["lr"], config["freeze_bn"]

    # No active version yet: a plain training, with the optimiser's own learning rate.
    assert chosen() == ("adamw", None, False)
    assert chosen("--from-active") == ("sgd", 1e-3, True)
    settings = {"optimizer": "adamw", "lr": 3e-4, "freeze_bn": False}
    (tmp_path / "ws" / "retrain.json").write_text(json.dumps(settings))
    assert chosen("--from-active") == ("adamw", 3e-4, False)
    assert chosen("--from-active", "--lr", "2e-5", "--freeze-bn") == ("adamw", 2e-5, True)
