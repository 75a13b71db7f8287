"""Run a multi-task model on BGR images and get instances in original pixels."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np
import torch
from pycocotools import mask as mask_utils
from tqdm import tqdm

from common.errors import TeelabError
from model.data.letterbox import boxes_to_original, letterbox, points_to_original
from model.flip_views import merge_outputs
from model.mask_crops import MaskCrop, largest_outline
from model.net.fuse import inference_input, inference_model
from model.net.tasks import TaskSpec
from model.parts_crops import CROP_MARGIN, crop_window, garments_to_crop, merge_views, to_image
from model.postprocess import (
    Detections,
    box_mask_crops,
    decode_mask_crops,
    detections_at,
    select_detections,
)
from model.state_crops import pooled_features, relabel, shape_features


class Instance:
    """One predicted instance of one task, in the original image's pixels.

    ``box`` (x1, y1, x2, y2); ``polygon`` (P, 2) float32: the mask's largest outline for
    segment tasks (empty if the mask came out empty), the box's corners otherwise;
    ``mask`` (h, w) bool (the filled box for detect and pose tasks); ``rle`` the mask as
    compressed COCO RLE; ``keypoints`` (K, 3) x, y, visibility in 0..1, pose tasks only;
    ``margin`` the best class score less the second best (None where unknown);
    ``mask_quality`` how sure the mask's pixels are, 0..1 (see :class:`MaskCrop`).

    The Predictor gives the mask as its box's window (``crop``); the full mask, the RLE
    and the polygon are made from it the first time they are read, so that a caller who
    wants only the RLE (scoring, ``teelab predict``) never pays for the others.
    """

    __slots__ = ("class_id", "class_name", "score", "box", "keypoints", "margin", "_polygon",
                 "_mask", "_crop")

    def __init__(self, class_id: int, class_name: str, score: float,
                 box: tuple[float, float, float, float], polygon: np.ndarray | None = None,
                 mask: np.ndarray | None = None, keypoints: np.ndarray | None = None,
                 crop: MaskCrop | None = None, margin: float | None = None) -> None:
        if mask is None and crop is None:
            raise ValueError("an Instance needs a mask or a crop")
        self.class_id, self.class_name, self.score, self.box = class_id, class_name, score, box
        self.keypoints, self.margin = keypoints, margin
        self._polygon, self._mask, self._crop = polygon, mask, crop

    @property
    def mask_crop(self) -> MaskCrop:
        """The mask as its box's window (made from the full mask where none was given)."""
        if self._crop is None:
            self._crop = MaskCrop(self._mask, 0, 0, tuple(self._mask.shape))
        return self._crop

    @property
    def mask_quality(self) -> float:
        return self._crop.quality if self._crop is not None else 1.0

    @property
    def polygon(self) -> np.ndarray:
        if self._polygon is None:
            self._polygon = self._crop.polygon() if self._crop is not None else largest_outline(self._mask)
        return self._polygon

    @property
    def mask(self) -> np.ndarray:
        if self._mask is None:
            self._mask = self._crop.full()
        return self._mask

    @property
    def rle(self) -> dict:
        if self._crop is not None:
            return self._crop.rle()
        return mask_utils.encode(np.asfortranarray(self._mask, dtype=np.uint8))

    def __repr__(self) -> str:
        return (f"Instance({self.class_name!r}, score={self.score:.3f}, "
                f"box={tuple(round(v, 1) for v in self.box)})")


# Review predictions also count the detections between this score and ``conf``.
LOW_CONF = 0.05
# In the cropped parts mode, the task cropped around and the task found in the crops.
GARMENT_TASK, PARTS_TASK = "state", "parts"


@dataclass
class ReviewPrediction:
    """What pre-annotation needs of one image: the instances (as :meth:`Predictor.predict`
    gives them), the backbone's features pooled over the image (P3, P4 and P5 averaged over
    their pixels, side by side), and per task the detections scoring from ``LOW_CONF`` up
    to the Predictor's ``conf``, which were left out."""

    instances: dict[str, list[Instance]]
    pooled: np.ndarray | None = None
    low_confidence: dict[str, int] = field(default_factory=dict)


def _subset(detections: Detections, keep: torch.Tensor) -> Detections:
    values = {f.name: getattr(detections, f.name) for f in fields(detections)}
    return Detections(**{k: v[keep] if v is not None else None for k, v in values.items()})


