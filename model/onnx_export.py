"""A checkpoint as an ONNX file: ``NAME.onnx`` beside ``NAME.json``.

The graph is the multi-task network in eval mode with its batch norms folded: input
``images`` (B, 3, S, S) float32 RGB in 0..1, and for every task its head's outputs before
any post-processing (see :mod:`model.heads`), named ``TASK.KEY`` (``state.boxes``,
``state.scores``, ``state.mask_coef``, ``state.proto``, ``parts.kpts`` ...). The batch is
dynamic; the size S is fixed, because the anchors are baked in. The JSON holds the
checkpoint's own JSON (tasks, imgsz, metrics ...) plus an ``onnx`` entry that lists the
outputs in order, so :class:`model.onnx_network.OnnxNetwork` gives the Predictor the same
dict the torch model would.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import nn

from common.errors import TeelabError
from common.files import atomic_path, write_json_atomic
from model.checkpoint import inference_size
from model.net.fuse import fold_batch_norms

FORMAT = "teelab-onnx/1"
OPSET = 17
INPUT = "images"


def onnx_paths(path: str | Path) -> tuple[Path, Path]:
    """``NAME.onnx`` -> (``NAME.onnx``, ``NAME.json``)."""
    path = Path(path)
    if path.suffix != ".onnx":
        raise TeelabError(f"{path}: an ONNX model's name ends in .onnx")
    return path, path.with_suffix(".json")


class _FlatOutputs(nn.Module):
    """The model with its ``{task: {key: tensor}}`` output flattened to a tuple, in the
    order of ``names`` (ONNX graphs return positional outputs)."""

    def __init__(self, model: nn.Module, names: list[tuple[str, str]]) -> None:
        super().__init__()
        self.model, self.names = model, names

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, ...]:
        outputs = self.model(images)
        return tuple(outputs[task][key] for task, key in self.names)


def export_onnx(model: nn.Module, meta: dict, out: str | Path, opset: int = OPSET) -> tuple[Path, Path]:
    """Writes ``model`` (a :class:`model.multitask.MultiTaskModel`) to ``out`` (NAME.onnx)
    and its JSON beside it; ``meta`` is the checkpoint's JSON. The graph takes the size the
    checkpoint predicts at (:func:`~model.checkpoint.inference_size`), which its JSON records
    as ``imgsz``. The graph runs at that one size, so the cropped parts mode
    (``parts_crops_imgsz``) stays only where it crops at that size too."""
    onnx_path, json_path = onnx_paths(out)
    imgsz = inference_size(meta)
    meta = {key: value for key, value in meta.items() if key != "predict_imgsz"}
    if meta.get("parts_crops_imgsz") != imgsz:
        meta.pop("parts_crops_imgsz", None)
    folded = fold_batch_norms(model.to("cpu")).float()
    example = torch.zeros(2, 3, imgsz, imgsz)  # batch 2: a batch of 1 could be specialised
    with torch.inference_mode():
        names = [(task, key) for task, output in folded(example).items() for key in output]
    flat = [f"{task}.{key}" for task, key in names]
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(onnx_path) as tmp, warnings.catch_warnings():
        # torch's TorchScript-based exporter: deprecated in favour of the dynamo one, which
        # needs onnxscript; this one needs only onnx and traces the model as it runs.
        warnings.simplefilter("ignore")
        torch.onnx.export(_FlatOutputs(folded, names), (example,), str(tmp), dynamo=False,
                          input_names=[INPUT], output_names=flat, opset_version=opset,
                          dynamic_axes={name: {0: "batch"} for name in [INPUT, *flat]})
    document = {**meta, "imgsz": imgsz, "format": FORMAT, "dtype": "float32",
                "onnx": {"file": onnx_path.name, "opset": opset, "input": INPUT,
                         "outputs": [{"name": f"{t}.{k}", "task": t, "key": k} for t, k in names],
                         "batch_norms_folded": folded.folded_batch_norms}}
    write_json_atomic(json_path, document)
    return onnx_path, json_path
