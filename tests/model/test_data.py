import pickle

import numpy as np
import pytest
import torch
from pycocotools import mask as mask_utils

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from model.data.augment import AugmentConfig, random_affine
from model.data.data_index import DataWarning, specs_from_folder
from model.data.datasets import MultiTaskDataset, PartsCropDataset, collate, make_loader
from model.data.label_geometry import clip_polygon, polygon_area
from model.net.tasks import TaskSpec
from tests.dataset_factory import LAYER, PARTS, STATE, make_dataset

SPECS = [TaskSpec("state", "segment", tuple(STATE)), TaskSpec("layer", "segment", tuple(LAYER)),
         TaskSpec("parts", "segment", tuple(PARTS))]
STRONG = AugmentConfig(degrees=20.0, scale=0.4, translate=0.2, fliplr=0.5)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    make_dataset(root, n=6, seed=1)
    return root


def _box_of_mask(mask: torch.Tensor, ratio: int = 4) -> np.ndarray:
    rows = np.flatnonzero(mask.numpy().any(axis=1))
    cols = np.flatnonzero(mask.numpy().any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.float32) * ratio


def test_batch_has_the_shared_format(folder):
    dataset = MultiTaskDataset(folder, SPECS, imgsz=128, split="all")
    batch = collate([dataset[0], dataset[1], dataset[2]])
    assert batch["images"].shape == (3, 3, 128, 128) and batch["images"].dtype == torch.float32
    assert 0.0 <= batch["images"].min() and batch["images"].max() <= 1.0
    for name in ("state", "layer", "parts"):
        task = batch["tasks"][name]
        m = len(task["cls"])
        assert task["labelled"].dtype == torch.bool and task["labelled"].tolist() == [True] * 3
        assert task["batch_idx"].dtype == torch.long and task["batch_idx"].shape == (m,)
        assert task["cls"].dtype == torch.long and task["boxes"].shape == (m, 4)
        assert task["masks"].shape == (m, 32, 32) and task["masks"].dtype == torch.uint8
        assert "keypoints" not in task
    assert batch["tasks"]["state"]["batch_idx"].tolist() == [0, 0, 1, 1, 2, 2]
    assert batch["tasks"]["parts"]["batch_idx"].tolist() == [0] * 4 + [1] * 4 + [2] * 4
    meta = batch["meta"][0]
    assert meta["orig_shape"] == (120, 160) and meta["ratio"] == pytest.approx(0.8) and meta["pad"] == (0, 16)
    # A layer instance carries the id of its state instance; parts name their garment.
    assert meta["ann_ids"]["layer"] == meta["ann_ids"]["state"]
    assert set(meta["garment_ids"]["parts"]) == set(meta["ann_ids"]["state"])


def test_plain_letterbox_boxes_are_exact(folder):
    doc = read_json(folder / "state.json")
    dataset = MultiTaskDataset(folder, SPECS, imgsz=128, split="all")
    sample = dataset[0]
    first = doc["annotations"][0]
    x, y, w, h = first["bbox"]
    expected = np.array([x, y, x + w, y + h]) * 0.8 + np.array([0, 16, 0, 16])
    np.testing.assert_allclose(sample["tasks"]["state"]["boxes"][0].numpy(), expected, atol=1e-4)
    assert sample["tasks"]["state"]["cls"][0].item() == first["category_id"] - 1


def test_missing_task_file_and_labelled_false_are_not_labelled(tmp_path):
    make_dataset(tmp_path, n=3, tasks=("state", "parts"), unlabelled={"parts": {1}})
    dataset = MultiTaskDataset(tmp_path, SPECS, imgsz=64, split="all")
    batch = collate([dataset[i] for i in range(3)])
    assert batch["tasks"]["layer"]["labelled"].tolist() == [False, False, False]
    assert batch["tasks"]["parts"]["labelled"].tolist() == [True, False, True]
    assert 1 not in batch["tasks"]["parts"]["batch_idx"].tolist()
    assert batch["tasks"]["state"]["labelled"].all()


