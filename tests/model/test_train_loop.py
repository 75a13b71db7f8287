"""The training loop on CPU: what a run writes, --resume, Ctrl-C, --weights, bad images.

Tiny drawn datasets (tests/dataset_factory.py) at imgsz 64 with one torch thread: on a
busy 2-core machine one thread trains several times faster than two.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import cv2
import pytest
import torch
from safetensors.torch import load_file

from app.cli import main
from model.checkpoint import load_checkpoint, save_checkpoint
from model.data.data_index import specs_from_folder
from model.net.build import build_model
from model.train import loop
from model.train.loop import TrainConfig, parameter_digest, train
from model.train.metrics_log import read_metrics
from tests.conftest import REPO, teelab_here
from tests.dataset_factory import make_dataset

torch.set_num_threads(1)
ONE_THREAD = {"OMP_NUM_THREADS": "1"}
TASKS = ("state", "layer", "parts")


def tiny_config(data, out, **changes) -> TrainConfig:
    settings = dict(data=data, out=out, imgsz=64, epochs=2, batch=4, workers=0, augment="light",
                    parts_crops=False, threads=1, val_images=None)
    return TrainConfig(**{**settings, **changes})


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    make_dataset(root, n=8, seed=3, splits=["train", "train", "train", "val"])
    return root


@pytest.fixture(scope="module")
def short_run(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = train(tiny_config(data, out))
    return out, result


def weights(path) -> dict[str, torch.Tensor]:
    return load_file(str(path.with_name(path.name + ".safetensors")))


def test_a_run_writes_checkpoints_metrics_and_curves(short_run):
    out, result = short_run
    assert result.epochs_done == 2 and not result.interrupted
    for name in ("best", "last"):
        model, meta = load_checkpoint(out / name)
        assert set(model.specs) == set(TASKS)
        assert meta["imgsz"] == 64 and set(meta["data"]["tasks"]) == set(TASKS)
        assert set(meta["metrics"]["tasks"]) == set(TASKS)
    # The optimiser state sits beside last, without overwriting it.
    assert (out / "last.optim.safetensors").is_file() and (out / "last.optim.json").is_file()
    assert not any(key.startswith(("optim/", "model/")) for key in weights(out / "last"))
    rows = read_metrics(out / "metrics.jsonl")
    assert [row["epoch"] for row in rows] == [1, 2]
    for row in rows:
        assert set(row["loss"]) == set(TASKS)
        assert set(row["loss"]["state"]) == {"box", "cls", "dfl", "seg"}
        assert all(v > 0 for v in row["loss"]["state"].values())
        assert set(row["val"]) == set(TASKS)
        assert 0.0 <= row["val"]["state"]["segm_map50"] <= 1.0
    curves = cv2.imread(str(out / "curves.png"))
    assert curves is not None and (curves < 250).any()


def test_resume_gives_the_weights_of_an_uninterrupted_run(data, short_run, tmp_path):
    full, _ = short_run
    halted = tmp_path / "halted"
    steps_per_epoch = json.loads((full / "last.json").read_text())["run"]["steps"] // 2
    first = train(tiny_config(data, halted, max_steps=steps_per_epoch))
    assert first.epochs_done == 1
    resumed = train(tiny_config(data, halted, resume=True))
    assert resumed.epochs_done == 2
    assert [row["epoch"] for row in read_metrics(halted / "metrics.jsonl")] == [1, 2]
    for name in ("last", "last.optim"):
        expected, found = weights(full / name), weights(halted / name)
        assert expected.keys() == found.keys()
        assert all(torch.equal(expected[key], found[key]) for key in expected), name


@pytest.mark.parametrize("every_s, saved", [(1e9, [1, 3]), (0.0, [1, 2, 3])])
def test_last_is_saved_after_the_first_and_final_epochs_and_on_a_clock(data, tmp_path,
                                                                       monkeypatch, every_s,
                                                                       saved):
    monkeypatch.setattr(loop, "LAST_EVERY_S", every_s)
    written = []
    save_last = loop._Run._save_last
    monkeypatch.setattr(loop._Run, "_save_last",
                        lambda run, epochs_done: (written.append(epochs_done),
                                                  save_last(run, epochs_done)))
    result = train(tiny_config(data, tmp_path / "run", epochs=3, val_every=1000))
    assert written == saved
    assert load_checkpoint(result.last)[1]["epoch"] == 3


@pytest.mark.parametrize("val_images, checks", [(64, 2), (1, 3)])
def test_best_is_scored_again_only_when_the_epoch_checks_missed_val_images(data, tmp_path,
                                                                          monkeypatch,
                                                                          val_images, checks):
    """The data's val split has 2 images: a per-epoch check on 64 saw them all, on 1 not."""
    from model.train.trainer_parts import TrainingSetup

    scored = []
    validate = TrainingSetup.validate
    monkeypatch.setattr(TrainingSetup, "validate", lambda setup, model, max_images=None: (
        scored.append(max_images), validate(setup, model, max_images))[1])
    result = train(tiny_config(data, tmp_path / "run", val_images=val_images))
    assert len(scored) == checks and scored[:2] == [val_images, val_images]
    best = json.loads((tmp_path / "run" / "best.json").read_text())["metrics"]
    assert best["tasks"]["state"]["images"] == 2 and result.metrics == best


