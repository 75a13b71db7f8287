"""Task specs: what the model needs to know about one task to build its branch."""

from __future__ import annotations

from dataclasses import dataclass, field

from common.errors import TeelabError

TASK_TYPES = ("detect", "segment", "pose")


@dataclass(frozen=True)
class TaskSpec:
    """One task of a multi-task model.

    ``kpt_shape`` is ``(keypoints, 2 or 3)`` for pose tasks and ``None`` otherwise.
    """

    name: str
    type: str
    classes: tuple[str, ...]
    kpt_shape: tuple[int, int] | None = None
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        if self.type not in TASK_TYPES:
            raise TeelabError(f"task {self.name}: type must be one of {', '.join(TASK_TYPES)}, "
                              f"got {self.type!r}")
        if not self.classes:
            raise TeelabError(f"task {self.name}: needs at least one class")
        if self.type == "pose" and self.kpt_shape is None:
            object.__setattr__(self, "kpt_shape", (17, 3))

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    def to_json(self) -> dict:
        data = {"name": self.name, "type": self.type, "classes": list(self.classes)}
        if self.kpt_shape is not None:
            data["kpt_shape"] = list(self.kpt_shape)
        return data

    @classmethod
    def from_json(cls, data: dict) -> TaskSpec:
        kpt = data.get("kpt_shape")
        return cls(name=data["name"], type=data["type"], classes=tuple(data["classes"]),
                   kpt_shape=tuple(kpt) if kpt else None)


def parse_task_token(token: str, known: dict[str, TaskSpec]) -> TaskSpec:
    """``state`` names a known task; ``coco:segment:80`` makes one with numbered classes."""
    if ":" not in token:
        if token not in known:
            raise TeelabError(f"unknown task {token!r}; known: {', '.join(known)} "
                              "(or give NAME:TYPE:NCLASSES)")
        return known[token]
    parts = token.split(":")
    if len(parts) != 3 or not parts[2].isdigit() or int(parts[2]) < 1:
        raise TeelabError(f"task {token!r} must be NAME:TYPE:NCLASSES, e.g. coco:segment:80")
    name, kind, count = parts[0], parts[1], int(parts[2])
    return TaskSpec(name=name, type=kind, classes=tuple(f"class{i}" for i in range(count)))
