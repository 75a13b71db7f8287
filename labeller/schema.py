"""The label schema: the ``tshirt`` profile from ``static/schema``, plus any tasks a
workspace adds in its own ``schema.json``.

A workspace file looks like ``{"tasks": [{"name": "dirt", "type": "detect", "classes":
["stain"], "shapes": "own"}], "parts_convention": "actual"}``. Its tasks come after the
profile's, and a task it names again must keep the profile's classes in their order
(it may append classes).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import TeelabError
from model.net.tasks import TaskSpec

PROFILES = Path(__file__).resolve().parents[1] / "static" / "schema"
WORKSPACE_SCHEMA = "schema.json"
PARTS_CONVENTIONS = ("visual", "actual")
# The kind of a store task whose shapes are points, not polygons (grasp points). Such a
# task is derived from the model's instances: it is not in the schema and never trained.
KEYPOINTS = "keypoints"


@dataclass(frozen=True)
class TaskDef:
    """One task: ``shapes`` is ``"own"`` or the task whose shapes it labels; ``parent`` is
    the task whose shapes hold this task's shapes; ``excludes`` are classes of the labelled
    task that this task skips."""

    name: str
    type: str
    classes: tuple[str, ...]
    shapes: str = "own"
    parent: str | None = None
    excludes: tuple[str, ...] = ()

    @property
    def owns_shapes(self) -> bool:
        return self.shapes == "own"

    def spec(self) -> TaskSpec:
        return TaskSpec(name=self.name, type=self.type, classes=self.classes)

    def to_json(self) -> dict:
        data = {"name": self.name, "type": self.type, "classes": list(self.classes),
                "shapes": self.shapes}
        if self.parent:
            data["parent"] = self.parent
        if self.excludes:
            data["excludes"] = list(self.excludes)
        return data


@dataclass(frozen=True)
class Schema:
    profile: str
    parts_convention: str
    tasks: tuple[TaskDef, ...] = field(default_factory=tuple)

    def task(self, name: str) -> TaskDef:
        for task in self.tasks:
            if task.name == name:
                return task
        raise TeelabError(f"unknown task {name!r}; known: {', '.join(self.names)}")

    @property
    def names(self) -> list[str]:
        return [task.name for task in self.tasks]

    def specs(self) -> list[TaskSpec]:
        return [task.spec() for task in self.tasks]

    # The roles the consistency checks and the queue read. They are found from the
    # structure, not the names, so a workspace schema with other names still works.
    @property
    def garment_task(self) -> TaskDef | None:
        return next((t for t in self.tasks if t.owns_shapes and t.parent is None), None)

    @property
    def layer_task(self) -> TaskDef | None:
        garment = self.garment_task
        return next((t for t in self.tasks if garment and t.shapes == garment.name
                     and {"top", "occluded"} <= set(t.classes)), None)

    @property
    def parts_task(self) -> TaskDef | None:
        garment = self.garment_task
        return next((t for t in self.tasks if garment and t.parent == garment.name), None)

    def to_json(self) -> dict:
        return {"profile": self.profile, "parts_convention": self.parts_convention,
                "tasks": [task.to_json() for task in self.tasks]}


def _task_from_json(data: dict, where: str) -> TaskDef:
    try:
        task = TaskDef(name=str(data["name"]), type=str(data["type"]),
                       classes=tuple(str(c) for c in data["classes"]),
                       shapes=str(data.get("shapes", "own")), parent=data.get("parent"),
                       excludes=tuple(data.get("excludes", ())))
    except (KeyError, TypeError) as exc:
        raise TeelabError(f"{where}: a task needs name, type and classes ({exc})") from None
    task.spec()  # validates the type and the classes
    if len(set(task.classes)) != len(task.classes):
        raise TeelabError(f"{where}: task {task.name} lists a class twice")
    return task


def _read(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise TeelabError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise TeelabError(f"{path}: a schema file holds one JSON object")
    return data


def load_profile(profile: str = "tshirt") -> Schema:
    path = PROFILES / f"{profile}.json"
    if not path.is_file():
        raise TeelabError(f"unknown schema profile {profile!r}")
    data = _read(path)
    tasks = tuple(_task_from_json(t, str(path)) for t in data["tasks"])
    return Schema(profile=data.get("profile", profile),
                  parts_convention=data.get("parts_convention", "visual"), tasks=tasks)


def load_schema(workspace: Path | None = None) -> Schema:
    """The profile, extended by ``WORKSPACE/schema.json`` where that file exists."""
    extra_path = Path(workspace) / WORKSPACE_SCHEMA if workspace else None
    extra = _read(extra_path) if extra_path and extra_path.is_file() else {}
    base = load_profile(extra.get("profile", "tshirt"))
    tasks = {task.name: task for task in base.tasks}
    for item in extra.get("tasks", []):
        task = _task_from_json(item, str(extra_path))
        old = tasks.get(task.name)
        if old and task.classes[:len(old.classes)] != old.classes:
            raise TeelabError(f"{extra_path}: task {task.name} must keep the classes "
                              f"{', '.join(old.classes)} in that order (it may add classes)")
        tasks[task.name] = task
    convention = extra.get("parts_convention", base.parts_convention)
    if convention not in PARTS_CONVENTIONS:
        raise TeelabError(f"parts_convention must be visual or actual, got {convention!r}")
    schema = Schema(profile=base.profile, parts_convention=convention, tasks=tuple(tasks.values()))
    for task in schema.tasks:
        for ref in (None if task.owns_shapes else task.shapes, task.parent):
            if ref is not None and ref not in tasks:
                raise TeelabError(f"task {task.name} refers to unknown task {ref!r}")
    return schema