def _as_bgr(image: np.ndarray, index: int) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise TeelabError(f"image {index}: expected a uint8 BGR array (h, w, 3), got "
                          f"{type(image).__name__} {getattr(image, 'shape', '')}")
    if image.ndim == 2 or image.shape[2] == 1:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.shape[2] != 3 or min(image.shape[:2]) < 1:
        raise TeelabError(f"image {index}: expected (h, w, 3), got shape {image.shape}")
    return image


class Predictor:
    """Letterboxes, batches, runs the model under inference mode and post-processes.

    ``checkpoint_or_model``: a checkpoint path (NAME, NAME.json or NAME.safetensors), an
    exported ``NAME.onnx`` (run by onnxruntime, see :mod:`model.onnx_network`) or a model
    with ``.specs``. ``imgsz`` defaults to the checkpoint's :func:`~model.checkpoint.inference_size`,
    then the model's ``imgsz``, then 640.
    ``shared_shapes``: tasks on one shared-geometry branch take their first task's kept
    anchors (the default; see :meth:`_select`); False runs each task's own NMS, as with
    separate branches, for comparison.
    ``parts_crops``: also find ``parts`` on a crop of each ``state`` garment, letterboxed to
    this size (the seed paper's cropped mode, :mod:`model.parts_crops`), and merge them with
    the whole image's; 0 turns it off; None (the default) takes the checkpoint's
    ``parts_crops_imgsz``.
    ``flip``: also run the mirror image and average the two views before NMS
    (:mod:`model.flip_views`; twice the whole-image forward passes, parts crops run once);
    None (the default) takes the checkpoint's ``predict_flip``.
    ``state_crops``: read each garment's state again from its crop, where the model has a
    state head on crops (:mod:`model.state_crops`); None (the default) and True: where it has
    one; False: the whole image's state.
    """

    def __init__(self, checkpoint_or_model: str | Path | torch.nn.Module, device: str = "cpu",
                 imgsz: int | None = None, conf: float = 0.25, iou: float | None = None,
                 max_det: int = 300, batch_size: int = 8, agnostic: bool = False,
                 shared_shapes: bool = True, parts_crops: int | None = None,
                 flip: bool | None = None, state_crops: bool | None = None) -> None:
        meta: dict = {}
        given = isinstance(checkpoint_or_model, torch.nn.Module)
        onnx = not given and Path(checkpoint_or_model).suffix == ".onnx"
        if given:
            model = checkpoint_or_model
        elif onnx:
            from model.onnx_network import OnnxNetwork
            model = OnnxNetwork(checkpoint_or_model, device)
            meta = model.meta
        else:
            from model.checkpoint import load_checkpoint
            model, meta = load_checkpoint(checkpoint_or_model)
        from model.checkpoint import inference_flip, inference_iou, inference_size
        # An ONNX graph has the one size it was exported at.
        default = inference_size(meta) if meta and not onnx else getattr(model, "imgsz", None)
        self.imgsz = int(imgsz or default or 640)
        if self.imgsz % 32:
            raise TeelabError(f"imgsz must be a multiple of 32, got {self.imgsz}")
        if onnx and self.imgsz != model.imgsz:
            raise TeelabError(f"{checkpoint_or_model} was exported at {model.imgsz} px; "
                              f"it cannot run at {self.imgsz}")
        self.device = torch.device(device)
        # A model handed in (e.g. by the training loop's validation) is folded as a copy;
        # an ONNX graph was folded when it was exported.
        self.model = model if onnx else inference_model(model, self.device, in_place=not given)
        self.specs: dict[str, TaskSpec] = dict(model.specs)
        self.meta = meta
        # The NMS IoU: as asked, else the checkpoint's (chosen on a tuning set), else 0.7.
        self.conf, self.iou, self.max_det = conf, inference_iou(meta) if iou is None else iou, max_det
        self.batch_size, self.agnostic = batch_size, agnostic
        groups = getattr(model, "shared_geometry", []) if shared_shapes else []
        self.follows = {task: group[0] for group in groups for task in group[1:]}
        self.parts_crops = self._crop_size(parts_crops)
        self.flip = inference_flip(meta) if flip is None else bool(flip)
        head = getattr(self.model, "state_crops", None)
        if state_crops and head is None:
            raise TeelabError("state crops: this model has no state head on crops "
                              "(python -m model.train.state_crops adds one)")
        usable = head is not None and state_crops is not False and GARMENT_TASK in self.specs
        self.state_head = head if usable else None

    def _crop_size(self, asked: int | None) -> int:
        """The cropped parts mode's input size, 0 where it is off or cannot apply."""
        from model.checkpoint import parts_crop_size

        size = parts_crop_size(self.meta) if asked is None else int(asked)
        if size and size % 32:
            raise TeelabError(f"parts crops: the size must be a multiple of 32, got {size}")
        tasks_fit = all(self.specs.get(t) is not None and self.specs[t].type == "segment"
                        for t in (GARMENT_TASK, PARTS_TASK))
        # Parts on a shared-geometry branch take their shapes from another task's anchors.
        shared = PARTS_TASK in self.follows or PARTS_TASK in self.follows.values()
        if size and asked and (not tasks_fit or shared):
            raise TeelabError(f"parts crops need segment tasks {GARMENT_TASK} and {PARTS_TASK}, "
                              f"{PARTS_TASK} on its own branch; the model has {', '.join(self.specs)}")
        fixed = getattr(self.model, "session", None) is not None  # an ONNX graph: one input size
        if size and fixed and size != self.imgsz:
            if asked:
                raise TeelabError(f"parts crops at {size} px: this ONNX graph runs at {self.imgsz} px only")
            return 0
        return size if size and tasks_fit and not shared else 0

    def predict(self, images: np.ndarray | list[np.ndarray], tasks: list[str] | None = None,
                progress: bool = False) -> list[dict[str, list[Instance]]]:
        """One BGR image (h, w, 3) or a list of them -> per image, task -> instances (best first)."""
        return [p.instances for p in self._predict_all(images, tasks, progress, review=False)]

    def predict_for_review(self, images: list[np.ndarray]) -> list[ReviewPrediction]:
        """:meth:`predict` for pre-annotation: each image's instances with their class
        margins and mask qualities, its pooled backbone features, and how many detections
        fell just under ``conf`` (see :class:`ReviewPrediction`)."""
        return self._predict_all(images, None, False, review=True)

    def _predict_all(self, images, tasks: list[str] | None, progress: bool,
                     review: bool) -> list[ReviewPrediction]:
        if isinstance(images, np.ndarray) and images.ndim in (2, 3):
            images = [images]
        images = [_as_bgr(image, i) for i, image in enumerate(images)]
        unknown = sorted(set(tasks or []) - set(self.specs))
        if unknown:
            raise TeelabError(f"unknown tasks {', '.join(unknown)}; the model has "
                              f"{', '.join(self.specs)}")
        results: list[ReviewPrediction] = []
        starts = range(0, len(images), self.batch_size)
        for start in tqdm(starts, desc="predict", unit="batch", disable=not progress):
            results += self._predict_batch(images[start:start + self.batch_size], tasks, review)
        return results

    def _predict_batch(self, images: list[np.ndarray], tasks: list[str] | None,
                       review: bool = False) -> list[ReviewPrediction]:
        prepared = [letterbox(image, self.imgsz) for image in images]
        inputs = inference_input(torch.from_numpy(np.stack([p[0] for p in prepared])), self.device)
        cropped = bool(self.parts_crops) and (tasks is None or PARTS_TASK in tasks)
        restated = self.state_head is not None and (tasks is None or GARMENT_TASK in tasks)
        asked = tasks
        if cropped and tasks is not None and GARMENT_TASK not in tasks:
            tasks = [*tasks, GARMENT_TASK]  # the garments say where to crop
        pooled: list[torch.Tensor] = []
        backbone = getattr(self.model, "backbone", None) if review else None
        hook = backbone.register_forward_hook(
            lambda _m, _i, out: pooled.append(torch.cat([f.float().mean(dim=(2, 3)) for f in out], 1))
        ) if backbone is not None else None
        conf = min(self.conf, LOW_CONF) if review else self.conf
        try:
            with torch.inference_mode():
                outputs = self.model(inputs, tasks=tasks) if tasks else self.model(inputs)
        finally:
            if hook is not None:
                hook.remove()
        with torch.inference_mode():
            if self.flip:
                mirror = inference_input(inputs.flip(-1), self.device)
                mirrors = self.model(mirror, tasks=tasks) if tasks else self.model(mirror)
                outputs = merge_outputs(outputs, mirrors, *inputs.shape[-2:])
            per_image = [ReviewPrediction({}, pooled[0][i].cpu().numpy() if pooled else None)
                         for i in range(len(images))]
            kept_by_task = self._select(outputs, conf)
            sure_by_task = {task: [d.scores > self.conf for d in kept]
                            for task, kept in kept_by_task.items()} if review else {}
            for task, lead in self.follows.items():  # a follower is sure where its lead is
                if task in sure_by_task and lead in kept_by_task:
                    sure_by_task[task] = [
                        sure & torch.isin(d.anchors, led.anchors[led_sure])
                        for sure, d, led, led_sure in zip(sure_by_task[task], kept_by_task[task],
                                                          kept_by_task[lead], sure_by_task[lead],
                                                          strict=True)]
            for task, kept in kept_by_task.items():
                output = outputs[task]
                for i, detections in enumerate(kept):
                    if review:
                        sure = sure_by_task[task][i]
                        per_image[i].low_confidence[task] = int((~sure).sum())
                        detections = _subset(detections, sure)
                    _, ratio, pad = prepared[i]
                    proto = output["proto"][i] if "proto" in output else None
                    per_image[i].instances[task] = self._instances(
                        self.specs[task], detections, proto, images[i].shape[:2], ratio, pad,
                        review)
        if restated and cropped and self.state_head.imgsz == self.parts_crops:
            self._from_crops(images, per_image, review, self.parts_crops, parts=True, states=True)
        else:
            if cropped:
                self._from_crops(images, per_image, review, self.parts_crops, parts=True, states=False)
            if restated:
                self._from_crops(images, per_image, review, self.state_head.imgsz, parts=False, states=True)
        if cropped:
            if asked is not None and GARMENT_TASK not in asked:
                for prediction in per_image:
                    prediction.instances.pop(GARMENT_TASK)
                    prediction.low_confidence.pop(GARMENT_TASK, None)
        return per_image

    def _from_crops(self, images: list[np.ndarray], per_image: list[ReviewPrediction], review: bool,
                    size: int, parts: bool, states: bool) -> None:
        """Reads a crop of each garment (:func:`~model.parts_crops.garments_to_crop`) at ``size``.

        ``parts``: adds to each image's ``parts`` those found on the crops and merges the two
        views (:func:`~model.parts_crops.merge_views`), best first, at most ``max_det``; a
        part keeps the score it has in its view. In review, ``low_confidence`` also counts
        the crops' detections just under ``conf``.
        ``states``: the state head on crops gives each cropped garment its state
        (:func:`~model.state_crops.relabel`), and the other likely states as alternatives."""
        conf = min(self.conf, LOW_CONF) if review else self.conf
        jobs = []
        for i, (image, prediction) in enumerate(zip(images, per_image, strict=True)):
            height, width = image.shape[:2]
            for garment in garments_to_crop(prediction.instances.get(GARMENT_TASK, [])):
                window = crop_window(garment.box, CROP_MARGIN, width, height)
                if window is not None:
                    jobs.append((i, window, garment))
        for start in range(0, len(jobs), self.batch_size):
            chunk = jobs[start:start + self.batch_size]
            prepared = [letterbox(images[i][y0:y1, x0:x1], size) for i, (x0, y0, x1, y1), _ in chunk]
            inputs = inference_input(torch.from_numpy(np.stack([p[0] for p in prepared])), self.device)
            with torch.inference_mode():
                if states:
                    features = self.model.backbone(inputs)
                    self._restate(chunk, features, images, per_image)
                if parts:
                    output = (self.model.heads(features, [PARTS_TASK]) if states
                              else self.model(inputs, tasks=[PARTS_TASK]))[PARTS_TASK]
                    self._add_crop_parts(chunk, output, prepared, per_image, images, review, conf, size)
        for prediction in per_image:
            if parts:
                prediction.instances[PARTS_TASK] = merge_views(prediction.instances[PARTS_TASK], self.max_det)
            if states and GARMENT_TASK in prediction.instances:
                prediction.instances[GARMENT_TASK].sort(key=lambda instance: -instance.score)

    def _restate(self, chunk: list, features: tuple[torch.Tensor, ...], images: list[np.ndarray],
                 per_image: list[ReviewPrediction]) -> None:
        shapes = np.stack([shape_features(garment.mask_crop.within(*window), garment.box,
                                          images[i].shape[:2]) for i, window, garment in chunk])
        inputs = torch.cat([pooled_features(features), torch.from_numpy(shapes).to(self.device)], 1)
        probabilities = self.state_head(inputs).softmax(1).cpu().numpy()
        classes = tuple(self.specs[GARMENT_TASK].classes)
        for (i, _, garment), reading in zip(chunk, probabilities, strict=True):
            per_image[i].instances[GARMENT_TASK] += relabel(garment, reading, self.state_head.classes,
                                                            classes, self.conf)

    def _add_crop_parts(self, chunk: list, output: dict, prepared: list, per_image: list[ReviewPrediction],
                        images: list[np.ndarray], review: bool, conf: float, size: int) -> None:
        spec = self.specs[PARTS_TASK]
        kept = select_detections(output, conf, self.iou, self.max_det, self.agnostic)
        for k, ((i, window, _), detections) in enumerate(zip(chunk, kept, strict=True)):
            if review:
                sure = detections.scores > self.conf
                per_image[i].low_confidence[PARTS_TASK] += int((~sure).sum())
                detections = _subset(detections, sure)
            _, ratio, pad = prepared[k]
            crop_shape = (window[3] - window[1], window[2] - window[0])
            found = self._instances(spec, detections, output["proto"][k], crop_shape,
                                    ratio, pad, review, input_size=size)
            per_image[i].instances[PARTS_TASK] += [
                to_image(part, window, images[i].shape[:2]) for part in found]

    def _select(self, outputs: dict[str, dict], conf: float) -> dict[str, list[Detections]]:
        """Per task, each image's detections. Tasks that share one instance branch keep the
        anchors their first task keeps (its NMS decides the shapes; the others give their
        classes and scores there), so they never propose different shapes for a garment."""
        follows = {task: lead for task, lead in self.follows.items()
                   if task in outputs and lead in outputs}
        kept = {task: select_detections(output, conf, self.iou, self.max_det, self.agnostic)
                for task, output in outputs.items() if task not in follows}
        kept.update({task: detections_at(outputs[task], kept[lead], conf)
                     for task, lead in follows.items()})
        return {task: kept[task] for task in outputs}

    def _instances(self, spec: TaskSpec, detections: Detections, proto: torch.Tensor | None,
                   orig_shape: tuple[int, int], ratio: float, pad: tuple[int, int],
                   with_quality: bool = False, input_size: int | None = None) -> list[Instance]:
        boxes = boxes_to_original(detections.boxes.float(), ratio, pad, orig_shape)
        if spec.type == "segment":
            # The quality pass only where asked (a plain predict keeps decode's signature).
            extra = {"with_quality": True} if with_quality else {}
            side = input_size or self.imgsz
            crops = decode_mask_crops(proto, detections.mask_coef, boxes, (side, side),
                                      orig_shape, ratio, pad, **extra)
        else:
            crops = box_mask_crops(boxes, orig_shape)
        keypoints = None
        if detections.keypoints is not None:
            points = detections.keypoints.float()
            xy = points_to_original(points[..., :2], ratio, pad)
            keypoints = torch.cat((xy, points[..., 2:]), dim=-1).cpu().numpy()
        margins = (detections.margins.tolist() if detections.margins is not None
                   else [None] * len(boxes))
        instances = []
        for k, (box, score, class_id) in enumerate(zip(boxes.tolist(), detections.scores.tolist(),
                                                       detections.classes.tolist(), strict=True)):
            polygon = None  # a segment task's outline is traced when it is asked for
            if spec.type != "segment":
                x1, y1, x2, y2 = box
                polygon = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=np.float32)
            instances.append(Instance(
                class_id=int(class_id), class_name=spec.classes[int(class_id)], score=float(score),
                box=tuple(box), polygon=polygon, crop=crops[k], margin=margins[k],
                keypoints=None if keypoints is None else keypoints[k]))
        return instances
