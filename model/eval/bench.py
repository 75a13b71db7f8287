"""The seed paper's Table III: single-task models one after another vs one multi-task model.

For every combination of 2 or more of the given tasks, the single-task models run one
after another on the same input, and the multi-task model runs once. Both are in eval
mode under ``torch.inference_mode``; each gets a warm-up, then the two are timed
alternately ``repeats`` times (so a slow spell of the machine hits both) and the median
is kept. ``predicted_speedup`` is the GFLOPs ratio (DESIGN section 4's convention).
:func:`run_fusion_bench` times inference with batch norms folded against the model as
trained, and sets its GFLOP/s against a large 3x3 convolution's, timed in the same run.
On a shared machine the minima are reported too (``*_min``, ``speedup_of_minima``): the
fastest repeat is the one least disturbed by other processes.
"""

from __future__ import annotations

import itertools
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass

import torch
from torch import nn
from tqdm import tqdm

from model.eval.flops import count_model
from model.net.build import build_model, build_single_task
from model.net.fuse import fold_batch_norms, inference_input, inference_model
from model.net.tasks import TaskSpec


@dataclass
class BenchRow:
    tasks: list[str]
    head: str
    single_fps: float
    mtl_fps: float
    speedup: float
    predicted_speedup: float
    single_ms: float
    mtl_ms: float
    single_gflops: float
    mtl_gflops: float
    single_ms_min: float
    mtl_ms_min: float
    speedup_of_minima: float

    def to_json(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def task_combinations(specs: list[TaskSpec], sizes: tuple[int, ...] | None = None
                      ) -> list[tuple[TaskSpec, ...]]:
    """All subsets of 2 or more tasks (or of the given sizes), smallest first."""
    sizes = sizes or tuple(range(2, len(specs) + 1))
    return [combo for size in sizes for combo in itertools.combinations(specs, size)]


def machine_description(device: str) -> str:
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(device))
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            names = [line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} with {torch.get_num_threads()} threads"


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _seconds(run, device: torch.device, clock=time.perf_counter) -> float:
    _synchronize(device)
    start = clock()
    run()
    _synchronize(device)
    return clock() - start


def bench_combination(singles: dict, combo_model, images: torch.Tensor, repeats: int,
                      warmup: int) -> tuple[list[float], list[float]]:
    """Seconds per repeat of (all single-task models in turn, the multi-task model)."""
    device = images.device
    with torch.inference_mode():
        for _ in range(warmup):
            for model in singles.values():
                model(images)
            combo_model(images)
        single_times, mtl_times = [], []
        for _ in range(repeats):
            single_times.append(sum(_seconds(lambda m=m: m(images), device)
                                    for m in singles.values()))
            mtl_times.append(_seconds(lambda: combo_model(images), device))
    return single_times, mtl_times


def run_bench(specs: list[TaskSpec], head: str = "hyctas", scale: str = "n", imgsz: int = 640,
              batch: int = 1, device: str = "cpu", repeats: int = 10, warmup: int = 2,
              sizes: tuple[int, ...] | None = None, progress: bool = True) -> list[BenchRow]:
    """One row per task combination (see the module docstring)."""
    target = torch.device(device)
    torch.manual_seed(0)
    singles = {spec.name: build_single_task(spec, scale, head).to(target).eval() for spec in specs}
    costs = {name: count_model(model, imgsz) for name, model in singles.items()}
    images = torch.rand(batch, 3, imgsz, imgsz, device=target)
    rows = []
    combos = task_combinations(specs, sizes)
    for combo in tqdm(combos, desc=f"bench {head}", unit="combo", disable=not progress):
        names = [spec.name for spec in combo]
        combo_model = build_model(list(combo), scale, head).to(target).eval()
        single_times, mtl_times = bench_combination({n: singles[n] for n in names},
                                                    combo_model, images, repeats, warmup)
        single_s, mtl_s = statistics.median(single_times), statistics.median(mtl_times)
        single_gflops = sum(costs[n].gflops for n in names)
        mtl_gflops = costs[names[0]].backbone.gflops + sum(
            costs[n].task_total(n).gflops for n in names)
        rows.append(BenchRow(names, head, batch / single_s, batch / mtl_s, single_s / mtl_s,
                             single_gflops / mtl_gflops, 1000 * single_s, 1000 * mtl_s,
                             single_gflops, mtl_gflops, 1000 * min(single_times),
                             1000 * min(mtl_times), min(single_times) / min(mtl_times)))
        del combo_model
    return rows


# -- inference fusion ----------------------------------------------------------------------
# The reference for "how fast can this machine convolve": a 3x3 conv of 256 channels on a
# 40x40 map (1.9 GFLOP, a P4-sized layer of an s model), in whichever memory format is faster.
REFERENCE_CONV = (256, 40)


