"""How many CPU threads torch and OpenCV get: never more than the machine has free.

torch's default is one thread per core. On a machine where other processes already use
the cores (the UI server beside the retrain job, a browser, a second training run) every
parallel region then waits at its barrier for a thread that is not scheduled, and a step
runs many times slower than on one thread (issue 19 measured 95 s against 17 s an epoch).
The policy:

- ``--threads N`` (or ``OMP_NUM_THREADS``) is obeyed as given;
- otherwise the cores this process may run on, less the load the rest of the machine
  puts on them (the 1-minute load average), rounded, at least 1;
- OpenMP threads sleep when they wait instead of spinning (``OMP_WAIT_POLICY=PASSIVE``),
  so that a guess that the load later proves wrong costs little. The runtime reads this
  once, when torch first starts it, so :func:`prefer_passive_waiting` must run before
  torch is imported: the ``teelab`` entry point does it.
"""

from __future__ import annotations

import os


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, e.g. under taskset or a cgroup)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def pick_threads(requested: int | None = None, cores: int | None = None,
                 load: float | None = None) -> int:
    """The thread count the policy gives (see the module docstring). ``cores`` and
    ``load`` default to this machine's; they are arguments so the rule can be tested."""
    if requested:
        return max(1, int(requested))
    from_env = os.environ.get("OMP_NUM_THREADS", "")
    if from_env.isdigit() and int(from_env) > 0:
        return int(from_env)
    cores = usable_cores() if cores is None else cores
    if load is None:
        load = os.getloadavg()[0]
    return max(1, min(cores, int(cores - load + 0.5)))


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