def test_resume_needs_a_run_to_continue(data, tmp_path, capsys):
    code = main(["train", "--data", str(data), "--out", str(tmp_path / "none"), "--resume",
                 "--imgsz", "64", "--workers", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "nothing to resume" in err[0]


def test_weights_fine_tunes_and_adds_a_task(data, tmp_path):
    parent = build_model(specs_from_folder(data, ["state"]))
    save_checkpoint(parent, tmp_path / "state-only", {"imgsz": 64, "predict_imgsz": 96})
    out = tmp_path / "tuned"
    train(tiny_config(data, out, weights=tmp_path / "state-only", tasks=["state", "layer"],
                      epochs=1, max_steps=1, lr=1e-5, val_images=1))
    tuned, meta = load_checkpoint(out / "last")
    assert meta["parent"] == str(tmp_path / "state-only")
    # Trained at the parent's size: it keeps the size the parent predicts best at.
    assert (meta["imgsz"], meta["predict_imgsz"]) == (64, 96)
    assert list(tuned.specs) == ["state", "layer"]
    start = dict(parent.named_parameters())
    moved = [(value - start[name]).abs().max().item() for name, value in tuned.named_parameters()
             if name in start]
    assert len(moved) == len(start)
    assert 0 < max(moved) < 1e-3  # one small step away from the parent's weights


@pytest.mark.parametrize("freeze", [True, False])
def test_freeze_bn_keeps_the_start_models_norm_layers_and_trains_the_rest(data, tmp_path, freeze):
    parent = build_model(specs_from_folder(data, ["state"]))
    save_checkpoint(parent, tmp_path / "parent", {"imgsz": 64})
    out = tmp_path / "tuned"
    train(tiny_config(data, out, weights=tmp_path / "parent", tasks=["state"], epochs=1,
                      max_steps=2, lr=1e-3, freeze_bn=freeze, val_images=1))
    start, tuned = parent.state_dict(), load_checkpoint(out / "last")[0].state_dict()
    norms = {n for n, m in parent.named_modules() if isinstance(m, torch.nn.BatchNorm2d)}
    in_norm = [k for k in start if k.rsplit(".", 1)[0] in norms
               and k.rsplit(".", 1)[1] in ("weight", "bias", "running_mean", "running_var")]
    assert len(in_norm) >= 4 * 10
    changed = [k for k in in_norm if not torch.equal(start[k], tuned[k])]
    assert (changed == []) if freeze else len(changed) > len(in_norm) // 2
    convs = [k for k in start if k.endswith("conv.weight")]
    assert any(not torch.equal(start[k], tuned[k]) for k in convs)


def test_fine_tuning_at_another_size_predicts_at_its_own(data, tmp_path):
    parent = build_model(specs_from_folder(data, ["state"]))
    save_checkpoint(parent, tmp_path / "parent", {"imgsz": 64, "predict_imgsz": 96})
    out = tmp_path / "tuned"
    train(tiny_config(data, out, weights=tmp_path / "parent", tasks=["state"], imgsz=128,
                      epochs=1, max_steps=1, val_images=1))
    _, meta = load_checkpoint(out / "last")
    assert meta["imgsz"] == 128 and "predict_imgsz" not in meta


def test_a_corrupt_image_is_skipped_with_a_warning_and_training_goes_on(tmp_path, capsys):
    root = tmp_path / "data"
    make_dataset(root, n=5, seed=4, splits=["train", "train", "train", "train", "val"])
    broken = root / "images" / "img_001.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00 not really a png" * 10)
    code = main(["train", "--data", str(root), "--out", str(tmp_path / "run"), "--imgsz", "64",
                 "--epochs", "1", "--batch", "2", "--workers", "0", "--threads", "1",
                 "--no-parts-crops", "--augment", "off"])
    err = capsys.readouterr().err
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("teelab: warning:")]
    assert any("img_001.png" in line and "skipped" in line for line in warnings), err
    assert load_checkpoint(tmp_path / "run" / "last")[0] is not None


