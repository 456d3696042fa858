"""Facade, sign and canopy textures, drawn with OpenCV and cached on disk.

PyBullet loads textures from files only, so each image is written once per process
into a cache folder keyed by the module version; drawing is deterministic, so the same
name always yields the same picture.
"""

from __future__ import annotations

import os
import tempfile

import cv2
import numpy as np

from .town import COLOR_RGB

TEXTURE_VERSION = 3
_CACHE = os.path.join(tempfile.gettempdir(), f"sdv-textures-v{TEXTURE_VERSION}-{os.getuid()}")


def _bgr(rgb) -> tuple[int, int, int]:
    return (int(rgb[2]), int(rgb[1]), int(rgb[0]))


def _wall(rgb, h=128, w=128, seed=0, grain=8.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.float32)
    img[:] = _bgr(rgb)
    img += rng.normal(0, grain, (h, w, 1))
    return np.clip(img, 0, 255).astype(np.uint8)


def _draw(name: str) -> np.ndarray:  # noqa: C901 (over the cap of 15: to split, issue 34)
    kind, _, rest = name.partition("_")
    if kind == "speed":  # speed_<value>
        value = rest.split("_")[-1]
        img = np.full((128, 128, 3), 255, np.uint8)
        cv2.circle(img, (64, 64), 60, (30, 30, 210), 14)
        scale = 2.0 if len(value) <= 2 else 1.5
        (tw, th), _ = cv2.getTextSize(value, cv2.FONT_HERSHEY_DUPLEX, scale, 5)
        cv2.putText(img, value, (64 - tw // 2, 64 + th // 2), cv2.FONT_HERSHEY_DUPLEX, scale, (0, 0, 0), 5, cv2.LINE_AA)
        return img
    if kind == "stop":
        img = np.full((128, 128, 3), 235, np.uint8)
        ang = np.radians(22.5 + 45 * np.arange(8))
        pts = np.stack([64 + 62 * np.cos(ang), 64 + 62 * np.sin(ang)], 1).astype(np.int32)
        cv2.fillPoly(img, [pts], (40, 40, 200))
        cv2.polylines(img, [pts], True, (255, 255, 255), 4)
        cv2.putText(img, "STOP", (14, 80), cv2.FONT_HERSHEY_DUPLEX, 1.45, (255, 255, 255), 4, cv2.LINE_AA)
        return img
    if kind == "glass":
        rgb = COLOR_RGB[rest]
        img = np.empty((128, 128, 3), np.uint8)
        img[:] = _bgr(rgb)
        for r in range(8):
            for c in range(6):
                y0, x0 = 4 + r * 15, 3 + c * 21
                shade = 90 + 12 * ((r * 7 + c * 3) % 4)
                cv2.rectangle(img, (x0, y0), (x0 + 18, y0 + 12), (shade + 40, shade, shade - 40), -1)
        return img
    if kind == "concrete":
        rgb = COLOR_RGB[rest]
        img = _wall(rgb, seed=1, grain=14.0)
        for y in range(0, 128, 32):
            cv2.line(img, (0, y), (127, y), _bgr([c * 0.6 for c in rgb]), 2)
        for x in range(0, 128, 43):
            cv2.line(img, (x, 0), (x, 127), _bgr([c * 0.7 for c in rgb]), 1)
        for r in range(4):
            for c in range(3):
                cv2.rectangle(img, (12 + c * 43, 10 + r * 32), (26 + c * 43, 20 + r * 32), (50, 45, 40), -1)
        return img
    if kind == "plain":
        rgb = COLOR_RGB[rest]
        img = _wall(rgb, seed=2, grain=4.0)
        for r in range(5):
            for c in range(4):
                cv2.rectangle(img, (10 + c * 31, 8 + r * 25), (22 + c * 31, 22 + r * 25), (70, 60, 55), -1)
        return img
    if kind == "house":  # house_<color>_front
        rgb = COLOR_RGB[rest.split("_")[0]]
        img = _wall(rgb, seed=3, grain=5.0)
        cv2.rectangle(img, (52, 58), (76, 127), (30, 50, 90), -1)  # door
        cv2.rectangle(img, (12, 40), (38, 70), (110, 90, 70), -1)  # windows
        cv2.rectangle(img, (90, 40), (116, 70), (110, 90, 70), -1)
        cv2.rectangle(img, (12, 40), (38, 70), (250, 250, 250), 3)
        cv2.rectangle(img, (90, 40), (116, 70), (250, 250, 250), 3)
        return img
    if kind == "garage":  # garage_door_<color>
        rgb = COLOR_RGB[rest.split("_")[-1]]
        img = _wall(rgb, seed=4, grain=4.0)
        cv2.rectangle(img, (16, 30), (112, 127), (150, 150, 150), -1)
        for y in range(36, 128, 9):
            cv2.line(img, (16, y), (112, y), (95, 95, 95), 2)
        return img
    if kind == "canopy":
        rgb = COLOR_RGB[rest]
        img = np.empty((64, 128, 3), np.uint8)
        img[:] = _bgr(rgb)
        cv2.rectangle(img, (0, 24), (127, 40), (250, 250, 250), -1)
        return img
    if kind == "pump":
        img = np.full((64, 32, 3), (40, 40, 200), np.uint8)
        cv2.rectangle(img, (6, 8), (26, 22), (40, 40, 40), -1)
        return img
    if kind == "shopfront":
        img = _wall((230, 230, 225), seed=5, grain=3.0)
        cv2.rectangle(img, (8, 50), (120, 110), (120, 90, 60), -1)
        cv2.rectangle(img, (0, 10), (127, 34), (40, 40, 200), -1)
        return img
    raise KeyError(f"no texture named {name!r}")


def texture_path(name: str) -> str:
    """Path of a texture PNG, drawing it on first use."""
    os.makedirs(_CACHE, exist_ok=True)
    path = os.path.join(_CACHE, name.replace(" ", "-") + ".png")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.tmp.png"
        cv2.imwrite(tmp, _draw(name))
        os.replace(tmp, path)  # atomic: parallel workers never read half a file
    return path
