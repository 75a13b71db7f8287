"""Where ``Predictor.predict`` spends its time at scoring settings (run with TEELAB_BENCH=1).

The shipped model (3 tasks, 256 px) on the demo photos resized to 640 x 640, conf 0.001
and the 100 best per task and image, as ``teelab predict`` and ``eval`` run it. The
network's share is the time inside the model's forward over the time of ``predict``
(letterbox, NMS, mask decoding and Instance building are the rest). Target: >= 60 %
(69fe63f: under 25 %, most of it decoding masks one instance at a time).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2

from model.predictor import Predictor
from model.threads import apply_thread_policy

STATIC = Path(__file__).resolve().parents[2] / "static"
PHOTOS = 8
ROUNDS = 3


def test_network_takes_most_of_predict_at_scoring_settings():
    threads = apply_thread_policy()
    photos = [cv2.resize(cv2.imread(str(p)), (640, 640))
              for p in sorted((STATIC / "demo" / "images").glob("*.jpg"))[:PHOTOS]]
    predictor = Predictor(str(STATIC / "models" / "teelab-tshirt-n"), conf=0.001, max_det=100,
                          batch_size=4)
    forward = predictor.model.forward
    inside = [0.0]

    def timed_forward(*args, **kwargs):
        start = time.perf_counter()
        try:
            return forward(*args, **kwargs)
        finally:
            inside[0] += time.perf_counter() - start

    predictor.model.forward = timed_forward
    predictor.predict(photos[:4])  # warm-up
    shares, rates = [], []
    for _ in range(ROUNDS):
        inside[0] = 0.0
        start = time.perf_counter()
        results = predictor.predict(photos)
        total = time.perf_counter() - start
        shares.append(inside[0] / total)
        rates.append(len(photos) / total)
    instances = sum(len(v) for r in results for v in r.values())
    print(f"\nload average {os.getloadavg()}, {threads} threads; {instances} instances on "
          f"{PHOTOS} photos; network share per round {[f'{s:.0%}' for s in shares]}, "
          f"images/s {[round(r, 2) for r in rates]}")
    assert instances > 100 * PHOTOS  # scoring settings: ~100 a task and image
    assert max(shares) >= 0.6
