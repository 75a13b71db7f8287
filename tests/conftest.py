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


# The longest modules in CI (pytest --durations, 2-vCPU VM), longest first: they start at
# once, and the short ones fill in behind them.
LONGEST_FIRST = ("tests/model/test_learning.py", "tests/browser/test_readme_fresh_clone.py",
                 "tests/labeller/test_model_card.py", "tests/app/test_retrain.py",
                 "tests/browser/test_retrain_responsive.py")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """LONGEST_FIRST, then the other modules holding a ``slow`` test, then the rest; each
    module's tests kept together and in order. The workers take modules in this order
    (``--dist loadscope``), so the minutes-long ones do not start near the end while the
    other worker idles."""
    slow = {item.nodeid.split("::")[0] for item in items if item.get_closest_marker("slow")}

    def rank(item: pytest.Item) -> tuple[int, int]:
        module = item.nodeid.split("::")[0]
        if module in LONGEST_FIRST:
            return 0, LONGEST_FIRST.index(module)
        return (1 if module in slow else 2), 0

    items.sort(key=rank)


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
