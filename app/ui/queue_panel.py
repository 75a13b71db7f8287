"""The queue panel: which queue, where we are in it, how far the workspace is reviewed."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import viser

from app.ui.actions import Action
from app.ui.text import as_text
from app.ui.views import ImageView, Notice
from common.errors import TeelabError
from labeller import locks, queue
from labeller.queue import MODE_HELP, MODES
from labeller.workspace import Workspace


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


MOVE_BUTTONS = {"Prev (P)": Action.PREVIOUS_IMAGE, "Next (N)": Action.NEXT_IMAGE,
                "Done (Shift+N)": Action.DONE}


class QueuePanel:
    """Mode, next / previous / done, go-to, and reviewed-of-total by split."""

    def __init__(self, gui: viser.GuiApi, act: Callable[..., None], mode: str = "label") -> None:
        with gui.add_folder("Queue"):
            self.image = gui.add_markdown(image_markdown(None))
            self.mode = gui.add_dropdown("Mode", list(MODES), initial_value=mode)
            self.mode.on_update(
                lambda e: e.client is not None and act(Action.SET_MODE, self.mode.value))
            self.order = gui.add_markdown(order_markdown(mode))
            self.moves = gui.add_button_group("Move", list(MOVE_BUTTONS))
            self.moves.on_click(lambda e: act(MOVE_BUTTONS[e.target.value]))
            self.goto = gui.add_text("Go to image", "", hint="file name or image id")
            gui.add_button("Open").on_click(
                lambda _e: act(Action.OPEN_IMAGE, self.goto.value.strip()))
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


@dataclass(frozen=True)
class Move:
    """What a step through the queue asks the screen to show: an image (already held for
    the annotator), or the empty queue, or nothing new; notices to show either way."""

    image_id: int | None = None
    empty: bool = False
    notices: tuple[Notice, ...] = ()
    mode: str | None = None  # the queue mode the walker switched to, for the dropdown


class QueueWalker:
    """Where one annotator is: the queue mode, and the images seen, for "previous".
    Every image it hands out is held for the annotator first (the store's lock). It only
    keeps state and returns :class:`Move`; the session shows it."""

    def __init__(self, ws: Workspace, user: str, mode: str = "label") -> None:
        self.ws, self.user = ws, user
        self.mode = mode
        self.history: list[int] = []
        self.position = -1

    def first(self) -> Move:
        """Starts in the label queue; where nothing is left to label, in the next mode
        that has an image, and says so."""
        for mode in (self.mode, *(m for m in MODES if m != self.mode)):
            image_id = queue.next_image(self.ws, self.user, mode)
            if image_id is not None:
                if mode == self.mode:
                    return self._go_to(image_id)
                notice = Notice(f"Nothing in the {self.mode} queue", f"Showing the {mode} queue.")
                self.mode = mode
                return replace(self._go_to(image_id), mode=mode, notices=(notice,))
        return Move(empty=True)

    def next(self, on_screen: int | None, mode: str | None = None,
             skip: list[int] | None = None) -> Move:
        """The next image of the queue, skipping ``on_screen`` (unless ``skip`` says what
        to skip); where there is none, the empty queue or nothing new."""
        mode = mode or self.mode
        if skip is None:
            skip = [] if on_screen is None else [on_screen]
        image_id = queue.next_image(self.ws, self.user, mode, skip=skip)
        if image_id is None:
            return Move(empty=on_screen is None, notices=(
                Notice("Queue empty", f"No more images in the {mode} queue."),))
        return self._go_to(image_id)

    def _go_to(self, image_id: int) -> Move:
        del self.history[self.position + 1:]
        self.history.append(image_id)
        self.position = len(self.history) - 1
        return Move(image_id=image_id)

    def previous(self) -> Move:
        if self.position <= 0:
            return Move(notices=(Notice("At the start", "No earlier image in this session."),))
        image_id = self.history[self.position - 1]
        locks.lock_image(self.ws, self.user, image_id)
        self.position -= 1
        return Move(image_id=image_id)

    def open(self, text: str, on_screen: int | None) -> Move:
        """Opens an image by id; one another annotator holds is refused, and the next one
        in the queue comes instead."""
        if not text.strip().lstrip("#").isdigit():
            raise TeelabError("give the image id (the number after 'image #')")
        image_id = int(text.strip().lstrip("#"))
        try:
            locks.lock_image(self.ws, self.user, image_id)
        except locks.ImageHeldError as exc:
            held = Notice("Image held", f"{exc}. You get the next one instead.", "yellow")
            skip = [image_id] + ([] if on_screen is None else [on_screen])
            move = self.next(on_screen, skip=skip)
            return replace(move, notices=(held, *move.notices))
        return self._go_to(image_id)

    def set_mode(self, mode: str, on_screen: int | None) -> Move:
        """Switches queue; the image on screen stays eligible (it is held by this user)."""
        self.mode = mode
        return self.next(on_screen, mode, skip=[])
