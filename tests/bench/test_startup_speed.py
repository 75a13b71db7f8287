"""CPU time of ``teelab --help`` and ``teelab models list`` against ``import torch``
(run with TEELAB_BENCH=1).

All three run as child processes, taking turns, five rounds; a child's CPU time (user +
system) comes from ``getrusage(RUSAGE_CHILDREN)`` around it, so the load other processes
put on the machine inflates it far less than it would wall-clock time. Target: each
command's median under 0.3x the median of ``python -c "import torch"``.

The children may write bytecode caches (``PYTHONDONTWRITEBYTECODE`` is dropped) and one
untimed round runs first: a user's second command finds teelab's modules compiled, as it
finds torch's, which pip compiled when it installed it.
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys

import cv2
import numpy as np

from tests.conftest import REPO

TARGET = 0.3
ROUNDS = 5


def child_env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def cpu_seconds(args: list[str], cwd) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=300,
                            env=child_env())
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert result.returncode == 0, result.stderr
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def test_help_and_models_list_cost_under_a_third_of_import_torch(tmp_path):
    (tmp_path / "photos").mkdir()
    cv2.imwrite(str(tmp_path / "photos" / "a.png"), np.zeros((8, 8, 3), np.uint8))
    teelab = [sys.executable, "-m", "app.cli"]
    subprocess.run([*teelab, "import", "photos", "--workspace", "ws"], cwd=tmp_path, check=True,
                   capture_output=True, env=child_env())
    commands = {"import torch": [sys.executable, "-c", "import torch"],
                "teelab --help": [*teelab, "--help"],
                "teelab models list": [*teelab, "models", "list", "--workspace", "ws"]}
    for args in commands.values():  # the untimed round
        cpu_seconds(args, tmp_path)
    times: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(ROUNDS):
        for name, args in commands.items():
            times[name].append(cpu_seconds(args, tmp_path))
    medians = {name: statistics.median(values) for name, values in times.items()}
    torch_cpu = medians["import torch"]
    print(f"\nload average {os.getloadavg()}, {os.cpu_count()} CPUs; median CPU seconds of {ROUNDS}:")
    for name, value in medians.items():
        print(f"  {name:<20} {value:6.3f} s  ({value / torch_cpu:.2f}x import torch)")
    for name in ("teelab --help", "teelab models list"):
        assert medians[name] < TARGET * torch_cpu, (name, medians)
