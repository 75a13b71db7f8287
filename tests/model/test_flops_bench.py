"""GFLOPs conventions, and the bench's rows on a tiny input."""

import pytest
import torch
from torch import nn

from model.eval.bench import run_bench, task_combinations
from model.eval.flops import conv_gflops_by_module
from model.net.tasks import TaskSpec


def test_transposed_conv_counts_over_output_or_input():
    layer = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.ConvTranspose2d(4, 6, 2, 2))
    x = torch.zeros(1, 3, 5, 5)
    output = conv_gflops_by_module(layer, lambda: layer(x), "output")
    true = conv_gflops_by_module(layer, lambda: layer(x), "input")
    assert output["0"] == pytest.approx(2 * 25 * 4 * 3 * 9 / 1e9)  # per output value: 3*3*3 MACs
    assert output["1"] == pytest.approx(2 * 100 * 6 * 4 * 4 / 1e9)  # 10x10x6 outputs, 4*2*2 each
    assert true["1"] == pytest.approx(2 * 25 * 4 * 6 * 4 / 1e9)  # 5x5x4 inputs, each to 6*2*2
    assert output["1"] == pytest.approx(4 * true["1"])


def test_combinations_are_the_subsets_of_two_or_more():
    specs = [TaskSpec(n, "detect", ("a",)) for n in "abcd"]
    combos = task_combinations(specs)
    assert [len(c) for c in combos] == [2] * 6 + [3] * 4 + [4]


def test_bench_rows_compare_singles_with_the_shared_model():
    specs = [TaskSpec("a", "detect", ("x",)), TaskSpec("b", "segment", ("y", "z"))]
    rows = run_bench(specs, "yolov8", "n", imgsz=64, repeats=2, warmup=1, progress=False)
    (row,) = rows
    assert row.tasks == ["a", "b"] and row.head == "yolov8"
    assert row.single_fps > 0 and row.mtl_fps > 0
    assert row.speedup == pytest.approx(row.mtl_fps / row.single_fps)
    # The shared model saves one backbone: 3.1556 GFLOPs at 640, so 1/100 of it at 64.
    assert row.single_gflops - row.mtl_gflops == pytest.approx(0.031556, rel=1e-3)
    assert row.predicted_speedup == pytest.approx(row.single_gflops / row.mtl_gflops)
