"""The store's task and class ids (:class:`Catalog`), and bringing the store's tasks up to
the workspace's schema.

A workspace reads its catalog on first use; :func:`sync_schema` writes the tasks and
classes that the schema gained (a new workspace, or a ``schema.json`` that added some).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from sqlalchemy import select
from sqlalchemy.orm import Session

from common.errors import TeelabError
from db.models import Task, TaskClass
from labeller.schema import Schema, TaskDef


@dataclass(frozen=True)
class Catalog:
    """Task and class ids of the store."""

    task_ids: dict[str, int]
    task_names: dict[int, str]
    class_ids: dict[tuple[str, str], int]      # (task, class name) -> class id
    class_by_index: dict[tuple[str, int], int]  # (task, 0-based index) -> class id
    classes: dict[int, tuple[str, str, int]]    # class id -> (task, name, index)

    def class_id(self, task: str, name: str) -> int:
        try:
            return self.class_ids[(task, name)]
        except KeyError:
            known = [n for (t, n) in self.class_ids if t == task]
            raise TeelabError(f"unknown class {name!r} for task {task}; known: "
                              f"{', '.join(known)}") from None

    def class_name(self, class_id: int) -> str:
        return self.classes[class_id][1]

    def class_names(self, task: str) -> tuple[str, ...]:
        """A task's class names in their stored (index) order."""
        return tuple(name for t, name, _ in sorted(
            (v for v in self.classes.values() if v[0] == task), key=lambda v: v[2]))


def read_catalog(session: Session) -> Catalog:
    """The task and class ids the store holds."""
    rows = session.execute(select(Task.id, Task.name).order_by(Task.position, Task.id)).all()
    class_rows = session.execute(
        select(TaskClass.id, Task.name, TaskClass.name, TaskClass.index)
        .join(Task, Task.id == TaskClass.task_id)).all()
    return Catalog(
        task_ids={name: tid for tid, name in rows},
        task_names={tid: name for tid, name in rows},
        class_ids={(task, name): cid for cid, task, name, _ in class_rows},
        class_by_index={(task, index): cid for cid, task, _, index in class_rows},
        classes={cid: (task, name, index) for cid, task, name, index in class_rows})


def sync_schema(session: Session, schema: Schema, extra: Sequence[TaskDef] = ()) -> Catalog:
    """Adds the schema's tasks and classes that the store lacks (in a write session);
    refuses a schema that reorders or drops a task's stored classes. ``extra`` tasks (the
    grasp task, whose classes are a profile's actions) keep their stored classes and gain
    the ones the profile adds, in any order."""
    tasks = {t.name: t for t in session.scalars(select(Task))}
    for position, spec in enumerate([*schema.tasks, *extra]):
        task = tasks.get(spec.name)
        if task is not None and spec in extra:
            # A workspace's own grasp profile may name other actions: they come after the
            # stored ones, which stay (their grasps are in the store).
            kept = [c.name for c in task.classes]
            spec = replace(spec, classes=tuple(kept) + tuple(n for n in spec.classes if n not in kept))
        if task is None:
            task = Task(name=spec.name, type=spec.type, shapes=spec.shapes,
                        parent_task=spec.parent, excludes=list(spec.excludes),
                        position=position)
            session.add(task)
            tasks[spec.name] = task
        stored = [c.name for c in task.classes]
        if tuple(stored) != spec.classes[:len(stored)]:
            raise TeelabError(f"task {spec.name}: the store has classes "
                              f"{', '.join(stored)}; the schema may only add classes "
                              "after them")
        for index in range(len(stored), len(spec.classes)):
            task.classes.append(TaskClass(index=index, name=spec.classes[index]))
    session.flush()
    return read_catalog(session)
