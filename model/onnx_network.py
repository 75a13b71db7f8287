"""An exported ``NAME.onnx`` run through onnxruntime, called like the torch model.

``OnnxNetwork(path)(images (B, 3, S, S), tasks=None) -> {task: {key: tensor}}``, the
eval-mode output of :class:`model.multitask.MultiTaskModel`, so the Predictor's
post-processing (NMS, masks, keypoints) is the same code for both.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from common.errors import TeelabError
from model.checkpoint import read_meta_file, task_specs
from model.net.tasks import TaskSpec
from model.onnx_export import FORMAT, onnx_paths


def _session_options(threads: int):
    import onnxruntime as ort

    options = ort.SessionOptions()
    # The thread count the teelab policy gave torch (model.threads); onnxruntime's own
    # pool would otherwise take every core whatever the machine's load.
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


class OnnxNetwork:
    """The ONNX graph and its JSON; ``specs`` and ``imgsz`` as a checkpoint gives them."""

    def __init__(self, path: str | Path, device: str | torch.device = "cpu") -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise TeelabError("running an .onnx model needs onnxruntime "
                              "(pip install 'teelab[onnx]')") from None
        onnx_path, json_path = onnx_paths(path)
        meta = read_meta_file(json_path, onnx_path)
        if meta.get("format") != FORMAT or not isinstance(meta.get("onnx"), dict):
            raise TeelabError(f"{json_path}: not the JSON of a teelab ONNX export "
                              f"(format {meta.get('format')!r})")
        outputs = meta["onnx"].get("outputs")
        if not (isinstance(outputs, list) and outputs and all(
                isinstance(o, dict) and all(isinstance(o.get(k), str) for k in ("name", "task", "key"))
                for o in outputs)):
            raise TeelabError(f"{json_path}: onnx.outputs must list name, task and key")
        self.meta = meta
        self.specs: dict[str, TaskSpec] = {spec.name: spec for spec in task_specs(meta)}
        # The checkpoint's groups, so that the Predictor keeps one shape per garment here too.
        self.shared_geometry: list[list[str]] = meta.get("shared_geometry", [])
        self.imgsz = int(meta["imgsz"])
        self._outputs = [(o["name"], o["task"], o["key"]) for o in outputs]
        unknown = sorted({task for _, task, _ in self._outputs} - set(self.specs))
        if unknown:
            raise TeelabError(f"{json_path}: outputs of tasks {', '.join(unknown)} it lacks")
        if torch.device(device).type != "cpu":
            raise TeelabError(f"--device {device}: an .onnx model runs on the CPU here")
        try:
            self.session = ort.InferenceSession(
                str(onnx_path), _session_options(torch.get_num_threads()),
                providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own classes for a bad file
            raise TeelabError(f"{onnx_path}: onnxruntime cannot load it "
                              f"({str(exc).splitlines()[0][:200]})") from None
        self.input_name = self.session.get_inputs()[0].name

    def __call__(self, images: torch.Tensor, tasks: list[str] | None = None) -> dict:
        names = list(self.specs) if tasks is None else list(tasks)
        unknown = [name for name in names if name not in self.specs]
        if unknown:
            raise TeelabError(f"model has no task {', '.join(unknown)}; "
                              f"it has {', '.join(self.specs)}")
        if tuple(images.shape[1:]) != (3, self.imgsz, self.imgsz):
            raise TeelabError(f"the ONNX model takes (B, 3, {self.imgsz}, {self.imgsz}) images, "
                              f"got {tuple(images.shape)}")
        wanted = [(name, task, key) for name, task, key in self._outputs if task in names]
        x = np.ascontiguousarray(images.detach().cpu().numpy(), dtype=np.float32)
        values = self.session.run([name for name, _, _ in wanted], {self.input_name: x})
        result: dict[str, dict[str, torch.Tensor]] = {name: {} for name in names}
        for (_, task, key), value in zip(wanted, values, strict=True):
            result[task][key] = torch.from_numpy(value)
        return result
