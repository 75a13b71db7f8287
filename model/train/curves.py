"""Training curves as a PNG, drawn with OpenCV (no plotting library needed)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127)]


Series = dict[str, list[tuple[float, float]]]  # line name -> (x, y) points


def series(rows: list[dict]) -> tuple[Series, Series]:
    """Per-task (epoch, loss) and (epoch, validation mask mAP50-95) points; validation
    points exist only for the epochs that ran it (``--val-every``)."""
    losses: Series = {}
    maps: Series = {}
    for number, row in enumerate(rows, start=1):
        epoch = int(row.get("epoch", number))
        for task, parts in row.get("loss", {}).items():
            losses.setdefault(task, []).append((epoch, float(sum(parts.values()))))
        for task, value in row.get("val", {}).items():
            maps.setdefault(task, []).append(
                (epoch, float(value.get("segm_map", value.get("map", 0.0)))))
    return losses, maps


def draw_curves(rows: list[dict], out: Path, size: tuple[int, int] = (900, 360)) -> None:
    """Two panels side by side: loss per task, and validation mask mAP50-95 per task."""
    losses, maps = series(rows)
    width, height = size
    canvas = np.full((height, width, 3), 255, np.uint8)
    half = width // 2
    epochs = [epoch for line in (*losses.values(), *maps.values()) for epoch, _ in line]
    x_range = (min(epochs, default=1), max(epochs, default=1))
    _panel(canvas, (0, 0, half, height), losses, "train loss", x_range)
    _panel(canvas, (half, 0, width, height), maps, "val mask mAP50-95", x_range,
           y_range=(0.0, 1.0))
    cv2.imwrite(str(out), canvas)


def draw_learning_curve(lines: Series, out: Path, title: str,
                        x_unit: str, size: tuple[int, int] = (560, 360)) -> None:
    """One panel: a score per named line against a cost (CPU-hours, say), 0..1 on y."""
    width, height = size
    canvas = np.full((height, width, 3), 255, np.uint8)
    xs = [x for line in lines.values() for x, _ in line]
    _panel(canvas, (0, 0, width, height), lines, title, (min(xs, default=0.0), max(xs, default=1.0)),
           y_range=(0.0, 1.0), x_unit=x_unit)
    cv2.imwrite(str(out), canvas)


def draw_panels(panels: list[tuple[str, Series, tuple[float, float] | None]], out: Path,
                x_unit: str, size: tuple[int, int] = (460, 340)) -> None:
    """Panels side by side, one per ``(title, lines, y range or None)``, on a shared x axis
    (a count of ``x_unit``); ``size`` is one panel's."""
    width, height = size
    canvas = np.full((height, width * max(len(panels), 1), 3), 255, np.uint8)
    xs = [x for _, lines, _ in panels for line in lines.values() for x, _ in line]
    x_range = (min(xs, default=0.0), max(xs, default=1.0))
    for index, (title, lines, y_range) in enumerate(panels):
        _panel(canvas, (index * width, 0, (index + 1) * width, height), lines, title, x_range,
               y_range=y_range, x_unit=x_unit)
    cv2.imwrite(str(out), canvas)


def _panel(canvas: np.ndarray, frame: tuple[int, int, int, int], lines: Series, title: str,
           x_range: tuple[float, float], y_range: tuple[float, float] | None = None,
           x_unit: str = "epoch") -> None:
    x0, y0, x1, y1 = frame
    left, right, top, bottom = x0 + 50, x1 - 15, y0 + 30, y1 - 35
    cv2.putText(canvas, title, (left, y0 + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                cv2.LINE_AA)
    cv2.rectangle(canvas, (left, top), (right, bottom), (180, 180, 180), 1)
    values = [v for line in lines.values() for _, v in line]
    if not values:
        return
    low, high = y_range or (min(values), max(values))
    if high - low < 1e-9:
        high = low + 1.0
    first, last = x_range
    for label_y, value in ((bottom, low), (top, high)):
        cv2.putText(canvas, f"{value:.3g}", (x0 + 2, label_y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (80, 80, 80), 1, cv2.LINE_AA)
    for label_x, epoch in ((left, first), (right - 70, last)):
        text = f"{x_unit} {epoch}" if x_unit == "epoch" else f"{epoch:.3g} {x_unit}"
        cv2.putText(canvas, text, (label_x, bottom + 15), cv2.FONT_HERSHEY_SIMPLEX,
                    0.35, (80, 80, 80), 1, cv2.LINE_AA)
    span = (last - first) or 1
    for index, (name, line) in enumerate(sorted(lines.items())):
        colour = PALETTE[index % len(PALETTE)][::-1]
        points = [(left + round((right - left) * (epoch - first) / span),
                   bottom - round((bottom - top) * (v - low) / (high - low)))
                  for epoch, v in line]
        if len(points) == 1:
            cv2.circle(canvas, points[0], 3, colour, -1)
        cv2.polylines(canvas, [np.array(points, np.int32)], False, colour, 2, cv2.LINE_AA)
        cv2.putText(canvas, name, (left + 8, top + 16 + 14 * index), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, colour, 1, cv2.LINE_AA)
