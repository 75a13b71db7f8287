"""Training and validation samples from a dataset folder, and the batch they collate into.

- :class:`MultiTaskDataset`: one sample per image, every task asked for.
- :class:`PartsCropDataset`: the seed paper's "cropped" mode. One sample per garment: the
  image cropped around it (with a margin) so that its parts are learned at a useful size.
  Only the parts task is labelled in these samples, and only that garment's parts count.
- :func:`collate` stacks samples into the batch of the shared interface::

    {"images": float (B, 3, S, S) RGB 0..1,
     "tasks": {name: {"labelled": bool (B,), "batch_idx": long (M,), "cls": long (M,),
                      "boxes": float (M, 4) xyxy input px,
                      "ann_id": long (M,), "piece": long (M,),  # annotation id, mosaic piece
                      "masks": uint8 (M, S/4, S/4)   # segment tasks
                      "keypoints": float (M, K, 3)}}, # pose tasks
     "meta": [{"file_name", "image_id", "orig_shape": (h, w), "ratio", "pad", ...}]}

Randomness comes from ``numpy.random.default_rng((seed, epoch, index))``: the same seed
gives the same batch with any number of workers. Call :meth:`set_epoch` before each
epoch's ``iter(loader)`` (workers copy the dataset when the iterator starts, so do not
use ``persistent_workers``).
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from common.errors import TeelabError
from model.data.augment import (
    AugmentConfig,
    compose,
    hsv_jitter,
    random_affine,
    scale_shift,
    warp_image,
)
from model.data.crop_window import CROP_MARGIN, crop_window
from model.data.data_index import IndexedImage, garment_boxes, index_dataset, warn_skipped
from model.data.label_geometry import place_labels
from model.data.letterbox import PAD_VALUE, letterbox_bgr
from model.net.tasks import TaskSpec

MASK_RATIO = 4


@dataclass(frozen=True)
class View:
    """What one sample shows: an image, or a crop of it (x0, y0, x1, y1) around one garment."""

    record: int
    crop: tuple[int, int, int, int] | None = None
    garment_id: int | None = None


class _SampleDataset(Dataset):
    """Shared sample builder; subclasses only decide the list of views."""

    # The one task a cropped view is labelled for (None: views are never cropped).
    parts_task: str | None = None

    def __init__(self, records: list[IndexedImage], views: list[View], specs: list[TaskSpec],
                 imgsz: int, augment: AugmentConfig | None, seed: int) -> None:
        if imgsz % 32:
            raise TeelabError(f"imgsz must be a multiple of 32, got {imgsz}")
        self.records, self.views, self.specs = records, views, list(specs)
        self.imgsz, self.seed, self.epoch = imgsz, seed, 0
        self.augment = augment or AugmentConfig.off()
        self._unreadable: set[int] = set()
        # A pose task without a flip index cannot be mirrored: which keypoint is "left"?
        self._flip_ok = all(s.type != "pose" or s.extra.get("flip_index") for s in self.specs)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.views)

    def __getitem__(self, index: int) -> dict:
        for step in range(len(self.views)):
            candidate = (index + step) % len(self.views)
            if self.views[candidate].record in self._unreadable:
                continue
            rng = np.random.default_rng((self.seed, self.epoch, candidate))
            sample = self._build(candidate, rng)
            if sample is not None:
                return sample
        raise TeelabError("no image of the dataset could be read")

    def _read(self, record_index: int) -> np.ndarray | None:
        record = self.records[record_index]
        image = cv2.imread(record.path, cv2.IMREAD_COLOR)
        problem = None
        if image is None:
            problem = "cannot be decoded"
        elif record.height and record.width and image.shape[:2] != (record.height, record.width):
            problem = (f"is {image.shape[1]}x{image.shape[0]} but its labels say "
                       f"{record.width}x{record.height}")
        if problem:
            self._unreadable.add(record_index)
            warn_skipped(record.path, problem)
            return None
        return image

    def _place(self, view: View, cell: int, offset: tuple[int, int], canvas: np.ndarray):
        """Letterboxes one view into a ``cell`` square of ``canvas`` at ``offset``.

        Returns the matrix from original pixels to canvas pixels, and the letterbox ratio
        and pad, or None when the image cannot be read.
        """
        image = self._read(view.record)
        if image is None:
            return None
        x0, y0 = 0, 0
        if view.crop is not None:
            x0, y0, x1, y1 = view.crop
            image = image[y0:y1, x0:x1]
        boxed, ratio, (pad_x, pad_y) = letterbox_bgr(image, cell)
        canvas[offset[1]:offset[1] + cell, offset[0]:offset[0] + cell] = boxed
        shift_x, shift_y = pad_x + offset[0], pad_y + offset[1]
        return scale_shift(ratio, shift_x - ratio * x0, shift_y - ratio * y0), ratio, (shift_x, shift_y)

    def _build(self, index: int, rng: np.random.Generator) -> dict | None:
        size, config = self.imgsz, self.augment
        views = [self.views[index]]
        use_mosaic = config.mosaic > 0 and rng.random() < config.mosaic and views[0].crop is None
        if use_mosaic:
            views += [self.views[i] for i in rng.integers(0, len(self.views), size=3)]
        cell = size // 2 if use_mosaic else size
        offsets = [(0, 0), (cell, 0), (0, cell), (cell, cell)]
        canvas = np.full((size, size, 3), PAD_VALUE, dtype=np.uint8)
        placed = []
        for view, offset in zip(views, offsets, strict=False):
            result = self._place(view, cell, offset, canvas)
            if result is None:
                return None
            placed.append(result)
        affine, flipped = np.eye(2, 3), False
        if not config.is_off:
            affine, flipped = random_affine(rng, config, size, allow_flip=self._flip_ok)
            # Jittered after the warp, grey border included, as the pad is part of the input.
            canvas = hsv_jitter(warp_image(canvas, affine, size), rng, config)
        tasks = {spec.name: self._task_targets(spec, views, [compose(affine, p[0]) for p in placed], flipped)
                 for spec in self.specs}
        first = self.records[views[0].record]
        matrix, ratio, pad = placed[0]
        meta = {"file_name": first.file_name, "image_id": first.image_id,
                "orig_shape": (first.height, first.width), "ratio": ratio, "pad": pad,
                "matrix": compose(affine, matrix).tolist(),
                "ann_ids": {name: t.pop("ann_ids") for name, t in tasks.items()},
                "garment_ids": {name: t.pop("garment_ids") for name, t in tasks.items()}}
        if views[0].crop is not None:
            meta["crop"], meta["garment_id"] = views[0].crop, views[0].garment_id
        if use_mosaic:
            meta["mosaic"] = [self.records[v.record].file_name for v in views]
        rgb = np.ascontiguousarray(canvas[:, :, ::-1].transpose(2, 0, 1))
        return {"image": torch.from_numpy(rgb), "tasks": tasks, "meta": meta}

    def _labels_of(self, view: View, task: str):
        """``(labelled, labels)`` of one task in one view; crops only label their garment's parts."""
        record = self.records[view.record]
        if view.crop is None:
            return record.labelled[task], record.labels[task]
        if task != self.parts_task:
            return False, []
        return record.labelled[task], [lab for lab in record.labels[task] if lab.garment_id == view.garment_id]

    def _task_targets(self, spec: TaskSpec, views: list[View], matrices: list[np.ndarray],
                      flipped: bool) -> dict:
        labelled, parts = True, []
        num_kpts = spec.kpt_shape[0] if spec.type == "pose" else 0
        for view, matrix in zip(views, matrices, strict=True):
            view_labelled, labels = self._labels_of(view, spec.name)
            # A mosaic is labelled for a task only where all four pieces are.
            labelled = labelled and view_labelled
            parts.append(place_labels(labels, matrix, self.imgsz, MASK_RATIO,
                                      want_masks=spec.type == "segment", num_keypoints=num_kpts,
                                      min_visible=self.augment.min_visible))
        out = {"labelled": labelled,
               "cls": torch.from_numpy(np.concatenate([p.cls for p in parts])),
               "boxes": torch.from_numpy(np.concatenate([p.boxes for p in parts])),
               "ann_ids": [i for p in parts for i in p.ann_ids],
               "garment_ids": [g for p in parts for g in p.garment_ids],
               # Which annotation of which mosaic piece each instance is: the key that
               # pairs a garment's state and layer instances (DESIGN 3: same ``id``).
               "ann_id": torch.tensor([i for p in parts for i in p.ann_ids], dtype=torch.long),
               "piece": torch.tensor([k for k, p in enumerate(parts) for _ in p.ann_ids],
                                     dtype=torch.long)}
        if spec.type == "segment":
            out["masks"] = torch.from_numpy(np.concatenate([p.masks for p in parts]))
        if num_kpts:
            kpts = np.concatenate([p.keypoints for p in parts])
            if flipped:
                kpts = kpts[:, list(spec.extra["flip_index"])]
            out["keypoints"] = torch.from_numpy(kpts)
        return out


