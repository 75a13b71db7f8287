"""teelab synth speed at 640 px on one CPU core (run with TEELAB_BENCH=1).

The generator runs in a child process pinned to a single core, with OpenCV and BLAS
held to one thread. Rates come from the median of five runs: wall-clock images per
second, and images per CPU-second (the rate a core gives when nothing else shares it).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TARGET_FPS = 20.0
CHILD = r"""
import json, os, sys, time
os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
import cv2
cv2.setNumThreads(1)
from labeller.synthetic import generate_dataset
out, count = sys.argv[1], int(sys.argv[2])
generate_dataset(out + "/warm", 6, seed=1000, imgsz=640)
wall, cpu = [], []
for run in range(5):
    t0, c0 = time.perf_counter(), time.process_time()
    generate_dataset(f"{out}/run{run}", count, seed=run, imgsz=640)
    wall.append(count / (time.perf_counter() - t0))
    cpu.append(count / (time.process_time() - c0))
print(json.dumps({"wall_fps": wall, "cpu_fps": cpu, "core": sorted(os.sched_getaffinity(0))}))
"""


def test_synth_makes_20_images_per_second_at_640_on_one_core(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path), "60"], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    rates = json.loads(result.stdout.strip().splitlines()[-1])
    wall, cpu = statistics.median(rates["wall_fps"]), statistics.median(rates["cpu_fps"])
    print(f"\nsynth 640 px, one core {rates['core']}: {cpu:.1f} images per CPU-second, "
          f"{wall:.1f} images/s wall clock (median of 5 runs of 60; best {max(rates['cpu_fps']):.1f} "
          f"and {max(rates['wall_fps']):.1f}; all runs {rates})")
    assert cpu >= TARGET_FPS
