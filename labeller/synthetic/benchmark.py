"""The real-texture pile benchmark: piles of the 24 demo photos' garments, never trained on.

The demo photos' looked-over masks (``static/demo``) are cut out and dropped into piles of 2
to 8 on synthetic tables, each garment keeping at least a fifth of itself visible, so the
visible masks, the top/occluded labels and each garment's ``occluded_fraction`` are exact.
The repository ships the generator and its seed, not the images: the same call writes the
same bytes. Every image is in the ``val`` split, so ``teelab eval --data BENCH`` scores all
of it and no training run can take it for training data.
"""

from __future__ import annotations

from pathlib import Path

from labeller.synthetic.paste import PastePool
from labeller.synthetic.scene import PileStyle
from labeller.synthetic.writer import SynthReport, generate_dataset
from static import STATIC_DIR

BENCH_SOURCE = STATIC_DIR / "demo"
BENCH_SEED = 24_2026
BENCH_IMAGES = 120
BENCH_IMGSZ = 640
BENCH_PILE = PileStyle(counts=(2, 8), keep=0.2, spread=0.22)
PRESETS = ("pile-bench",)


def write_pile_benchmark(out: Path, force: bool = False, progress: bool = False,
                         n: int = BENCH_IMAGES) -> SynthReport:
    """Writes the benchmark's dataset folder to ``out`` (``n`` only shrinks it, for tests)."""
    pool = PastePool.from_path(BENCH_SOURCE)
    report = generate_dataset(out, n, seed=BENCH_SEED, imgsz=BENCH_IMGSZ, scenes=["pile"], maker=pool,
                              force=force, progress=progress, source="pile-bench", pile=BENCH_PILE,
                              split="val")
    report.refused.extend(pool.refused)
    report.skipped.extend(pool.skipped)
    return report
