"""``teelab info``, ``bench`` and ``compose`` as a user runs them.

The Done-when ``info`` commands run as real subprocesses; the rest call the same entry
point in-process, which spares a torch import per case.
"""

import json

import pytest

from tests.conftest import run_teelab, teelab_here


@pytest.mark.parametrize("scale,params,gflops", [("n", 3_409_968, 12.6), ("s", 11_821_056, 42.6)])
def test_info_matches_yolov8_seg_published_size(scale, params, gflops):
    result = run_teelab("info", "--tasks", "coco:segment:80", "--head", "yolov8", "--scale", scale,
                        "--imgsz", "640", "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["params"] == params
    assert info["gflops"] == pytest.approx(gflops, rel=0.03)
    coco = info["tasks"]["coco"]
    assert info["backbone"]["params"] + coco["params"] == params
    assert coco["neck"]["params"] + coco["head"]["params"] == coco["params"]


def test_info_counts_the_backbone_once_and_lists_each_task(capsys):
    code, out, err = teelab_here(capsys, "info", "--tasks", "state,layer", "--imgsz", "320")
    assert code == 0, err
    lines = out.splitlines()
    assert sum(line.startswith("backbone") for line in lines) == 1
    assert any(line.startswith("state neck") for line in lines)
    assert any(line.startswith("layer head") for line in lines)


def test_bench_json_rows(capsys):
    code, out, err = teelab_here(capsys, "bench", "--tasks", "state,extra:detect:3", "--imgsz",
                                 "64", "--repeats", "1", "--warmup", "1", "--head", "yolov8",
                                 "--json")
    assert code == 0, err
    bench = json.loads(out)
    assert (bench["device"], bench["imgsz"], bench["batch"]) == ("cpu", 64, 1)
    (row,) = bench["rows"]
    assert row["tasks"] == ["state", "extra"]
    assert set(row) >= {"single_fps", "mtl_fps", "speedup", "predicted_speedup"}
    # The fusion part: torch eager, folded, as the Predictor runs it, and onnxruntime.
    fusion = bench["fusion"]
    for key in ("unfolded_ms", "folded_ms", "inference_ms", "onnx_ms"):
        assert fusion[key] > 0, (key, fusion)
    assert 0 < fusion["onnx_fraction"] and fusion["gflops"] > 0


@pytest.mark.parametrize("args,message", [
    (["info", "--tasks", "nope"], "unknown task 'nope'"),
    (["info", "--tasks", "a:blob:3"], "type must be one of"),
    (["bench", "--tasks", "state"], "at least two tasks"),
    (["bench", "--tasks", "state,layer", "--device", "cuda:0"], "--device cuda:0"),
    (["compose", "--from", "none", "--backbone-from", "none", "--out", "x"], "not found"),
])
def test_bad_input_is_one_clear_line(capsys, args, message):
    code, _, err = teelab_here(capsys, *args)
    assert code == 2
    assert err.startswith("teelab: error: ") and message in err and len(err.splitlines()) == 1


def test_compose_writes_a_checkpoint_of_all_tasks(capsys, tmp_path):
    import torch

    from model.checkpoint import load_checkpoint, save_checkpoint
    from model.net.build import build_single_task
    from model.net.tasks import TaskSpec

    torch.manual_seed(0)
    a = build_single_task(TaskSpec("state", "segment", ("x", "y")), "n", "yolov8")
    b = build_single_task(TaskSpec("parts", "segment", ("p",)), "n", "yolov8")
    save_checkpoint(a, tmp_path / "a", {"imgsz": 320})
    save_checkpoint(b, tmp_path / "b")
    code, out, err = teelab_here(capsys, "compose", "--from", tmp_path / "a", tmp_path / "b",
                                 "--backbone-from", tmp_path / "a", "--out", tmp_path / "ab",
                                 "--json")
    assert code == 0, err
    assert json.loads(out)["tasks"] == ["state", "parts"]
    model, meta = load_checkpoint(tmp_path / "ab")
    assert list(model.specs) == ["state", "parts"] and meta["imgsz"] == 320
    assert torch.equal(model.backbone.stem.conv.weight, a.backbone.stem.conv.weight)
    assert torch.equal(model.tasks["parts"].head.proto.cv3.conv.weight,
                       b.tasks["parts"].head.proto.cv3.conv.weight)


def test_compose_task_from_takes_one_branch_and_refuses_another_backbone(capsys, tmp_path):
    import copy

    import torch

    from model.checkpoint import load_checkpoint, save_checkpoint
    from model.net.build import build_model
    from model.net.state_crops import CropStateHead
    from model.net.tasks import TaskSpec
    from model.state_crops import feature_count

    torch.manual_seed(1)
    base = build_model([TaskSpec("state", "segment", ("x", "y")), TaskSpec("parts", "segment", ("p",))],
                       head="yolov8")
    base.state_crops = CropStateHead(in_features=feature_count(base.backbone.out_channels), classes=("x", "y"),
                                     hidden=4)
    tuned = copy.deepcopy(base)  # the parts branch retrained on base's own backbone
    with torch.no_grad():
        for value in tuned.tasks["parts"].parameters():
            value.add_(0.5)
    other = copy.deepcopy(tuned)  # ... and one whose backbone moved too
    with torch.no_grad():
        other.backbone.stem.conv.weight.add_(0.1)
    scored = {name: {"tasks": {task: {"segm": {"map50": rank / 10}} for task in ("state", "parts")}}
              for rank, name in enumerate(("base", "tuned", "other"), start=1)}
    for name, model in (("base", base), ("tuned", tuned), ("other", other)):
        save_checkpoint(model, tmp_path / name, {"imgsz": 320, "metrics": scored[name],
                                                 "state_crops_fit": {"seed": len(name)}})
    code, out, err = teelab_here(capsys, "compose", "--from", tmp_path / "base", "--backbone-from",
                                 tmp_path / "base", "--task-from", f"parts={tmp_path / 'tuned'}",
                                 "--out", tmp_path / "mixed")
    assert code == 0, err
    mixed, meta = load_checkpoint(tmp_path / "mixed")
    for key, value in mixed.state_dict().items():
        source = tuned if key.startswith("tasks.parts.") else base
        assert torch.equal(value, source.state_dict()[key]), key
    assert meta["data"]["task_from"] == {"parts": str(tmp_path / "tuned")}
    # The state head on crops (its weights checked above) and its record come with the backbone.
    assert mixed.state_crops is not None and meta["state_crops_fit"] == {"seed": len("base")}
    # Each task keeps the scores of the checkpoint its branch came from.
    assert meta["metrics"]["tasks"] == {"state": {"segm": {"map50": 0.1}}, "parts": {"segm": {"map50": 0.2}}}
    for given, message in ((f"parts={tmp_path / 'other'}", "its backbone is not the model's"),
                           (f"layer={tmp_path / 'tuned'}", "task layer"), ("parts", "must be TASK=CKPT")):
        code, _, err = teelab_here(capsys, "compose", "--from", tmp_path / "base", "--backbone-from",
                                   tmp_path / "base", "--task-from", given, "--out", tmp_path / "bad")
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("teelab: error:"), lines
        assert message in lines[0], lines
    assert not (tmp_path / "bad.json").exists()
