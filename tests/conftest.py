"""Shared fixtures: the teelab command run as a real subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from model.threads import prefer_passive_waiting

# Before any test imports torch: on a shared CPU, spinning OpenMP threads slow every
# forward pass many times over (see model.threads).
prefer_passive_waiting()

REPO = Path(__file__).resolve().parents[1]


def run_teelab(*args: str, cwd: Path | None = None, timeout: float = 600,
               env: dict | None = None) -> subprocess.CompletedProcess:
    """Runs ``python -m app.cli ARGS`` and captures its output."""
    return subprocess.run([sys.executable, "-m", "app.cli", *map(str, args)], cwd=cwd or REPO,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def teelab_here(capsys, *args) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``teelab ARGS`` run in this process, which spares a
    torch import per case; argparse's own errors exit through SystemExit."""
    from app.cli import main

    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def teelab():
    return run_teelab

# Benchmarks time things; CI never runs them. Run them with TEELAB_BENCH=1 pytest tests/bench.
collect_ignore = [] if os.environ.get("TEELAB_BENCH") else ["bench"]
