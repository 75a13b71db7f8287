"""The review queue on a store of 100 000 images and 1 000 000 shapes.

Run with ``TEELAB_BENCH=1 .venv/bin/python -m pytest tests/bench/test_queue_bench.py -s``
(``TEELAB_PG_FSYNC=on`` makes the PostgreSQL server sync like a real one). Each
``next_image`` call is timed end to end: the indexed candidate query, plus the
conditional UPDATE that takes the lock and its commit. Printed: p50/p95/max per mode.

The store is generated with bulk inserts. Its per-image summary columns are drawn from
plausible distributions instead of computed from the shapes (computing 100 000 summaries
would take minutes and time nothing the queue does): 30 % reviewed, 20 % with occluded
garments, 5 % with errors, uncertainty and doubt uniform, diverse and mix ranks a random
permutation, 50 images held by other annotators. Every mode of ``labeller.queue.MODES`` is
timed, the learning orders (``uncertain``, ``diverse``, ``mix``) included.
"""

from __future__ import annotations

import json
import os
import random
import statistics
import time
from datetime import timedelta

from sqlalchemy import insert

from common.clock import utcnow
from db.models import Image, Label, Shape
from labeller.queue import MODES, next_image
from labeller.workspace import Workspace
from tests.store_support import db_url  # noqa: F401

IMAGES = int(os.environ.get("TEELAB_BENCH_IMAGES", 100_000))
SHAPES_PER_IMAGE = 10
CALLS = 300
USERS = 5
P95_LIMIT_MS = 50.0
CHUNK = 5000


def _fill(ws: Workspace, seed: int = 0) -> None:
    rng = random.Random(seed)
    now = utcnow()
    state = ws.catalog.task_ids["state"]
    classes = [ws.catalog.class_id("state", c) for c in ("flat", "strip", "stack")]
    ring = [[10.0, 10.0, 90.0, 10.0, 90.0, 70.0, 10.0, 70.0]]
    shape_id = label_id = 0
    ranks, mix_ranks = list(range(IMAGES)), list(range(IMAGES))  # as a ranking pass leaves them
    rng.shuffle(ranks)
    rng.shuffle(mix_ranks)
    for start in range(0, IMAGES, CHUNK):
        images, shapes, labels = [], [], []
        for image_id in range(start + 1, min(start + CHUNK, IMAGES) + 1):
            reviewed = rng.random() < 0.3
            held = image_id % (IMAGES // 50) == 7
            images.append({
                "id": image_id, "sha256": f"{image_id:064x}", "file_name": f"img_{image_id}.jpg",
                "media_name": f"{image_id:064x}.jpg", "width": 1280, "height": 960,
                "size_bytes": 200_000, "split": None,
                "status": "reviewed" if reviewed else "unreviewed", "version": 1,
                "locked_by": "someone-else" if held else None,
                "locked_until": now + timedelta(hours=1) if held else None,
                "model_version_id": None, "created_at": now, "n_shapes": SHAPES_PER_IMAGE,
                "n_proposed": 0 if reviewed else SHAPES_PER_IMAGE,
                "n_occluded": rng.randint(1, 4) if rng.random() < 0.2 else 0,
                "uncertainty": rng.random(), "n_disagreements": 0,
                "n_findings": rng.randint(1, 3) if rng.random() < 0.05 else 0,
                "summary_version": 1, "doubt": rng.random(),
                "diverse_rank": ranks[image_id - 1], "mix_rank": mix_ranks[image_id - 1]})
            images[-1]["error_count"] = images[-1]["n_findings"]
            for _ in range(SHAPES_PER_IMAGE):
                shape_id += 1
                label_id += 1
                shapes.append({"id": shape_id, "image_id": image_id, "task_id": state,
                               "parent_id": None, "polygon": ring, "bbox_x": 10.0,
                               "bbox_y": 10.0, "bbox_w": 80.0, "bbox_h": 60.0, "area": 4800.0,
                               "layer_order": None, "source": "model", "status": "proposed",
                               "model_version_id": None, "score": rng.random(),
                               "model_polygon": None, "created_by": None, "created_at": now,
                               "updated_at": now})
                labels.append({"id": label_id, "shape_id": shape_id, "task_id": state,
                               "class_id": rng.choice(classes), "source": "model",
                               "status": "proposed", "model_version_id": None,
                               "score": shapes[-1]["score"], "proposed_class_id": None,
                               "polygon": None, "updated_by": None, "updated_at": now})
        with ws.write() as session:
            session.execute(insert(Image), images)
            session.execute(insert(Shape), shapes)
            session.execute(insert(Label), labels)
    if ws.engine.dialect.name == "postgresql":
        with ws.engine.begin() as conn:
            for table in ("images", "shapes", "labels"):
                conn.exec_driver_sql(f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), "
                                     f"(SELECT max(id) FROM {table}))")
            conn.exec_driver_sql("ANALYZE")
    else:
        with ws.engine.begin() as conn:
            conn.exec_driver_sql("ANALYZE")


def test_next_image_p95_under_50_ms(tmp_path, db_url):  # noqa: F811
    ws = Workspace.create(tmp_path / "ws", db_url)
    started = time.perf_counter()
    _fill(ws)
    fill_s = time.perf_counter() - started
    results = {}
    for mode in MODES:
        history = {f"user{u}": [] for u in range(USERS)}
        timings = []
        for call in range(CALLS):
            user = f"user{call % USERS}"
            t0 = time.perf_counter()
            image_id = next_image(ws, user, mode, skip=history[user][-20:])
            timings.append((time.perf_counter() - t0) * 1000)
            assert image_id is not None
            history[user].append(image_id)
        timings.sort()
        results[mode] = {"p50_ms": round(statistics.median(timings), 2),
                         "p95_ms": round(timings[int(0.95 * len(timings)) - 1], 2),
                         "max_ms": round(timings[-1], 2)}
    ws.close()
    print(json.dumps({"backend": "postgresql" if db_url else "sqlite", "images": IMAGES,
                      "shapes": IMAGES * SHAPES_PER_IMAGE, "fill_s": round(fill_s, 1),
                      "calls_per_mode": CALLS, "modes": results}))
    for mode, numbers in results.items():
        assert numbers["p95_ms"] < P95_LIMIT_MS, (mode, numbers)