class MultiTaskDataset(_SampleDataset):
    """One sample per readable image of ``split`` in ``folder``, for the tasks in ``specs``.

    ``augment=None`` gives the plain letterbox (validation). Samples are dicts with
    ``image`` uint8 (3, S, S) RGB, ``tasks`` and ``meta``; batch them with :func:`collate`.
    """

    def __init__(self, folder: Path | str, specs: list[TaskSpec], imgsz: int = 640,
                 split: str | None = "train", augment: AugmentConfig | None = None,
                 seed: int = 0) -> None:
        records = index_dataset(Path(folder), specs, split)
        super().__init__(records, [View(i) for i in range(len(records))], specs, imgsz, augment, seed)


class PartsCropDataset(_SampleDataset):
    """The paper's cropped mode: one sample per garment of ``garment_task``, cropped with
    ``margin`` (a fraction of the garment's box on each side), labelled for ``parts_task`` only.

    Garments whose class is in ``exclude_classes`` (the table) and images not labelled for
    parts give no crops. Other tasks of ``specs`` are present but labelled False, so the
    batches mix freely with :class:`MultiTaskDataset` ones (``ConcatDataset``).
    """

    def __init__(self, folder: Path | str, specs: list[TaskSpec], imgsz: int = 640,
                 split: str | None = "train", augment: AugmentConfig | None = None, seed: int = 0,
                 parts_task: str = "parts", garment_task: str = "state", margin: float = CROP_MARGIN,
                 exclude_classes: tuple[str, ...] = ("table",)) -> None:
        if parts_task not in {s.name for s in specs}:
            raise TeelabError(f"cropped parts mode needs the task {parts_task!r} among the tasks")
        self.parts_task = parts_task
        records = index_dataset(Path(folder), specs, split)
        garments = garment_boxes(Path(folder), garment_task, records, exclude_classes)
        views = []
        for i, record in enumerate(records):
            if not record.labelled[parts_task]:
                continue
            for garment_id, box in garments.get(record.file_name, []):
                crop = crop_window(box, margin, record.width, record.height)
                if crop is not None:
                    views.append(View(i, crop, garment_id))
        super().__init__(records, views, specs, imgsz, augment, seed)


