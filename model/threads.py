"""How many CPU threads torch and OpenCV get: never more than the machine has free.

torch's default is one thread per core. On a machine where other processes already use
the cores (the UI server beside the retrain job, a browser, a second training run) every
parallel region then waits at its barrier for a thread that is not scheduled, and a step
runs many times slower than on one thread (issue 19 measured 95 s against 17 s an epoch).
The policy:

- ``--threads N`` (or ``OMP_NUM_THREADS``) is obeyed as given;
- otherwise the cores this process may run on that were idle over the last quarter of a
  second (from ``/proc/stat``), rounded, at least 1. The load average would be simpler,
  but it trails a change by a minute: a run started just after a competitor would take
  every core;
- OpenMP threads sleep when they wait instead of spinning (``OMP_WAIT_POLICY=PASSIVE``),
  so that a guess that the load later proves wrong costs little. The runtime reads this
  once, when torch first starts it, so :func:`prefer_passive_waiting` must run before
  torch is imported: the ``teelab`` entry point does it.
"""

from __future__ import annotations

import os
import time

# How long the idle cores are watched before a thread count is chosen.
SAMPLE_SECONDS = 0.25


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, e.g. under taskset or a cgroup)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _idle_and_total(cpus: set[int]) -> tuple[int, int]:
    """Idle (idle + iowait) and total clock ticks so far of ``cpus``, from /proc/stat."""
    idle = total = 0
    with open("/proc/stat", encoding="ascii") as handle:
        for line in handle:
            name, *values = line.split()
            if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cpus:
                ticks = [int(v) for v in values[:8]]
                idle += ticks[3] + ticks[4]
                total += sum(ticks)
    return idle, total


def free_cores(sample_seconds: float = SAMPLE_SECONDS) -> float:
    """How many of this process's cores sat idle over the last ``sample_seconds``; where
    /proc/stat cannot be read, the cores less the 1-minute load average."""
    cores = usable_cores()
    try:
        cpus = os.sched_getaffinity(0)
        idle0, total0 = _idle_and_total(cpus)
        time.sleep(sample_seconds)
        idle1, total1 = _idle_and_total(cpus)
    except (OSError, AttributeError, ValueError):
        return max(0.0, cores - os.getloadavg()[0])
    if total1 <= total0:
        return float(cores)
    return cores * (idle1 - idle0) / (total1 - total0)


def pick_threads(requested: int | None = None, cores: int | None = None,
                 free: float | None = None) -> int:
    """The thread count the policy gives (see the module docstring). ``cores`` and
    ``free`` (idle cores) default to this machine's; they are arguments so the rule can
    be tested."""
    if requested:
        return max(1, int(requested))
    from_env = os.environ.get("OMP_NUM_THREADS", "")
    if from_env.isdigit() and int(from_env) > 0:
        return int(from_env)
    cores = usable_cores() if cores is None else cores
    free = free_cores() if free is None else free
    return max(1, min(cores, int(free + 0.5)))


def prefer_passive_waiting() -> None:
    """Sets ``OMP_WAIT_POLICY=PASSIVE`` for this process and its children, unless the
    user set a policy. Effective only before torch starts its OpenMP runtime."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def apply_thread_policy(requested: int | None = None) -> int:
    """Gives torch and OpenCV the policy's thread count; returns it."""
    import cv2
    import torch

    threads = pick_threads(requested)
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    return threads
