"""A pool of real cloth patches cut from the top garments of a labelled dataset folder.

Synthetic shirts drawn from it carry real fabric in every state, not only the ``flat`` the
photos show (see :mod:`labeller.synthetic.cloth`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labeller.synthetic.cloth import Patch, patch_of
from labeller.synthetic.paste import PastePool


class TexturePool:
    """Fabric patches to draw synthetic shirts with (a :class:`~labeller.synthetic.cloth.PatchSource`)."""

    def __init__(self, patches: list[Patch]):
        if not patches:
            raise ValueError("no fabric patch large enough")
        self.patches = patches

    @classmethod
    def from_path(cls, dataset: Path) -> TexturePool:
        """Patches of every top garment in a labelled dataset folder (as copy-paste reads it)."""
        pool = PastePool.from_path(Path(dataset))
        patches = (patch_of(cut.rgb, cut.mask) for cut in pool.cutouts)
        return cls([p for p in patches if p is not None])

    def sample(self, rng: np.random.Generator) -> Patch:
        return self.patches[int(rng.integers(len(self.patches)))]