def collate(samples: list[dict]) -> dict:
    """Stacks samples into the training batch (see the module docstring for shapes)."""
    images = torch.stack([s["image"] for s in samples]).float().div_(255.0)
    tasks = {}
    for name, first in samples[0]["tasks"].items():
        per_image = [s["tasks"][name] for s in samples]
        counts = torch.tensor([len(t["cls"]) for t in per_image], dtype=torch.long)
        task = {"labelled": torch.tensor([bool(t["labelled"]) for t in per_image], dtype=torch.bool),
                "batch_idx": torch.repeat_interleave(torch.arange(len(samples)), counts),
                "cls": torch.cat([t["cls"] for t in per_image]).long(),
                "boxes": torch.cat([t["boxes"] for t in per_image]).float()}
        for key in ("masks", "keypoints", "ann_id", "piece"):
            if key in first:
                task[key] = torch.cat([t[key] for t in per_image])
        tasks[name] = task
    return {"images": images, "tasks": tasks, "meta": [s["meta"] for s in samples]}


def seed_worker(worker_id: int) -> None:
    """Seeds the global RNGs of a loader worker from torch's per-worker seed.

    Also keeps OpenCV to one thread: the workers are the parallelism, and OpenCV's own
    pool on top of them only oversubscribes the cores.
    """
    cv2.setNumThreads(1)
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


def make_loader(dataset: Dataset, batch_size: int, shuffle: bool = True, workers: int = 0,
                seed: int = 0, sampler: Sampler | None = None, drop_last: bool = False) -> DataLoader:
    """A plain ``torch.utils.data.DataLoader`` with :func:`collate` and seeded shuffling.

    Pass a ``DistributedSampler`` as ``sampler`` under DDP (``shuffle`` is then ignored).
    """
    generator = torch.Generator()
    generator.manual_seed(seed)
    # Workers are spawned, not forked: a fork taken after torch's OpenMP pool has started
    # can deadlock in the child (seen in the test suite), and spawn costs only start-up.
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle if sampler is None else False,
                      sampler=sampler, num_workers=workers, collate_fn=collate,
                      worker_init_fn=seed_worker, generator=generator, drop_last=drop_last,
                      multiprocessing_context="spawn" if workers > 0 else None)
