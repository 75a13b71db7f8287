"""The gate a run's candidate passes before it replaces the active version: the scores
(:func:`labeller.promotion.decide`), and what the workspace did while the run trained."""

from __future__ import annotations

from labeller.promotion import GateDecision, decide
from labeller.versions import active_model_version
from labeller.workspace import Workspace


def gate(ws: Workspace, base: str | None, candidate: dict, active: dict, tasks: list[str],
         threshold: float) -> GateDecision:
    """Whether the candidate fine-tuned from version ``base`` (None: not from the active
    version) replaces the active one; ``candidate`` and ``active`` are eval-shaped metrics
    on the same frozen validation split."""
    if base is None:
        if active_model_version(ws) is None:
            return GateDecision(True, "promoted: the workspace had no active version",
                                threshold)
        return GateDecision(False, "kept as candidate: trained without --from-active, "
                            "so it was not compared with the active version", threshold)
    decision = decide(candidate, active, tasks, threshold)
    now_active = active_model_version(ws)
    if decision.promote and (now_active is None or now_active.name != base):
        moved = now_active.name if now_active else "none"
        return GateDecision(False, f"kept as candidate: the active version changed from "
                            f"{base} to {moved} while this run trained", threshold,
                            decision.tasks)
    return decision
