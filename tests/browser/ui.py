"""Driving the teelab page like a person: sign in, find where the image is drawn, click
image pixels, read the panels. Nothing here knows the app's camera maths: the image's
place on screen is measured from a screenshot."""

from __future__ import annotations

import re
import time
from dataclasses import dataclass

import cv2
import numpy as np
from playwright.sync_api import Page

IMAGE_TEXT = re.compile(r"image #(\d+)")
WAIT_MS = 30_000


def row(page: Page, label: str):
    """The viser GUI row whose label reads ``label`` (viser's labels are not tied to inputs)."""
    return page.locator("div.mantine-Flex-root", has=page.locator("label", has_text=label)).first


def fill(page: Page, label: str, value: str) -> None:
    row(page, label).locator("input:visible").first.fill(value)


def button(page: Page, name: str):
    return page.get_by_role("button", name=name, exact=True).first


def close_notifications(page: Page) -> None:
    """Closes the notices at the top left (the software-WebGL one covers the image)."""
    for close in page.locator(".mantine-Notification-root button").all():
        try:
            close.click(timeout=1000)
        except Exception:  # noqa: BLE001 - one that closed itself meanwhile is fine
            pass


def sign_in(page: Page, url: str, name: str) -> int:
    """Opens the page as annotator ``name``; returns the id of the image it shows."""
    page.goto(url)
    fill(page, "Annotator name", name)
    button(page, "Start labelling").click()
    return wait_image(page)


def current_image(page: Page) -> int | None:
    match = IMAGE_TEXT.search(page.inner_text("body"))
    return int(match.group(1)) if match else None


def wait_image(page: Page, other_than: int | None = None) -> int:
    """Waits until the queue panel names an image (other than ``other_than``)."""
    deadline = time.monotonic() + WAIT_MS / 1000
    while time.monotonic() < deadline:
        image_id = current_image(page)
        if image_id is not None and image_id != other_than:
            return image_id
        page.wait_for_timeout(20)
    raise AssertionError(f"no image shown; page says: {page.inner_text('body')[:500]}")


def canvas_shot(page: Page) -> np.ndarray:
    """The 3D canvas as BGR pixels (screen pixels, ?fixedDpr=1)."""
    box = page.locator("canvas").first.bounding_box()
    png = page.screenshot(clip=box)
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


@dataclass(frozen=True)
class ImageOnScreen:
    """Where the image is drawn: screen = origin + pixel * scale (per axis)."""

    origin_x: float
    origin_y: float
    scale_x: float
    scale_y: float

    def to_screen(self, x: float, y: float) -> tuple[float, float]:
        return self.origin_x + x * self.scale_x, self.origin_y + y * self.scale_y

    def to_pixel(self, sx: float, sy: float) -> tuple[float, float]:
        return (sx - self.origin_x) / self.scale_x, (sy - self.origin_y) / self.scale_y


def locate_image(page: Page, width: int, height: int) -> ImageOnScreen:
    """Measures the drawn image's rectangle on the white canvas background."""
    box = page.locator("canvas").first.bounding_box()
    shot = canvas_shot(page)
    drawn = (shot < 245).any(axis=2)
    cols = np.flatnonzero(drawn.mean(axis=0) > 0.5)
    rows = np.flatnonzero(drawn.mean(axis=1) > 0.5)
    assert len(cols) > 50 and len(rows) > 50, "the image is not on the canvas"
    left, right, top, bottom = cols[0], cols[-1] + 1, rows[0], rows[-1] + 1
    # Pixels are square; the side panel's shadow can darken the canvas's right edge, so
    # the scale comes from the height and the left edge places the image.
    scale = (bottom - top) / height
    assert right >= left + scale * width - 2, "the image is cut off on the right"
    placed = ImageOnScreen(float(box["x"] + left), float(box["y"] + top), scale, scale)
    return placed


def wait_canvas_change(page: Page, before: np.ndarray, timeout_s: float = 10.0) -> np.ndarray:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        page.wait_for_timeout(100)
        shot = canvas_shot(page)
        if shot.shape == before.shape and np.abs(shot.astype(int) - before).mean() > 0.5:
            return shot
    raise AssertionError("the canvas did not change")


