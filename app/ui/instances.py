"""The instance panel: the selected shape's labels for every task (class, score, source,
status), a class dropdown per task, review buttons, the pile order, the image-wide
"accept above a score", the consistency findings, and the labels for a shape being drawn.

Panels only show state and report clicks; the session decides what they mean. A
dropdown change the server makes itself arrives with ``event.client is None`` and is
ignored, so refreshing a panel never writes to the store.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import viser

from app.ui.actions import Action
from app.ui.text import as_text
from app.ui.views import FindingView, ImageView, ShapeView

NO_SELECTION = "_Click a shape to select it._"
REVIEW_BUTTONS = {"Accept": Action.ACCEPT, "Reject": Action.REJECT,
                  "Accept task": Action.ACCEPT_TASK, "Reject task": Action.REJECT_TASK}
PILE_BUTTONS = {"Bring to top": Action.BRING_TO_TOP, "Send down": Action.SEND_DOWN,
                "Delete": Action.DELETE_SHAPE}


@dataclass
class DraftLabels:
    """Labels a new polygon gets when Enter closes it."""

    kind: str  # "garment" or "part"
    classes: dict[str, str]  # task -> class name
    garment_id: int | None = None


def label_table(shape: ShapeView, tasks: Sequence[str]) -> str:
    rows = []
    for task in tasks:
        label = shape.label(task)
        if label is None:
            continue
        score = "–" if label.score is None else f"{label.score:.2f}"
        rows.append(f"| {as_text(task)} | **{as_text(label.class_name)}** | {score} | "
                    f"{as_text(label.source)} | {as_text(label.status)} |")
    kind = "part" if shape.parent_id is not None else "garment"
    head = f"**Shape #{shape.shape_id}** · {kind}"
    if shape.parent_id is not None:
        head += f" of #{shape.parent_id}"
    table = "| task | class | score | from | status |\n|---|---|---|---|---|\n" + "\n".join(rows)
    return f"{head}\n\n{table}"


class InstancePanel:
    """GUI handles for the selection and the image's review actions, for one client."""

    def __init__(self, gui: viser.GuiApi, task_classes: dict[str, Sequence[str]],
                 shape_tasks: dict[str, Sequence[str]], act: Callable[..., None]) -> None:
        """``shape_tasks``: owning task -> the tasks that label its shapes (state -> state,
        layer). ``act(action, *args)`` runs a session action."""
        self.gui = gui
        self.task_classes = task_classes
        self.shape_tasks = shape_tasks
        self._act = act
        with gui.add_folder("Selection"):
            self.summary = gui.add_markdown(NO_SELECTION)
            self.dropdowns: dict[str, viser.GuiDropdownHandle] = {}
            for task, classes in task_classes.items():
                dropdown = gui.add_dropdown(task, list(classes), visible=False)
                dropdown.on_update(self._relabelled(task))
                self.dropdowns[task] = dropdown
            self.review = gui.add_button_group("Review", list(REVIEW_BUTTONS), visible=False)
            self.review.on_click(self._reviewed)
            self.pile = gui.add_button_group("Pile", list(PILE_BUTTONS), visible=False)
            self.pile.on_click(self._piled)
        with gui.add_folder("Image review"):
            self.threshold = gui.add_slider("Min score", 0.0, 1.0, 0.05, 0.5)
            gui.add_button("Accept all above min score").on_click(
                lambda _e: self._act(Action.ACCEPT_ABOVE, float(self.threshold.value)))
            self.findings_note = gui.add_markdown("")
            self.findings_folder = gui.add_folder(None)
            self._finding_buttons: list = []
        with gui.add_folder("New shape", visible=False) as self.draft_folder:
            gui.add_markdown("Click points on the image; **Enter** closes, **Esc** cancels.")
            self.draft_kind = gui.add_dropdown("Kind", ["garment", "part"])
            self.draft_kind.on_update(self._draft_kind_changed)
            self.draft_classes = {
                task: gui.add_dropdown(f"new {task}", list(classes))
                for task, classes in task_classes.items()}
            self.draft_garment = gui.add_dropdown("in garment", ["(none)"], visible=False)
            self.draft_points = gui.add_markdown("0 points")
        self._garment_task, self._parts_task = self._roles()
        self._draft_kind_changed(None)

    def _roles(self) -> tuple[str | None, str | None]:
        owners = list(self.shape_tasks)
        return (owners[0] if owners else None, owners[1] if len(owners) > 1 else None)

    # -- callbacks ---------------------------------------------------------------------
    def _relabelled(self, task: str):
        def on_update(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self._act(Action.RELABEL, task, self.dropdowns[task].value)
        return on_update

    def _reviewed(self, event: viser.GuiEvent) -> None:
        self._act(REVIEW_BUTTONS[event.target.value])

    def _piled(self, event: viser.GuiEvent) -> None:
        self._act(PILE_BUTTONS[event.target.value])

    def _draft_kind_changed(self, _event) -> None:
        part = self.draft_kind.value == "part"
        for task, dropdown in self.draft_classes.items():
            owner = self._owner_of(task)
            dropdown.visible = (owner == self._parts_task) == part
        self.draft_garment.visible = part

    def _owner_of(self, task: str) -> str | None:
        return next((o for o, tasks in self.shape_tasks.items() if task in tasks), None)

    # -- refresh -----------------------------------------------------------------------
    def show(self, view: ImageView | None, shape: ShapeView | None) -> None:
        """Shows the selected shape (or none) and the image's findings."""
        if shape is None:
            self.summary.content = NO_SELECTION
        else:
            self.summary.content = label_table(shape, list(self.task_classes))
        tasks = self.shape_tasks.get(shape.task, ()) if shape is not None else ()
        for task, dropdown in self.dropdowns.items():
            label = shape.label(task) if shape is not None else None
            dropdown.visible = task in tasks
            if label is not None and label.class_name in dropdown.options:
                dropdown.value = label.class_name
        self.review.visible = shape is not None
        self.pile.visible = shape is not None
        if view is not None:
            self._show_findings(view.findings)

    def _show_findings(self, findings: Sequence[FindingView]) -> None:
        for button in self._finding_buttons:
            button.remove()
        self._finding_buttons = []
        self.findings_note.content = (f"**{len(findings)} consistency finding(s)** – click one "
                                      "to select its shapes:" if findings
                                      else "No consistency findings.")
        for index, finding in enumerate(findings[:20]):
            ids = ", ".join(f"#{i}" for i in finding.shape_ids)
            with self.findings_folder:
                button = self.gui.add_button(f"{finding.kind}: {ids}", hint=finding.message)
            button.on_click(lambda _e, i=index: self._act(Action.SELECT_FINDING, i))
            self._finding_buttons.append(button)

    def show_draft(self, drawing: bool, points: int, garments: Sequence[ShapeView]) -> None:
        self.draft_folder.visible = drawing
        if not drawing:
            return
        self.draft_points.content = f"{points} point(s)"
        options = ["(none)"] + [self._garment_option(g) for g in garments]
        if tuple(self.draft_garment.options) != tuple(options):
            self.draft_garment.options = options

    def _garment_option(self, garment: ShapeView) -> str:
        label = garment.label(garment.task)
        return f"#{garment.shape_id} {label.class_name if label else ''}".strip()

    def draft_labels(self) -> DraftLabels:
        kind = self.draft_kind.value
        part = kind == "part"
        classes = {task: d.value for task, d in self.draft_classes.items()
                   if (self._owner_of(task) == self._parts_task) == part}
        garment = self.draft_garment.value
        garment_id = int(garment.split()[0][1:]) if garment.startswith("#") else None
        return DraftLabels(kind=kind, classes=classes, garment_id=garment_id)

    def set_draft_class(self, task: str, class_name: str) -> None:
        if task in self.draft_classes:
            self.draft_classes[task].value = class_name

    def set_draft_kind(self, kind: str, garment_id: int | None = None) -> None:
        self.draft_kind.value = kind
        self._draft_kind_changed(None)
        if garment_id is not None:
            match = next((o for o in self.draft_garment.options
                          if o.startswith(f"#{garment_id} ") or o == f"#{garment_id}"), None)
            if match:
                self.draft_garment.value = match
