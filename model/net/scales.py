"""YOLOv8's compound scaling: depth and width multiples and a channel cap per scale."""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.errors import TeelabError


@dataclass(frozen=True)
class Scale:
    """Turns the base (YOLOv8-l-like) layer sizes into the sizes of one scale."""

    name: str
    depth: float
    width: float
    max_channels: int

    def channels(self, base: int) -> int:
        """Width-scaled channel count, capped, rounded up to a multiple of 8."""
        return math.ceil(min(base, self.max_channels) * self.width / 8) * 8

    def repeats(self, base: int) -> int:
        """Depth-scaled number of repeated blocks, at least one."""
        return max(round(base * self.depth), 1) if base > 1 else base


SCALES: dict[str, Scale] = {
    "n": Scale("n", 0.33, 0.25, 1024),
    "s": Scale("s", 0.33, 0.50, 1024),
    "m": Scale("m", 0.67, 0.75, 768),
    "l": Scale("l", 1.00, 1.00, 512),
    "x": Scale("x", 1.00, 1.25, 512),
}


def get_scale(name: str) -> Scale:
    if name not in SCALES:
        raise TeelabError(f"unknown scale {name!r}; choose one of {', '.join(SCALES)}")
    return SCALES[name]
