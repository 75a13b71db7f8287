"""Training steps per second on a busy and on an idle CPU: teelab's default thread policy
against ``--threads 1`` (run with TEELAB_BENCH=1).

Each condition trains in its own child process through ``model.train.train`` (3 tasks,
n, 128 px, batch 8, no workers) and times optimiser steps 3 to STEPS from the progress
callback. "busy" runs one spinning process per core beside it, started a few seconds
before, as the UI server plus a browser or another run would. Targets: under load the
default is within 10 % of one thread; idle, it is faster than one thread.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import subprocess
import sys
import time

from tests.conftest import REPO
from tests.dataset_factory import make_dataset

STEPS = 6
CHILD = r"""
import json, os, sys, time
from model.threads import prefer_passive_waiting
prefer_passive_waiting()   # what the teelab entry point does
import torch
from model.train import TrainConfig, train
threads = {"default": None, "one": 1}[sys.argv[3]]
ticks = []
config = TrainConfig(data=sys.argv[1], out=sys.argv[2], imgsz=128, batch=8, epochs=50,
                     workers=0, val_every=1000, max_steps=int(sys.argv[4]), threads=threads)
train(config, on_progress=lambda p: ticks.append(time.perf_counter()))
steps = len(ticks) - 2
print(json.dumps({"steps_per_s": steps / (ticks[-1] - ticks[1]) if steps > 0 else 0,
                  "threads": torch.get_num_threads()}))
"""


def _spin() -> None:
    while True:
        pass


def _train(data, out, mode: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    env["PYTHONPATH"] = str(REPO)
    result = subprocess.run([sys.executable, "-c", CHILD, str(data), str(out), mode, str(STEPS)],
                            cwd=REPO, capture_output=True, text=True, timeout=1800, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_default_threads_never_lose_to_one_thread(tmp_path):
    data = tmp_path / "data"
    make_dataset(data, n=24, size=(128, 160), splits=["train"])
    rates: dict[str, dict] = {}
    for load in ("busy", "idle"):
        spinners = []
        if load == "busy":
            spinners = [mp.get_context("fork").Process(target=_spin, daemon=True)
                        for _ in range(os.cpu_count() or 1)]
            for spinner in spinners:
                spinner.start()
            time.sleep(3)
        try:
            for mode in ("default", "one"):
                rates[f"{load} {mode}"] = _train(data, tmp_path / f"{load}-{mode}", mode)
        finally:
            for spinner in spinners:
                spinner.kill()
    print(f"\n{os.cpu_count()} CPUs, load average {os.getloadavg()} at the end; steps/s "
          f"(3 tasks, n, 128 px, batch 8):")
    for name, rate in rates.items():
        print(f"  {name:<22}{rate['steps_per_s']:7.3f} steps/s  ({rate['threads']} threads)")
    busy_default, busy_one = rates["busy default"]["steps_per_s"], rates["busy one"]["steps_per_s"]
    idle_default, idle_one = rates["idle default"]["steps_per_s"], rates["idle one"]["steps_per_s"]
    assert busy_default >= 0.9 * busy_one
    assert idle_default > idle_one or (os.cpu_count() or 1) == 1
