"""Table surfaces (wood, plain, cloth, metal), the room around a table seen from the
side, and the light (warm, cool, daylight) that falls on a scene."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from labeller.synthetic import noise

TABLE_KINDS = ("wood", "plain", "cloth", "metal")
LIGHT_KINDS = ("warm", "cool", "daylight")

_WOODS = (((60, 95, 150), (105, 150, 205)), ((35, 60, 100), (70, 105, 150)),
          ((110, 150, 185), (160, 195, 225)), ((45, 70, 95), (90, 120, 150)))
_PLAINS = ((235, 235, 232), (200, 200, 198), (150, 150, 150), (70, 72, 75), (40, 40, 42),
           (205, 220, 225), (120, 140, 90), (150, 115, 70), (190, 195, 170))
_CLOTHS = ((60, 60, 170), (150, 90, 40), (70, 130, 60), (200, 200, 200), (90, 60, 110),
           (40, 110, 150), (180, 170, 140))
# Per-channel BGR gain of each light.
_TINTS = {"warm": (0.84, 0.96, 1.1), "cool": (1.1, 1.0, 0.9), "daylight": (1.0, 1.0, 1.0)}


@dataclass(frozen=True)
class Light:
    kind: str
    tint: np.ndarray        # (3,) float32 BGR gain
    direction: np.ndarray   # (2,) unit xy pointing away from the light
    gain: np.ndarray        # (h, w) float32 brightness over the image


def _colourise(dark, light, tone: np.ndarray) -> np.ndarray:
    """uint8 BGR image running from ``dark`` (tone 0) to ``light`` (tone 1); tone is (h, w) float32."""
    channels = [cv2.convertScaleAbs(tone, alpha=float(hi) - float(lo), beta=float(lo))
                for lo, hi in zip(dark, light, strict=True)]
    return cv2.merge(channels)


def _up(img: np.ndarray, h: int, w: int) -> np.ndarray:
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)


def _wood(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Planks of warped grain, running along x or along y."""
    if rng.random() < 0.5:
        return np.ascontiguousarray(_planks(rng, w, h).transpose(1, 0, 2))
    return _planks(rng, h, w)


def _grain_profile(rng: np.random.Generator, length: int) -> np.ndarray:
    """(length,) float32 tone across the grain: growth rings as dark lines at uneven spacing."""
    ring = rng.uniform(3.0, 9.0)
    positions = np.cumsum(rng.uniform(0.4, 1.6, int(length / ring) + 2) * ring)
    positions = positions[positions < length - 1]
    lines = np.zeros((1, length), np.float32)
    np.add.at(lines[0], positions.astype(int), rng.uniform(0.15, 0.6, len(positions)).astype(np.float32))
    sharp = cv2.GaussianBlur(lines, (0, 0), rng.uniform(0.7, 1.4)) * 2.5
    late = cv2.GaussianBlur(lines, (0, 0), ring * 0.35) * ring * 0.35
    return np.clip(1.0 - 0.55 * sharp[0] - 0.6 * late[0], 0.0, 1.0).astype(np.float32)