def measure_image(page: Page, width: int, height: int) -> tuple[ImageOnScreen, np.ndarray,
                                                                 np.ndarray]:
    """Hides the overlay (O), measures where the image is, shows the overlay again.
    Returns the placement and the canvas with and without the overlay."""
    page.wait_for_timeout(1500)  # the photo's texture decodes after its message arrives
    close_notifications(page)
    with_overlay = canvas_shot(page)
    press(page, "o")
    bare = wait_canvas_change(page, with_overlay)
    placed = locate_image(page, width, height)
    press(page, "o")
    wait_canvas_change(page, bare)
    return placed, with_overlay, bare


def select_dropdown(page: Page, label: str, option: str) -> None:
    row(page, label).locator("input:visible").first.click()
    page.get_by_role("option", name=option, exact=True).click()


def open_folder(page: Page, title: str) -> None:
    """Expands a collapsed viser folder by its title."""
    page.get_by_text(title, exact=True).first.click()


def panel_text(page: Page) -> str:
    return page.inner_text("body")


def wait_text(page: Page, pattern: str, timeout_ms: int = WAIT_MS) -> float:
    """Waits until the page shows ``pattern`` (a regular expression); returns seconds."""
    start = time.perf_counter()
    page.wait_for_function("p => new RegExp(p).test(document.body.innerText)", arg=pattern,
                           timeout=timeout_ms, polling=5)
    return time.perf_counter() - start


# A person looks at what a click selected before the next click; half a second is quick.
PERSON_PAUSE_S = 0.5


def time_clicks(page: Page, targets: list[tuple[int, tuple[float, float]]],
                pause_s: float = 0.0) -> list[float]:
    """Clicks each (shape id, screen point) in turn; returns the seconds from each click
    until the selection panel names that shape. Where a click would not change the
    selection (the same shape twice running), Escape clears it first. ``pause_s`` is the
    wait before each click: 0 clicks back to back, while the page may still be drawing the
    last selection's frames; ``PERSON_PAUSE_S`` clicks at a person's pace."""
    seconds, previous = [], None
    for shape_id, point in targets:
        if shape_id == previous:
            press(page, "Escape")
            wait_text(page, "Click a shape to select it")
        if pause_s:
            page.wait_for_timeout(pause_s * 1000)
        start = time.perf_counter()
        page.mouse.click(*point)
        wait_text(page, rf"Shape #{shape_id}\b")
        seconds.append(time.perf_counter() - start)
        previous = shape_id
    return seconds


# The id of the photo's texture, through the scene that viser's client exposes for
# end-to-end tests (``window.__viserMutable``).
_PHOTO_TEXTURE = """() => {
  const photo = ((window.__viserMutable || {}).nodeRefFromName || {})["/image"];
  let id = null;
  if (photo) photo.traverse(o => { if (o.material && o.material.map) id = o.material.map.uuid; });
  return id;
}"""


def photo_texture(page: Page) -> str | None:
    return page.evaluate(_PHOTO_TEXTURE)


def wait_photo_drawn(page: Page, before: str | None, timeout_ms: int = WAIT_MS) -> None:
    """Waits until the photo holds a texture other than ``before`` and the page has drawn a
    frame since."""
    page.wait_for_function(f"before => {{ const id = ({_PHOTO_TEXTURE})(); "
                           "return id !== null && id !== before; }",
                           arg=before, timeout=timeout_ms, polling=5)
    page.evaluate("() => new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)))")


def drag(page: Page, sx: float, sy: float, dx: float, dy: float, steps: int = 12) -> None:
    """A left-drag from screen point (sx, sy) by (dx, dy), in steps as a hand moves."""
    page.mouse.move(sx, sy)
    page.mouse.down()
    for step in range(1, steps + 1):
        page.mouse.move(sx + dx * step / steps, sy + dy * step / steps)
        page.wait_for_timeout(40)
    page.wait_for_timeout(150)
    page.mouse.up()


def press(page: Page, key: str) -> None:
    """A hotkey, with the focus on the canvas (not in a text field)."""
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press(key)


def open_image(page: Page, image_id: int) -> None:
    """Opens an image by id from the queue panel and waits until it is on screen."""
    fill(page, "Go to image", str(image_id))
    button(page, "Open").click()
    wait_text(page, rf"image #{image_id}\b")

