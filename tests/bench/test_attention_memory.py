"""Peak memory of the HyCTAS head at 640 px, batch 8, scale n, on CPU: under 6 GB.

Each case runs in a fresh Python process; its peak resident set (``ru_maxrss``, which
includes the interpreter, torch and the weights) is the number compared. Run with
``TEELAB_BENCH=1 pytest tests/bench/test_attention_memory.py -s``.
"""

import subprocess
import sys

import pytest

from tests.conftest import REPO

LIMIT_MB = 6 * 1024

PROBE = """
import resource, sys, torch
from model.net.build import build_model
from model.net.tasks import TaskSpec
mode, count = sys.argv[1], int(sys.argv[2])
specs = [TaskSpec(f"task{i}", "segment", tuple("abcdefg")) for i in range(count)]
model = build_model(specs, "n", "hyctas")
images = torch.rand(8, 3, 640, 640)
if mode == "eval":
    model.eval()
    with torch.inference_mode():
        out = model(images)
    assert out["task0"]["proto"].shape == (8, 32, 160, 160)
else:
    model.train()
    out = model(images)
    loss = sum(sum(f.mean() for f in o["feats"]) + o["mask_coef"].mean() + o["proto"].mean()
               for o in out.values())
    loss.backward()
    assert model.tasks["task0"].head.refine[0].attention.attention.query.weight.grad is not None
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)
"""


@pytest.mark.slow
@pytest.mark.parametrize("mode,tasks", [("eval", 3), ("train", 1), ("train", 3)])
def test_hyctas_batch8_640_peak_memory(mode, tasks):
    result = subprocess.run([sys.executable, "-c", PROBE, mode, str(tasks)], cwd=REPO,
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-2000:]
    peak_mb = int(result.stdout.split()[-1])
    print(f"\nhyctas n, 640 px, batch 8, {tasks} segment task(s), {mode}: peak RSS {peak_mb} MB")
    assert peak_mb < LIMIT_MB