def _planks(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Boards along x: uneven growth rings bent a little, streaks, a seam between boards."""
    hh, hw = max(2, h // 2), max(2, w // 2)
    dark, light = _WOODS[int(rng.integers(len(_WOODS)))]
    board = rng.uniform(0.16, 0.36) * hh
    profile = _grain_profile(rng, 4 * hh + 64)
    rows = np.arange(hh, dtype=np.float32)[:, None]
    index = np.floor(rows / board)
    start = (index * 131.0 + rng.uniform(0, 2 * hh)) % (2 * hh)
    bend = noise.crop(noise.smooth_bank(), rng, max(2, hh // 6), hw, zoom=1.0)
    bend = cv2.resize(bend, (hw, hh), interpolation=cv2.INTER_LINEAR) * rng.uniform(2.5, 6.0)
    map_y = (start + (rows % board) * rng.uniform(0.8, 1.2) + bend + 16).astype(np.float32)
    map_x = np.zeros_like(map_y)
    tone = cv2.remap(profile[:, None], map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    streak = noise.crop(noise.smooth_bank(), rng, max(2, hh // 24), hw, zoom=0.5)
    tone = tone * 0.75 + 0.12 * cv2.resize(streak, (hw, hh), interpolation=cv2.INTER_LINEAR) + 0.2
    tone += ((index * 0.37) % 1.0 - 0.5) * 0.25
    tone[(rows[:, 0] % board) < 1.0] *= 0.45
    return _up(_colourise(dark, light, np.clip(tone, 0, 1).astype(np.float32)), h, w)


def _plain(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    base = np.asarray(_PLAINS[int(rng.integers(len(_PLAINS)))], np.float32) + rng.normal(0, 8, 3)
    lh, lw = h // 4 + 1, w // 4 + 1
    tone = 1.0 + 0.05 * noise.crop(noise.smooth_bank(), rng, lh, lw, zoom=rng.uniform(0.5, 1.5))
    return _up(_colourise((0, 0, 0), np.clip(base, 0, 255), tone.astype(np.float32)), h, w)


@lru_cache(maxsize=4)
def _weave(h: int, w: int) -> np.ndarray:
    """(h, w, 3) float32 brightness factor of a fine plain weave."""
    ys = np.sin(np.arange(h, dtype=np.float32) * 2.1)[:, None]
    xs = np.sin(np.arange(w, dtype=np.float32) * 2.1)[None, :]
    return cv2.merge([1.0 + 0.05 * ys * xs] * 3)


def _cloth(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A tablecloth: weave, soft ripples, sometimes gingham checks; colour at half size."""
    base = np.clip(np.asarray(_CLOTHS[int(rng.integers(len(_CLOTHS)))], np.float32) + rng.normal(0, 10, 3), 0, 255)
    hh, hw = max(2, h // 2), max(2, w // 2)
    ripple = 1.0 + 0.09 * noise.crop(noise.smooth_bank(), rng, hh, hw, zoom=rng.uniform(0.6, 1.6))
    if rng.random() < 0.45:
        cell = rng.uniform(0.04, 0.09) * max(hh, hw)
        band_y = (((np.arange(hh) / cell) % 1.0) < 0.5).astype(np.float32)[:, None]
        band_x = (((np.arange(hw) / cell) % 1.0) < 0.5).astype(np.float32)[None, :]
        mix = 0.18 + 0.41 * (band_x + band_y)
        img = _colourise((240, 240, 240), base, mix.astype(np.float32))
        img = cv2.multiply(img, cv2.merge([ripple.astype(np.float32)] * 3), dtype=cv2.CV_8U)
    else:
        img = _colourise((0, 0, 0), base, ripple.astype(np.float32))
    return cv2.multiply(_up(img, h, w), _weave(h, w), dtype=cv2.CV_8U)


def _metal(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Brushed steel: streaks along x and a broad sheen."""
    grey = rng.uniform(140, 200)
    streaks = noise.white(rng, h, max(2, w // 24)).astype(np.float32) / 32.0
    streaks = cv2.resize(streaks, (w, h), interpolation=cv2.INTER_LINEAR)
    lh, lw = h // 8 + 1, w // 8 + 1
    ys, xs = np.mgrid[0:lh, 0:lw].astype(np.float32)
    cy, cx = rng.uniform(0, lh), rng.uniform(0, lw)
    sheen = np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (rng.uniform(0.3, 0.8) * max(lh, lw)) ** 2)
    value = grey * (1.0 + 0.035 * streaks + 0.18 * _up(sheen.astype(np.float32), h, w))
    return cv2.merge([cv2.convertScaleAbs(value, alpha=a) for a in (1.03, 1.0, 0.97)])


_MAKERS = {"wood": _wood, "plain": _plain, "cloth": _cloth, "metal": _metal}
BANKED = ("wood", "cloth", "metal")  # costly to draw: drawn once per size, then varied
BANK_COUNT = 6
BANK_MAX_SIDE = 1024
BANK_SEED = 7_919


@lru_cache(maxsize=6)
def _surface_bank(kind: str, side: int) -> tuple[np.ndarray, ...]:
    """``BANK_COUNT`` surfaces of ``kind``, 15 % larger than ``side`` so crops can wander,
    drawn from a fixed seed (the same bank in every process)."""
    big = int(side * 1.15) + 2
    return tuple(_MAKERS[kind](np.random.default_rng([BANK_SEED, TABLE_KINDS.index(kind), side, i]), big, big)
                 for i in range(BANK_COUNT))


def _from_bank(rng: np.random.Generator, kind: str, h: int, w: int) -> np.ndarray:
    """A banked surface, cropped, flipped, turned and re-tinted at random."""
    side = max(h, w)
    source = _surface_bank(kind, side)[int(rng.integers(BANK_COUNT))]
    turn = rng.random() < 0.5
    ch, cw = (w, h) if turn else (h, w)
    y0 = int(rng.integers(0, source.shape[0] - ch + 1))
    x0 = int(rng.integers(0, source.shape[1] - cw + 1))
    window = source[y0:y0 + ch, x0:x0 + cw]
    window = cv2.transpose(window) if turn else window
    flip = int(rng.integers(0, 4))  # none, vertical, horizontal, both
    if flip:
        window = cv2.flip(window, (0, 1, -1)[flip - 1])
    mix = np.diag(rng.uniform(0.85, 1.12) * rng.uniform(0.94, 1.06, 3))
    if kind == "cloth":  # a tablecloth can be any colour: swap the channels around too
        mix = mix[rng.permutation(3)]
    return cv2.transform(window, mix.astype(np.float32))


def make_table(rng: np.random.Generator, h: int, w: int, kind: str | None = None) -> tuple[np.ndarray, str]:
    """(BGR uint8 (h, w, 3) surface, kind)."""
    kind = kind or TABLE_KINDS[int(rng.integers(len(TABLE_KINDS)))]
    if kind in BANKED and max(h, w) <= BANK_MAX_SIDE:
        return _from_bank(rng, kind, h, w), kind
    return _MAKERS[kind](rng, h, w), kind


def make_room(rng: np.random.Generator, h: int, w: int, horizon: float) -> np.ndarray:
    """Wall above row ``horizon``, floor below it: BGR uint8 (h, w, 3)."""
    wall = np.clip(np.asarray(_PLAINS[int(rng.integers(len(_PLAINS)))], np.float32) + rng.normal(0, 10, 3), 0, 255)
    floor, _ = make_table(rng, h, w, ("wood", "plain", "cloth")[int(rng.integers(3))])
    room = cv2.convertScaleAbs(floor, alpha=0.8)
    top = int(np.clip(round(horizon), 0, h))
    if top:
        fade = np.clip(0.75 + 0.25 * np.arange(top, dtype=np.float32) / max(1.0, horizon), 0.5, 1.0)
        room[:top] = np.clip(wall[None, :] * fade[:, None], 0, 255).astype(np.uint8)[:, None, :]
    return room


def make_light(rng: np.random.Generator, h: int, w: int, kind: str | None = None) -> Light:
    """A light with a colour, a direction for shadows, and a soft brightness falloff."""
    kind = kind or LIGHT_KINDS[int(rng.integers(len(LIGHT_KINDS)))]
    tint = np.asarray(_TINTS[kind], np.float32) * np.float32(rng.uniform(0.97, 1.03, 3))
    angle = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(angle), np.sin(angle)], np.float32)
    lh, lw = 16, 16
    ys, xs = np.mgrid[0:lh, 0:lw].astype(np.float32)
    xs, ys = xs / (lw - 1) - 0.5, ys / (lh - 1) - 0.5
    ramp = xs * direction[0] + ys * direction[1]
    spot = rng.uniform(-0.3, 0.3, 2)
    vignette = (xs - spot[0]) ** 2 + (ys - spot[1]) ** 2
    gain = rng.uniform(0.85, 1.1) * (1.0 - rng.uniform(0.05, 0.25) * ramp - rng.uniform(0.1, 0.45) * vignette)
    gain = cv2.resize(gain.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    return Light(kind=kind, tint=tint, direction=direction, gain=gain)
