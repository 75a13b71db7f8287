"""The queue panel: which queue, where we are in it, how far the workspace is reviewed."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

import viser

from app.ui.text import as_text
from app.ui.views import ImageView
from common.errors import TeelabError
from labeller import locks, queue
from labeller.queue import MODE_HELP, MODES

if TYPE_CHECKING:
    from app.ui.session import AnnotatorSession


def progress_markdown(progress: Mapping[str, tuple[int, int]]) -> str:
    """``progress``: split -> (reviewed, total)."""
    if not progress:
        return "_No images in the store._"
    rows = [f"| {as_text(split)} | {done} / {total} |" for split, (done, total) in progress.items()]
    done = sum(d for d, _ in progress.values())
    total = sum(t for _, t in progress.values())
    rows.append(f"| **all** | **{done} / {total}** |")
    return "| split | reviewed |\n|---|---|\n" + "\n".join(rows)


def order_markdown(mode: str) -> str:
    """The active queue order and what it serves first."""
    return f"**Order:** {as_text(mode)}: {as_text(MODE_HELP.get(mode, ''))}"


def image_markdown(view: ImageView | None, position: str = "") -> str:
    if view is None:
        return "_No image: the queue is empty._"
    return (f"**{as_text(view.file_name)}** {as_text(position)}\n\n{view.width}×{view.height}"
            f" · {as_text(view.split)} · {as_text(view.status)} · v{view.version} · "
            f"{len(view.shapes)} shapes")


class QueuePanel:
    """Mode, next / previous / done, go-to, and reviewed-of-total by split."""

    def __init__(self, gui: viser.GuiApi, act: Callable[..., None], mode: str = "label") -> None:
        with gui.add_folder("Queue"):
            self.image = gui.add_markdown(image_markdown(None))
            self.mode = gui.add_dropdown("Mode", list(MODES), initial_value=mode)
            self.mode.on_update(lambda e: e.client is not None and act("set_mode", self.mode.value))
            self.order = gui.add_markdown(order_markdown(mode))
            self.moves = gui.add_button_group("Move", ["Prev (P)", "Next (N)", "Done (Shift+N)"])
            self.moves.on_click(lambda e: act({"Prev (P)": "previous_image",
                                               "Next (N)": "next_image",
                                               "Done (Shift+N)": "done"}[e.target.value]))
            self.goto = gui.add_text("Go to image", "", hint="file name or image id")
            gui.add_button("Open").on_click(lambda _e: act("open_image", self.goto.value.strip()))
            self.bar = gui.add_progress_bar(0.0)
            self.progress = gui.add_markdown(progress_markdown({}))

    def show_order(self, mode: str) -> None:
        self.order.content = order_markdown(mode)

    def show_image(self, view: ImageView | None, position: str = "") -> None:
        self.image.content = image_markdown(view, position)

    def show_progress(self, progress: Mapping[str, tuple[int, int]]) -> None:
        self.progress.content = progress_markdown(progress)
        total = sum(t for _, t in progress.values())
        done = sum(d for d, _ in progress.values())
        self.bar.value = 100.0 * done / total if total else 0.0


class QueueWalker:
    """Where one annotator is: the queue mode, and the images seen, for "previous".
    Every image it shows is held for the annotator first (the store's lock)."""

    def __init__(self, session: AnnotatorSession, mode: str = "label") -> None:
        self.session = session
        self.mode = mode
        self.history: list[int] = []
        self.position = -1

    @property
    def _current(self) -> list[int]:
        view = self.session.view
        return [view.image_id] if view is not None else []

    def first(self) -> None:
        """Starts in the label queue; where nothing is left to label, in the next mode
        that has an image, and says so."""
        s = self.session
        for mode in (self.mode, *(m for m in MODES if m != self.mode)):
            image_id = queue.next_image(s.ws, s.user, mode)
            if image_id is not None:
                if mode != self.mode:
                    s.notify(f"Nothing in the {self.mode} queue", f"Showing the {mode} queue.")
                    self.mode = s.queue_panel.mode.value = mode
                    s.queue_panel.show_order(mode)
                self.go_to(image_id)
                return
        self._show_empty()

    def next(self, mode: str | None = None, skip: list[int] | None = None) -> bool:
        """Shows the next image of the queue (skipping the one on screen); False if none."""
        s = self.session
        mode = mode or self.mode
        image_id = queue.next_image(s.ws, s.user, mode,
                                    skip=self._current if skip is None else skip)
        if image_id is None:
            if s.view is None:
                self._show_empty()
            s.notify("Queue empty", f"No more images in the {mode} queue.")
            return False
        self.go_to(image_id)
        return True

    def go_to(self, image_id: int) -> None:
        del self.history[self.position + 1:]
        self.history.append(image_id)
        self.position = len(self.history) - 1
        self.session.show(image_id)

    def previous(self) -> None:
        s = self.session
        if self.position <= 0:
            s.notify("At the start", "No earlier image in this session.")
            return
        image_id = self.history[self.position - 1]
        locks.lock_image(s.ws, s.user, image_id)
        self.position -= 1
        s.show(image_id)

    def open(self, text: str) -> None:
        """Opens an image by id; one another annotator holds is refused, and the next one
        in the queue comes instead."""
        s = self.session
        if not text.strip().lstrip("#").isdigit():
            raise TeelabError("give the image id (the number after 'image #')")
        image_id = int(text.strip().lstrip("#"))
        try:
            locks.lock_image(s.ws, s.user, image_id)
        except locks.ImageHeldError as exc:
            s.notify("Image held", f"{exc}. You get the next one instead.", "yellow")
            self.next(skip=[image_id, *self._current])
            return
        self.go_to(image_id)

    def set_mode(self, mode: str) -> None:
        """Switches queue; the image on screen stays eligible (it is held by this user)."""
        self.mode = mode
        self.session.queue_panel.show_order(mode)
        self.next(mode, skip=[])

    def _show_empty(self) -> None:
        self.session.queue_panel.show_image(None)
        self.session.queue_panel.show_progress(self.session.hub.progress())
