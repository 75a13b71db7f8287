"""One consistency finding on an image, as :mod:`labeller.consistency` computes it and the
image's summary row keeps it (computed once per write, read back as it is)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Finding:
    kind: str                  # one of labeller.consistency.KINDS
    shape_ids: tuple[int, ...]
    message: str

    def to_json(self) -> dict:
        return {"kind": self.kind, "shape_ids": list(self.shape_ids), "message": self.message}

    @classmethod
    def from_json(cls, stored: dict) -> Finding:
        return cls(str(stored["kind"]), tuple(int(i) for i in stored["shape_ids"]),
                   str(stored["message"]))