def test_augmented_boxes_match_their_masks(folder):
    dataset = MultiTaskDataset(folder, SPECS, imgsz=128, split="all", augment=STRONG, seed=3)
    checked = 0
    for epoch in range(3):
        dataset.set_epoch(epoch)
        for i in range(len(dataset)):
            for task in dataset[i]["tasks"].values():
                for box, mask in zip(task["boxes"], task["masks"], strict=True):
                    assert mask.any()
                    # The mask is the box's shape at 1/4 resolution: equal within one mask pixel.
                    np.testing.assert_allclose(_box_of_mask(mask), box.numpy(), atol=4.0)
                    checked += 1
    assert checked > 100


def test_flip_mirrors_boxes_exactly(folder):
    flip_only = AugmentConfig(**{**AugmentConfig.off().__dict__, "fliplr": 1.0})
    plain = MultiTaskDataset(folder, SPECS, imgsz=128, split="all")[0]
    flipped = MultiTaskDataset(folder, SPECS, imgsz=128, split="all", augment=flip_only)[0]
    boxes = plain["tasks"]["state"]["boxes"].numpy()
    mirrored = np.stack([128 - boxes[:, 2], boxes[:, 1], 128 - boxes[:, 0], boxes[:, 3]], axis=1)
    np.testing.assert_allclose(flipped["tasks"]["state"]["boxes"].numpy(), mirrored, atol=1e-3)
    assert torch.equal(flipped["image"], plain["image"].flip(-1))


def test_same_seed_gives_the_same_batch_with_any_workers(folder):
    def first_batch(seed, workers):
        dataset = MultiTaskDataset(folder, SPECS, imgsz=64, split="all", augment=STRONG, seed=seed)
        return next(iter(make_loader(dataset, 3, shuffle=True, workers=workers, seed=seed)))

    a, b, c = first_batch(5, 0), first_batch(5, 2), first_batch(6, 0)
    assert torch.equal(a["images"], b["images"])
    assert torch.equal(a["tasks"]["parts"]["boxes"], b["tasks"]["parts"]["boxes"])
    assert torch.equal(a["tasks"]["state"]["masks"], b["tasks"]["state"]["masks"])
    assert not torch.equal(a["images"], c["images"])


def test_dataset_pickles_and_rebuilds_the_same_sample(folder):
    dataset = MultiTaskDataset(folder, SPECS, imgsz=64, split="all", augment=STRONG, seed=2)
    copy = pickle.loads(pickle.dumps(dataset))
    assert torch.equal(copy[1]["image"], dataset[1]["image"])


def test_mosaic_labels_all_four_pieces(folder):
    mosaic = AugmentConfig(mosaic=1.0, degrees=0.0, scale=0.0, translate=0.0)
    sample = MultiTaskDataset(folder, SPECS, imgsz=128, split="all", augment=mosaic, seed=0)[0]
    assert len(sample["meta"]["mosaic"]) == 4
    assert len(sample["tasks"]["state"]["cls"]) == 8
    for box, mask in zip(sample["tasks"]["state"]["boxes"], sample["tasks"]["state"]["masks"], strict=True):
        np.testing.assert_allclose(_box_of_mask(mask), box.numpy(), atol=4.0)


def test_corrupt_image_is_skipped_with_a_warning_naming_it(tmp_path):
    make_dataset(tmp_path, n=4)
    (tmp_path / "images" / "img_001.png").write_bytes(b"this is not an image at all")
    with pytest.warns(DataWarning, match="img_001.png"):
        dataset = MultiTaskDataset(tmp_path, SPECS, imgsz=64, split="all")
    assert [r.file_name for r in dataset.records] == ["img_000.png", "img_002.png", "img_003.png"]
    # A file whose header looks right but whose body is broken only fails at load time.
    good = (tmp_path / "images" / "img_002.png").read_bytes()
    (tmp_path / "images" / "img_002.png").write_bytes(good[:40])
    with pytest.warns(DataWarning, match="img_002.png"):
        sample = dataset[1]
    assert sample["meta"]["file_name"] == "img_003.png"
    batch = collate([dataset[i] for i in range(len(dataset))])
    assert batch["images"].shape[0] == 3


