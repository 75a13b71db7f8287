"""The thread policy: obey a request, else the cores that other processes leave free."""

import os
import subprocess
import sys

import pytest

from model.threads import pick_threads, usable_cores
from tests.conftest import REPO


@pytest.mark.parametrize("cores, free, expected", [
    (2, 2.0, 2), (2, 1.6, 2), (2, 1.4, 1), (2, 1.0, 1), (2, 0.0, 1),
    (16, 12.8, 13), (16, 16.0, 16), (16, 0.2, 1), (1, 1.0, 1),
])
def test_threads_are_the_free_cores_at_least_one(monkeypatch, cores, free, expected):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert pick_threads(cores=cores, free=free) == expected


def test_free_cores_sees_a_busy_core_at_once():
    """A process spinning on one of our cores lowers the idle count within the sample,
    where the load average would take a minute to notice it."""
    code = ("import os; core = min(os.sched_getaffinity(0)); os.sched_setaffinity(0, {core})\n"
            "from model.threads import free_cores\n"
            "import multiprocessing as mp\n"
            "idle = free_cores(0.3)\n"
            "spin = mp.get_context('fork').Process(target=lambda: [None for _ in iter(int, 1)])\n"
            "spin.start()\n"
            "import time; time.sleep(0.2); busy = free_cores(0.3); spin.kill()\n"
            "print(idle, busy)")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    idle, busy = (float(v) for v in result.stdout.split())
    assert 0.0 <= busy < 0.35 and busy <= idle <= 1.0


def test_a_request_or_omp_num_threads_wins(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert pick_threads(3, cores=2, free=0.0) == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert pick_threads(cores=16, free=1.0) == 2
    assert pick_threads(1, cores=16, free=16.0) == 1


def test_cores_follow_the_affinity_mask():
    if not hasattr(os, "sched_setaffinity"):
        pytest.fail("this test needs Linux's sched_setaffinity")
    code = ("import os; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}); "
            "from model.threads import usable_cores; print(usable_cores())")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                            text=True, check=True)
    assert result.stdout.strip() == "1" and usable_cores() >= 1


def test_teelab_sets_passive_waiting_before_torch_starts(tmp_path):
    code = ("import os, sys; from app.cli import main; "
            "sys.argv = ['teelab', 'info', '--tasks', 'coco:detect:2', '--imgsz', '64', '--json']; "
            "main(); import torch; print(os.environ['OMP_WAIT_POLICY'])")
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                            text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "PASSIVE"
