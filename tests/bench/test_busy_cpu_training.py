"""Training steps per second on a busy and on an idle CPU: teelab's default thread policy
against ``--threads 1`` (run with TEELAB_BENCH=1).

Each load condition trains in its own child process through ``model.train.loop.train`` (3
tasks, n, 320 px, batch 8, no workers: the training step issue 19 profiles; at 128 px one
thread beat two even on the idle VM, 1.40 against 1.08 steps/s, because ops that small
spend more on handing work to a second thread than they save), started as ``teelab`` starts (OpenMP threads
waiting passively). Its steps take turns: one with the policy's thread count, picked once
at the start as ``train`` picks it, the next with one thread, so that a change in the
machine's load hits both alike. The first two steps are warm-up. "busy" runs one
spinning process per core beside it, started a few seconds before. Targets: under load
the default is within 10 % of one thread; idle, it is faster than one thread.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time

from tests.conftest import REPO
from tests.dataset_factory import make_dataset

STEPS = 14
CHILD = r"""
import json, sys, time
from model.threads import pick_threads, prefer_passive_waiting
prefer_passive_waiting()
import torch
from model.train.loop import TrainConfig, train
policy = pick_threads()
modes, ticks = [], [time.perf_counter()]
def after_step(progress):
    ticks.append(time.perf_counter())
    mode = "one" if len(ticks) % 2 else "default"   # the next step's
    torch.set_num_threads(1 if mode == "one" else policy)
    modes.append(mode)
torch.set_num_threads(policy)
config = TrainConfig(data=sys.argv[1], out=sys.argv[2], imgsz=320, batch=8, epochs=50,
                     workers=0, val_every=1000, max_steps=int(sys.argv[3]), threads=policy)
train(config, on_progress=after_step)
steps = {"default": [], "one": []}
for i in range(2, len(ticks) - 1):
    steps[modes[i - 1]].append(ticks[i + 1] - ticks[i])
print(json.dumps({"policy_threads": policy, "step_s": steps}))
"""


def _spin() -> None:
    while True:
        pass


def _train(data, out) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    env["PYTHONPATH"] = str(REPO)
    result = subprocess.run([sys.executable, "-c", CHILD, str(data), str(out), str(STEPS)],
                            cwd=REPO, capture_output=True, text=True, timeout=1800, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_default_threads_never_lose_to_one_thread(tmp_path):
    data = tmp_path / "data"
    make_dataset(data, n=96, size=(320, 400), splits=["train"])  # one epoch end in 14 steps
    rates: dict[str, dict[str, float]] = {}
    policy: dict[str, int] = {}
    for load in ("busy", "idle"):
        spinners = []
        if load == "busy":
            spinners = [mp.get_context("fork").Process(target=_spin, daemon=True)
                        for _ in range(os.cpu_count() or 1)]
            for spinner in spinners:
                spinner.start()
            time.sleep(3)
        try:
            run = _train(data, tmp_path / load)
        finally:
            for spinner in spinners:
                spinner.kill()
        policy[load] = run["policy_threads"]
        rates[load] = {mode: 1.0 / statistics.median(times) for mode, times in run["step_s"].items()}
        print(f"\n{load}: policy {run['policy_threads']} threads; load average {os.getloadavg()}; "
              f"steps/s default {rates[load]['default']:.3f}, --threads 1 {rates[load]['one']:.3f} "
              f"(3 tasks, n, 320 px, batch 8; step seconds {run['step_s']})")
    assert rates["busy"]["default"] >= 0.9 * rates["busy"]["one"]
    # Without the spinners the machine must really be idle for the second target to mean
    # anything: other jobs on it leave the policy one thread, the same as --threads 1.
    assert policy["idle"] > 1 or (os.cpu_count() or 1) == 1, "the machine was not idle"
    assert rates["idle"]["default"] > rates["idle"]["one"] or (os.cpu_count() or 1) == 1
