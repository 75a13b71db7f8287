"""What a real cell's camera adds on top of the light: white balance, focus, sensor noise and
JPEG compression. Labels are untouched: nothing here moves a pixel."""

from __future__ import annotations

import cv2
import numpy as np


def camera_effects(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``image`` (h, w, 3) uint8 BGR as a cheap industrial camera might have taken it."""
    gains = np.clip(rng.normal(1.0, 0.05, 3), 0.85, 1.15).astype(np.float32)
    out = cv2.transform(image, np.diag(gains))
    if rng.random() < 0.5:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(0.4, 1.2)))
    sigma = float(rng.uniform(0.0, 5.0))
    if sigma > 0.5:
        noise = rng.normal(0.0, sigma, out.shape).astype(np.float32)
        out = cv2.add(out.astype(np.float32), noise).clip(0, 255).astype(np.uint8)
    if rng.random() < 0.6:
        ok, data = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(40, 93))])
        if ok:
            out = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return out
