"""Where one training step's time goes: 320 px, batch 8, three tasks (state, layer, parts),
scale n, HyCTAS heads, default augmentation with the parts crops, one thread
(run with ``TEELAB_BENCH=1 pytest tests/bench/test_train_step_profile.py -s``).

Each part is timed around it in CPU seconds of this process (``process_time``; one torch
thread and no loader workers, so that is the work done, and other processes on a loaded
machine inflate it far less than wall time): data loading (full scenes and parts
crops apart), forward, the loss (the assigner and the mask loss inside it apart), backward,
and the optimiser (clip, step, EMA). The steps' conv FLOPs (forward, and twice that for
backward: the gradients of inputs and of weights) are divided by the GFLOP/s of the large
3x3 convolution that ``teelab bench`` times, in the same run and in CPU seconds too: what the step would take if
every FLOP ran at that speed. Target (issue 19): the step within 2x of that.
"""

from __future__ import annotations

import os
import statistics
import time
from collections import defaultdict
from contextlib import contextmanager

import torch
from torch import nn

from app.cli import main
from model.eval.bench import conv_throughput
from model.eval.flops import count_model
from model.train.assigner import TaskAlignedAssigner
from model.train.distributed import Rank
from model.train.ema import ModelEMA
from model.train.loop import TrainConfig, make_optimizer
from model.train.loss import SegmentationLoss
from model.train.trainer_parts import Session

IMGSZ, BATCH, STEPS, WARMUP = 320, 8, 6, 1
TARGET = 2.0

seconds: dict[str, float] = defaultdict(float)


@contextmanager
def timed(name: str):
    tick = time.process_time()
    try:
        yield
    finally:
        seconds[name] += time.process_time() - tick


def wrap(cls, method: str, name: str, monkeypatch) -> None:
    original = getattr(cls, method)

    def timed_method(self, *args, **kwargs):
        with timed(name):
            return original(self, *args, **kwargs)
    monkeypatch.setattr(cls, method, timed_method)


def test_where_a_training_step_goes(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    data = tmp_path / "synth"
    assert main(["synth", str(data), "--n", "24", "--seed", "3", "--imgsz", str(IMGSZ)]) == 0
    config = TrainConfig(data=data, out=tmp_path / "run", imgsz=IMGSZ, batch=BATCH, workers=0,
                         threads=1, seed=0)
    session = Session.open(config, torch.device("cpu"), Rank())
    full, *crops = getattr(session.loader.dataset, "datasets", [session.loader.dataset])
    print(f"\n{len(full)} scenes, {sum(len(c) for c in crops)} parts crops")
    optimizer = make_optimizer(session.model, config)
    ema = ModelEMA(session.core)
    wrap(TaskAlignedAssigner, "__call__", "  of which assigner", monkeypatch)
    wrap(SegmentationLoss, "instance_losses", "  of which mask loss", monkeypatch)
    for dataset, name in [(full, "  of which scenes"), *((c, "  of which parts crops") for c in crops)]:
        wrap(type(dataset), "__getitem__", name, monkeypatch)
    session.model.train()
    steps: list[float] = []
    walls: list[float] = []
    batches = iter(session.loader)
    for step in range(WARMUP + STEPS):
        if step == WARMUP:
            seconds.clear()
        tick, wall = time.process_time(), time.perf_counter()
        with timed("data loading"):
            try:
                batch = next(batches)
            except StopIteration:
                batches = iter(session.loader)
                batch = next(batches)
        with timed("forward"):
            outputs = session.model(session.to_device(batch)["images"])
        with timed("loss"):
            total, _ = session.loss(outputs, batch)
        with timed("backward"):
            optimizer.zero_grad(set_to_none=True)
            total.backward()
        with timed("optimiser (clip, step, EMA)"):
            nn.utils.clip_grad_norm_(session.model.parameters(), config.grad_clip)
            optimizer.step()
            ema.update(session.core)
        if step >= WARMUP:
            steps.append(time.process_time() - tick)
            walls.append(time.perf_counter() - wall)
    conv_gflops_per_s, _ = conv_throughput(torch.device("cpu"), repeats=7, warmup=2,
                                           clock=time.process_time)
    forward_gflop = count_model(session.core, IMGSZ).gflops * BATCH
    needed = 3 * forward_gflop / conv_gflops_per_s
    step_s = statistics.median(steps)
    mean_step = sum(steps) / len(steps)
    print(f"load average {os.getloadavg()}; median step {step_s:.2f} CPU s (mean {mean_step:.2f}, "
          f"wall {statistics.median(walls):.2f} s) over {STEPS} steps")
    for name, value in seconds.items():
        print(f"  {name:<32}{value / STEPS:7.3f} s  {value / STEPS / mean_step:5.0%}")
    print(f"conv FLOPs: forward {forward_gflop:.1f} GFLOP, step (x3) {3 * forward_gflop:.1f} "
          f"GFLOP; the reference conv runs at {conv_gflops_per_s:.1f} GFLOP/s -> {needed:.2f} s")
    print(f"step / FLOPs' need: {step_s / needed:.2f}x (target {TARGET}x)")
    top = ("data loading", "forward", "loss", "backward", "optimiser (clip, step, EMA)")
    assert abs(sum(seconds[name] for name in top) - sum(steps)) <= 0.05 * sum(steps)
    assert step_s <= TARGET * needed, (step_s, needed)
