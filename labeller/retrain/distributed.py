"""Training one run under ``torchrun``: every rank reads the run's saved config
(``python -m model.train.rank CONFIG.json``), and this process turns the epochs the ranks
finish (``metrics.jsonl``) into the run's progress."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from common.errors import TeelabError
from model.train.metrics_log import metrics_path, read_metrics

if TYPE_CHECKING:
    from model.train.loop import TrainConfig

POLL_S = 2.0


def train_distributed(config: TrainConfig, config_file: Path, nproc: int, log_file: Path,
                      on_progress: Callable[[dict], None]) -> Path:
    """Trains ``config`` (saved as ``config_file``) with ``nproc`` processes; returns the
    best checkpoint (NAME without suffix). Raises TeelabError where torchrun fails."""
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone",
               f"--nproc-per-node={nproc}", "-m", "model.train.rank", str(config_file)]
    log = open(log_file, "ab")  # noqa: SIM115 (the child holds it)
    child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                             preexec_fn=_die_with_parent)
    metrics, started = metrics_path(config.out), time.monotonic()
    try:
        while child.poll() is None:
            time.sleep(POLL_S)
            done = len(read_metrics(metrics))
            elapsed = time.monotonic() - started
            eta = elapsed / done * (config.epochs - done) if done else 0.0
            # Steps count epochs here: the ranks report nothing finer to this process.
            on_progress({"epoch": done, "epochs": config.epochs, "step": done,
                         "steps": config.epochs, "eta_s": eta})
    except BaseException:
        child.terminate()
        child.wait(timeout=60)
        raise
    finally:
        log.close()
    if child.returncode:
        raise TeelabError(f"training under torchrun failed (exit {child.returncode}); "
                          f"see {log_file}")
    return Path(config.out) / "best"


def _die_with_parent() -> None:
    """In the torchrun child: get SIGTERM when the run's process dies (Linux), so a killed
    run never leaves workers training."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