def test_rle_segmentation_gives_the_polygon_mask(tmp_path):
    docs = make_dataset(tmp_path, n=1, tasks=("state",))
    plain = MultiTaskDataset(tmp_path, SPECS[:1], imgsz=128, split="all")[0]
    doc = docs["state"]
    for i, ann in enumerate(doc["annotations"]):
        rle = mask_utils.merge(mask_utils.frPyObjects(ann["segmentation"], 120, 160))
        if i == 0:  # compressed, counts as text
            ann["segmentation"] = {"size": rle["size"], "counts": rle["counts"].decode("ascii")}
        else:  # uncompressed counts
            full = mask_utils.decode(rle)
            ann["segmentation"] = {"size": [120, 160], "counts": _uncompressed_counts(full)}
    write_json_atomic(tmp_path / "state.json", doc)
    from_rle = MultiTaskDataset(tmp_path, SPECS[:1], imgsz=128, split="all")[0]
    np.testing.assert_allclose(from_rle["tasks"]["state"]["boxes"].numpy(),
                               plain["tasks"]["state"]["boxes"].numpy(), atol=1.5)
    a, b = from_rle["tasks"]["state"]["masks"].bool(), plain["tasks"]["state"]["masks"].bool()
    assert (a & b).sum() / (a | b).sum() > 0.85


def _uncompressed_counts(mask: np.ndarray) -> list[int]:
    flat = mask.flatten(order="F")
    changes = np.flatnonzero(np.diff(np.concatenate([[0], flat, [1 - flat[-1]]])))
    return np.diff(np.concatenate([[0], changes])).tolist()


def test_parts_crops_show_one_garment_each(folder):
    dataset = PartsCropDataset(folder, SPECS, imgsz=96, split="all")
    assert len(dataset) == 12  # 6 images x 2 garments
    batch = collate([dataset[i] for i in range(4)])
    assert batch["tasks"]["parts"]["labelled"].all()
    assert not batch["tasks"]["state"]["labelled"].any() and len(batch["tasks"]["state"]["cls"]) == 0
    assert batch["tasks"]["parts"]["batch_idx"].tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    for meta in batch["meta"]:
        assert set(meta["garment_ids"]["parts"]) == {meta["garment_id"]}
    # Parts of the cropped garment fill most of the input: learned at a useful size.
    task = batch["tasks"]["parts"]
    for i in range(4):
        boxes = task["boxes"][task["batch_idx"] == i]
        extent = torch.cat([boxes[:, 2:].max(0).values - boxes[:, :2].min(0).values])
        assert extent.max() > 0.7 * 96


def test_pose_without_flip_index_never_flips():
    rng = np.random.default_rng(0)
    config = AugmentConfig(fliplr=1.0)
    assert not any(random_affine(rng, config, 64, allow_flip=False)[1] for _ in range(20))
    assert all(random_affine(rng, config, 64, allow_flip=True)[1] for _ in range(20))


def test_clip_polygon_keeps_the_inside_area():
    square = np.array([[-10, -10], [10, -10], [10, 10], [-10, 10]], np.float32)
    clipped = clip_polygon(square, 64)
    assert polygon_area(clipped) == pytest.approx(100.0)
    assert clipped.min() >= 0 and len(clip_polygon(square - 50, 64)) == 0


def test_specs_and_bad_folders(tmp_path):
    with pytest.raises(TeelabError, match="no images/"):
        MultiTaskDataset(tmp_path, SPECS, imgsz=64)
    make_dataset(tmp_path, n=1)
    specs = {s.name: s for s in specs_from_folder(tmp_path)}
    assert specs["state"].classes == tuple(STATE) and specs["parts"].type == "segment"
    with pytest.raises(TeelabError, match="multiple of 32"):
        MultiTaskDataset(tmp_path, SPECS, imgsz=100)
    wrong = [TaskSpec("state", "segment", ("a", "b"))]
    with pytest.raises(TeelabError, match="not a class of task state"):
        MultiTaskDataset(tmp_path, wrong, imgsz=64)
