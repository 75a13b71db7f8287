"""The seed paper's Table III: single-task models one after another vs one multi-task model.

For every combination of 2 or more of the given tasks, the single-task models run one
after another on the same input, and the multi-task model runs once. Both are in eval
mode under ``torch.inference_mode``; each gets a warm-up, then the two are timed
alternately ``repeats`` times (so a slow spell of the machine hits both) and the median
is kept. ``predicted_speedup`` is the GFLOPs ratio (DESIGN section 4's convention).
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
from tqdm import tqdm

from model.build import build_model, build_single_task
from model.flops import count_model
from model.tasks import TaskSpec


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


def _seconds(run, device: torch.device) -> float:
    _synchronize(device)
    start = time.perf_counter()
    run()
    _synchronize(device)
    return time.perf_counter() - start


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
