"""The thread policy: obey a request, else the cores that other processes leave free."""

import os
import subprocess
import sys

import pytest

from model.threads import pick_threads, usable_cores
from tests.conftest import REPO


@pytest.mark.parametrize("cores, load, expected", [
    (2, 0.0, 2), (2, 0.4, 2), (2, 0.6, 1), (2, 1.0, 1), (2, 7.0, 1),
    (16, 3.2, 13), (16, 0.0, 16), (16, 40.0, 1), (1, 0.0, 1),
])
def test_threads_are_the_free_cores_at_least_one(monkeypatch, cores, load, expected):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert pick_threads(cores=cores, load=load) == expected


def test_a_request_or_omp_num_threads_wins(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert pick_threads(3, cores=2, load=9.0) == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert pick_threads(cores=16, load=15.0) == 2
    assert pick_threads(1, cores=16, load=0.0) == 1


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
