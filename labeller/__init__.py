"""The labelling domain: schema, dataset folders, synthetic piles, edits, review queue."""

from labeller.preannotate import import_predictions, preannotate  # noqa: E402
from labeller.training_set import build_training_set  # noqa: E402

__all__ = ["build_training_set", "import_predictions", "preannotate"]
