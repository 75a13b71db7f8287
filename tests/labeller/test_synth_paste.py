"""Copy-paste mode and the ``teelab synth`` command line."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as coco_mask
from pycocotools.coco import COCO

from common.errors import TeelabError
from labeller.synthetic import PastePool, generate_dataset
from labeller.synthetic.polygons import mask_polygons

CC0 = Path("/work/shared/data/cc0-tshirts/images")  # real photos, CC0 (see the README beside them)
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


def _grabcut(image: np.ndarray) -> np.ndarray:
    """A rough foreground mask of a photo of one shirt: GrabCut from a centred box."""
    h, w = image.shape[:2]
    mask = np.zeros((h, w), np.uint8)
    bg, fg = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.grabCut(image, mask, (w // 10, h // 12, w * 8 // 10, h * 10 // 12), bg, fg, 3, cv2.GC_INIT_WITH_RECT)
    shirt = np.isin(mask, (cv2.GC_FGD, cv2.GC_PR_FGD)).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(shirt)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == biggest


@pytest.fixture(scope="module")
def real_dataset(tmp_path_factory) -> Path:
    """Three CC0 photos labelled `flat`/`top` with GrabCut masks, as a dataset folder."""
    root = tmp_path_factory.mktemp("real") / "ds"
    (root / "images").mkdir(parents=True)
    images, state, layer = [], [], []
    for i, path in enumerate(sorted(CC0.glob("*.jpg"))[:3]):
        photo = cv2.imread(str(path))
        photo = cv2.resize(photo, (200, int(200 * photo.shape[0] / photo.shape[1])), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(root / "images" / path.name), photo)
        mask = _grabcut(photo)
        assert mask.sum() > 2000
        h, w = mask.shape
        images.append({"id": i + 1, "file_name": path.name, "width": w, "height": h})
        ann = {"id": i + 1, "image_id": i + 1, "segmentation": mask_polygons(mask), "area": float(mask.sum()),
               "bbox": [0.0, 0.0, float(w), float(h)], "iscrowd": 0}
        state.append({**ann, "category_id": 1})
        layer.append({**ann, "category_id": 1})
    cats = {"state": ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"], "layer": ["top", "occluded"]}
    for task, anns in (("state", state), ("layer", layer)):
        doc = {"images": images, "annotations": anns,
               "categories": [{"id": k + 1, "name": n} for k, n in enumerate(cats[task])]}
        (root / f"{task}.json").write_text(json.dumps(doc))
    return root


def _coverage_failures(scene) -> list[str]:
    """Layer labels against the amodal masks, exactly."""
    layout, failures = scene.layout, []
    amodal = [layout.amodal(i) for i in range(len(layout.placed))]
    for i, garment in enumerate(scene.garments):
        later = np.zeros(layout.shape, bool)
        for mask in amodal[i + 1:]:
            later |= mask
        covered = (amodal[i] & later).any()
        if covered != (garment.layer == "occluded"):
            failures.append(f"garment {i}: {garment.layer} but covered={covered}")
    return failures


def test_pasted_real_garments_get_exact_layers_and_no_parts(real_dataset, tmp_path):
    pool = PastePool.from_path(real_dataset)
    assert len(pool.cutouts) == 3 and not pool.refused
    failures, layers = [], set()

    def check(index, scene):
        failures.extend(_coverage_failures(scene))
        layers.update(g.layer for g in scene.garments)

    out = tmp_path / "pasted"
    report = generate_dataset(out, 8, seed=2, imgsz=256, scenes=["pile", "side-view"], maker=pool, on_scene=check)
    assert report.written == 8 and failures == []
    assert layers == {"top", "occluded"}
    state = json.loads((out / "state.json").read_text())
    parts = json.loads((out / "parts.json").read_text())
    garments = [a for a in state["annotations"] if a["category_id"] != 7]
    assert garments and all(a["category_id"] == 1 and a["source"].startswith("paste:") for a in garments)
    assert all(img["labelled"] is False for img in parts["images"]) and parts["annotations"] == []
    for task in ("state", "layer", "parts"):
        with contextlib.redirect_stdout(io.StringIO()):
            assert len(COCO(str(out / f"{task}.json")).getImgIds()) == 8


def test_pasting_from_a_synthetic_dataset_keeps_its_parts(tmp_path):
    source = tmp_path / "source"
    generate_dataset(source, 6, seed=4, imgsz=256, scenes=["single", "pile"])
    pool = PastePool.from_path(source)
    assert any(r["reason"].startswith("occluded") for r in pool.refused)
    out = tmp_path / "pasted"
    generate_dataset(out, 4, seed=1, imgsz=256, scenes=["pile"], maker=pool)
    state = json.loads((out / "state.json").read_text())
    parts = json.loads((out / "parts.json").read_text())
    assert parts["annotations"] and not any(img.get("labelled") is False for img in parts["images"])
    garments = {a["id"]: a for a in state["annotations"]}
    for ann in parts["annotations"]:
        img = next(i for i in parts["images"] if i["id"] == ann["image_id"])
        h, w = img["height"], img["width"]
        part = coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(ann["segmentation"], h, w)))
        seg = garments[ann["garment_id"]]["segmentation"]
        garment = coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(seg, h, w)))
        assert not (part & (1 - cv2.dilate(garment, np.ones((3, 3), np.uint8)))).any()


def test_paste_refuses_a_workspace_and_a_folder_without_labels(tmp_path):
    workspace = tmp_path / "ws"
    workspace.mkdir()
    (workspace / "teelab.db").write_bytes(b"")
    with pytest.raises(TeelabError, match="workspace is not supported yet"):
        PastePool.from_path(workspace)
    with pytest.raises(TeelabError, match="no task file"):
        PastePool.from_path(CC0.parent)


def test_cli_writes_counts_as_json_and_a_preview(teelab, tmp_path):
    out, sheet = tmp_path / "ds", tmp_path / "sheet.png"
    result = teelab("synth", out, "--n", "7", "--imgsz", "128", "--seed", "3", "--json", "--preview", sheet)
    assert result.returncode == 0, result.stderr
    counts = json.loads(result.stdout)
    assert counts["written"] == 7 and counts["skipped"] == 0 and counts["refused"] == 0
    state = json.loads((out / "state.json").read_text())
    assert counts["annotations"]["state"] == len(state["annotations"])
    assert len(list((out / "images").glob("*.jpg"))) == 7
    image = cv2.imread(str(sheet))
    assert image is not None and image.shape[1] == 6 * 240 and counts["preview_images"] == 7
    assert "synth" in result.stderr  # the progress bar


def test_cli_refuses_a_non_empty_folder_unless_forced(teelab, tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    keep = out / "notes.txt"
    keep.write_text("mine")
    refused = teelab("synth", out, "--n", "2", "--imgsz", "64")
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [f"teelab: error: {out}: folder is not empty; pass --force to write into it"]
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"] and keep.read_text() == "mine"
    forced = teelab("synth", out, "--n", "2", "--imgsz", "64", "--force", "--scenes", "pile")
    assert forced.returncode == 0, forced.stderr
    assert (out / "state.json").is_file() and keep.read_text() == "mine"


@pytest.mark.parametrize("args, message", [
    (["--scenes", "single,heap"], "unknown scene kind(s) heap"),
    (["--paste-from", "{tmp}/nowhere"], "no such dataset folder"),
    (["--imgsz", "100"], "must be a multiple of 32"),
])
def test_cli_bad_input_is_one_clear_line(teelab, tmp_path, args, message):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    result = teelab("synth", tmp_path / "out", "--n", "2", *args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("teelab: error: ") and message in lines[0]
    assert not (tmp_path / "out").exists()


def test_cli_gives_the_same_bytes_in_another_process(teelab, tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    for folder, hashseed in ((first, "1"), (second, "2")):
        result = teelab("synth", folder, "--n", "6", "--imgsz", "96", "--seed", "8",
                        env={"PYTHONHASHSEED": hashseed})
        assert result.returncode == 0, result.stderr
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert len(files) == 6 + 4  # the images, state, layer, parts and grasp files
    assert all((first / f).read_bytes() == (second / f).read_bytes() for f in files)