@dataclass
class FusionRow:
    """The one-task YOLOv8-head segment model as trained (BN apart), folded, and as the
    Predictor runs it (folded, channels-last on CPU); latencies are medians in ms."""

    imgsz: int
    batch: int
    gflops: float
    unfolded_ms: float
    folded_ms: float
    inference_ms: float
    unfolded_ms_min: float
    inference_ms_min: float
    conv_gflops_per_s: float
    unfolded_fraction: float
    inference_fraction: float
    inference_fraction_of_minima: float
    # The same model exported to ONNX and run by onnxruntime (None: onnx not installed).
    onnx_ms: float | None = None
    onnx_fraction: float | None = None

    to_json = BenchRow.to_json


def _onnx_runner(model: nn.Module, imgsz: int, device: torch.device):
    """``model`` exported to ONNX in a temporary folder and loaded by onnxruntime, as a
    callable like the model; None where onnx/onnxruntime are not installed or not CPU."""
    import importlib.util
    import tempfile

    if device.type != "cpu" or not all(importlib.util.find_spec(name)
                                       for name in ("onnx", "onnxruntime")):
        return None
    from model.onnx_export import export_onnx
    from model.onnx_network import OnnxNetwork

    with tempfile.TemporaryDirectory() as folder:
        path, _ = export_onnx(model, {"imgsz": imgsz, "tasks": [s.to_json() for s in model.specs.values()],
                                      "scale": model.scale, "head": model.head_variant},
                              f"{folder}/bench.onnx")
        return OnnxNetwork(path)  # the session holds the graph; the file may go


def conv_throughput(device: torch.device, repeats: int, warmup: int,
                    clock=time.perf_counter) -> tuple[float, float]:
    """(median, best) GFLOP/s of :data:`REFERENCE_CONV`, in the faster memory format.
    ``clock``: ``time.process_time`` gives CPU seconds, which a loaded machine inflates
    far less than wall time (one thread)."""
    channels, side = REFERENCE_CONV
    gflop = 2 * channels * channels * 9 * side * side / 1e9
    best_median, best = 0.0, 0.0
    for memory_format in (torch.contiguous_format, torch.channels_last):
        conv = nn.Conv2d(channels, channels, 3, padding=1).to(device, memory_format=memory_format).eval()
        x = torch.rand(1, channels, side, side, device=device).contiguous(memory_format=memory_format)
        with torch.inference_mode():
            for _ in range(warmup):
                conv(x)
            times = [_seconds(lambda c=conv, x=x: c(x), device, clock) for _ in range(repeats)]
        best_median = max(best_median, gflop / statistics.median(times))
        best = max(best, gflop / min(times))
    return best_median, best


def run_fusion_bench(imgsz: int = 640, batch: int = 1, device: str = "cpu", repeats: int = 10,
                     warmup: int = 2, num_classes: int = 7) -> FusionRow:
    """Latency of the one-task yolov8 segment model unfolded (torch eager), folded, as the
    Predictor runs it and through onnxruntime, timed in turns, and its achieved GFLOP/s
    over the reference conv's."""
    target = torch.device(device)
    torch.manual_seed(0)
    spec = TaskSpec("state", "segment", tuple(f"c{i}" for i in range(num_classes)))
    unfolded = build_single_task(spec, "n", "yolov8").to(target).eval()
    gflops = count_model(unfolded, imgsz).gflops * batch
    images = torch.rand(batch, 3, imgsz, imgsz, device=target)
    runs = {"unfolded": (unfolded, images), "folded": (fold_batch_norms(unfolded), images),
            "inference": (inference_model(unfolded, target), inference_input(images, target))}
    onnx = _onnx_runner(unfolded, imgsz, target)
    if onnx is not None:
        runs["onnx"] = (onnx, images)
    times: dict[str, list[float]] = {name: [] for name in runs}
    with torch.inference_mode():
        for model, x in runs.values():
            for _ in range(warmup):
                model(x)
        for _ in range(repeats):
            for name, (model, x) in runs.items():
                times[name].append(_seconds(lambda m=model, x=x: m(x), target))
    conv_median, conv_best = conv_throughput(target, repeats, warmup)
    median = {name: statistics.median(values) for name, values in times.items()}
    return FusionRow(imgsz, batch, gflops, 1000 * median["unfolded"], 1000 * median["folded"],
                     1000 * median["inference"], 1000 * min(times["unfolded"]),
                     1000 * min(times["inference"]), conv_median,
                     gflops / median["unfolded"] / conv_median,
                     gflops / median["inference"] / conv_median,
                     gflops / min(times["inference"]) / conv_best,
                     1000 * median["onnx"] if onnx else None,
                     gflops / median["onnx"] / conv_median if onnx else None)
