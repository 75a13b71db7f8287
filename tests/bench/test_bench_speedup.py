"""The Done-when speed check: measured speed-up >= 90 % of the GFLOPs-predicted one.

Runs ``teelab bench``'s machinery for state, layer and parts at 640 px on CPU, both
heads. ``TEELAB_BENCH_THREADS=1`` gives steadier ratios on a machine that other jobs
keep busy (see docs/readme-model.md). Run with
``TEELAB_BENCH=1 pytest tests/bench/test_bench_speedup.py -s``.
"""

import os

import pytest
import torch

from app.commands.info import resolve_tasks
from model.eval.bench import run_bench


@pytest.mark.slow
@pytest.mark.parametrize("head", ["yolov8", "hyctas"])
def test_shared_backbone_speedup_is_close_to_the_prediction(head):
    threads = os.environ.get("TEELAB_BENCH_THREADS")
    if threads:
        torch.set_num_threads(int(threads))
    rows = run_bench(resolve_tasks(["state", "layer", "parts"]), head, "n", 640, 1, "cpu",
                     repeats=10, warmup=2, progress=False)
    for row in rows:
        print(f"\n{head} {','.join(row.tasks)}: single {row.single_fps:.2f} FPS, "
              f"MTL {row.mtl_fps:.2f} FPS, x{row.speedup:.2f} vs x{row.predicted_speedup:.2f}")
    assert len(rows) == 4
    for row in rows:
        assert row.speedup >= 0.9 * row.predicted_speedup, row