@pytest.mark.parametrize("problem,fragment", [
    ("no-images", "no images/"), ("no-task-file", "no task file"),
    ("unknown-task", "no task file for sleeves"), ("imgsz", "multiple of 32")])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, problem, fragment):
    root = tmp_path / "data"
    root.mkdir()
    args = ["train", "--data", str(root), "--out", str(tmp_path / "run"), "--imgsz", "64"]
    if problem != "no-images":
        (root / "images").mkdir()
    if problem in ("unknown-task", "imgsz"):
        make_dataset(root, n=2)
    if problem == "unknown-task":
        args += ["--tasks", "state,sleeves"]
    if problem == "imgsz":
        args[-1] = "100"
    code, _, err = teelab_here(capsys, *args)
    err = err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("teelab: error:") and fragment in err[0]
    assert not (tmp_path / "run" / "last.json").exists()


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_keeps_last(data, tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "app.cli", "train", "--data", str(data), "--out", str(out),
               "--imgsz", "64", "--epochs", "200", "--batch", "2", "--workers", "1",
               "--threads", "1", "--no-parts-crops", "--val-every", "1000"]
    process = subprocess.Popen(command, cwd=REPO, env={**os.environ, **ONE_THREAD},
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not (out / "last.json").exists() and process.poll() is None:
            assert time.monotonic() < deadline, "no epoch finished in time"
            time.sleep(0.2)
        time.sleep(1.0)  # well into the next epoch
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted; kept" in stderr, stderr[-3000:]
    model, meta = load_checkpoint(out / "last")
    assert meta["epoch"] >= 1 and set(model.specs) == set(TASKS)
    extra = json.loads((out / "last.optim.json").read_text())["extra"]
    assert extra["epoch"] == meta["epoch"] - 1  # --resume redoes the interrupted epoch


@pytest.mark.slow
def test_ddp_two_ranks_keep_equal_weights(data, tmp_path):
    out = tmp_path / "ddp"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
               "2", "-m", "app.cli", "train", "--data", str(data), "--out", str(out),
               "--imgsz", "64", "--batch", "4", "--max-steps", "2", "--workers", "0",
               "--threads", "1", "--device", "cpu", "--no-parts-crops", "--val-images", "1"]
    done = subprocess.run(command, cwd=REPO, env={**os.environ, **ONE_THREAD},
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    run = json.loads((out / "last.json").read_text())["run"]
    assert run["world_size"] == 2 and run["steps"] == 2
    assert len(run["rank_digests"]) == 2 and len(set(run["rank_digests"])) == 1
    # The digest is of the raw weights rank 0 saved for --resume.
    model, _ = load_checkpoint(out / "last")
    raw = {k[len("model/"):]: v for k, v in weights(out / "last.optim").items()
           if k.startswith("model/")}
    model.load_state_dict(raw)
    assert parameter_digest(model) == run["rank_digests"][0]


def test_task_weights_from_the_command_line_weigh_the_run_and_bad_ones_are_one_line(data, tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = teelab_here(capsys, "train", "--data", str(data), "--out", str(out), "--imgsz", "64",
                               "--tasks", "state,layer", "--task-weights", "layer=0.25,state=2",
                               "--epochs", "1", "--max-steps", "1", "--batch", "2", "--workers", "0",
                               "--threads", "1", "--no-parts-crops", "--val-images", "1")
    assert code == 0, err
    assert load_checkpoint(out / "last")[1]["train"]["task_weights"] == {"layer": 0.25, "state": 2.0}
    for bad, fragment in (("layer=-1", "must be TASK=WEIGHT"), ("layer=lots", "must be TASK=WEIGHT"),
                          ("sleeves=1", "loss weights name unknown tasks: sleeves")):
        code, _, err = teelab_here(capsys, "train", "--data", str(data), "--out", str(tmp_path / bad),
                                   "--imgsz", "64", "--tasks", "state,layer", "--task-weights", bad,
                                   "--epochs", "1", "--workers", "0")
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("teelab: error:"), lines
        assert fragment in lines[0]
        assert not (tmp_path / bad / "last.json").exists()


def test_freeze_backbone_trains_only_the_named_tasks_branch(data, tmp_path, capsys):
    parent = build_model(specs_from_folder(data, list(TASKS)))
    save_checkpoint(parent, tmp_path / "parent", {"imgsz": 64})
    out = tmp_path / "parts-only"
    code, _, err = teelab_here(capsys, "train", "--data", str(data), "--out", str(out), "--imgsz", "64",
                               "--weights", str(tmp_path / "parent"), "--tasks", "parts",
                               "--freeze-backbone", "--epochs", "1", "--max-steps", "2", "--batch", "4",
                               "--workers", "0", "--threads", "1", "--no-parts-crops",
                               "--val-images", "1", "--lr", "1e-3")
    assert code == 0, err
    start, tuned = parent.state_dict(), load_checkpoint(out / "last")[0].state_dict()
    assert set(start) == set(tuned)
    changed = {k for k in start if not torch.equal(start[k], tuned[k])}
    assert changed and all(k.startswith("tasks.parts.") for k in changed), sorted(changed)[:5]
    assert not any(k.startswith(("backbone.", "tasks.state.", "tasks.layer.")) for k in changed)
    parts_weights = [k for k in start if k.startswith("tasks.parts.") and k.endswith("conv.weight")]
    assert sum(k in changed for k in parts_weights) > len(parts_weights) // 2


def test_freeze_backbone_without_weights_is_one_line(data, tmp_path, capsys):
    code, _, err = teelab_here(capsys, "train", "--data", str(data), "--out", str(tmp_path / "run"),
                               "--imgsz", "64", "--freeze-backbone", "--epochs", "1", "--workers", "0")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--freeze-backbone needs --weights" in lines[0], lines
    assert not (tmp_path / "run" / "last.json").exists()
