"""Label vocabulary of the generated files: task classes from the shipped schema, and the
codes the label maps carry for each part instance."""

from __future__ import annotations

from functools import lru_cache

from labeller.schema import load_profile

STATES = ("flat", "strip", "fold-2", "fold-4", "fold-s", "stack")
SCENE_KINDS = ("single", "gaps", "touching", "same-color", "pile", "side-view")
CONVENTIONS = ("visual", "actual")

# Codes in a part label map (0: no part). Each sleeve is its own instance.
MAP_COLLAR = 1
MAP_SLEEVE_L = 2
MAP_SLEEVE_R = 3
MAP_TOP = 4
MAP_BOTTOM = 5
MAP_CODES = (MAP_COLLAR, MAP_SLEEVE_L, MAP_SLEEVE_R, MAP_TOP, MAP_BOTTOM)
MAP_CLASS = {MAP_COLLAR: "collar", MAP_SLEEVE_L: "sleeve", MAP_SLEEVE_R: "sleeve",
             MAP_TOP: "top-half", MAP_BOTTOM: "bottom-half"}


@lru_cache(maxsize=1)
def schema_classes() -> dict[str, tuple[str, ...]]:
    """Task name -> class names, in category-id order, from the ``tshirt`` schema profile."""
    return {task.name: task.classes for task in load_profile("tshirt").tasks}


def category_id(task: str, name: str) -> int:
    """COCO category id (1-based, schema order) of class ``name`` in ``task``."""
    return schema_classes()[task].index(name) + 1
