"""How each building description becomes geometry a camera can see.

Each attribute of a description must be visible, or a model could never learn to ground
it: size is footprint and height; colour is the wall colour; `roofed` is a pitched roof,
`gallery` a colonnaded porch on the front, `glassed` a curtain wall of windows,
`concrete` panelled walls with small windows; a garage has a large roller door and a gas
station a canopy on pillars over pumps, with a shop behind. Parts are world-axis-aligned
(the town is a grid), which keeps both rendering and collision simple.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .town import COLOR_RGB, Building

Rect = tuple[float, float, float, float]


@dataclass(frozen=True)
class Part:
    shape: Literal["box", "prism", "quad"]
    center: tuple[float, float, float]
    half: tuple[float, float, float]  # world-axis half extents (quad: thin in normal axis)
    rgb: tuple[int, int, int]
    texture: str | None = None  # name of a generated facade texture
    normal: tuple[int, int] = (0, 0)  # quads and prisms: the facing / ridge-across axis
    solid: bool = True


def _shade(rgb, f: float) -> tuple[int, int, int]:
    return tuple(int(np.clip(c * f, 0, 255)) for c in rgb)  # type: ignore[return-value]


def gas_station_parts(fp: Rect, front: tuple[int, int]) -> list[tuple[Rect, bool]]:
    """2D layout of a gas station lot: (rect, solid) for canopy, pillars, pumps and shop."""
    x0, y0, x1, y1 = fp
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    f = np.array(front, dtype=float)
    t = np.array([-f[1], f[0]])
    depth = abs(f[0]) * (x1 - x0) + abs(f[1]) * (y1 - y0)
    width = abs(t[0]) * (x1 - x0) + abs(t[1]) * (y1 - y0)

    def rect(along_front: float, along_side: float, hf: float, ht: float) -> Rect:
        c = np.array([cx, cy]) + f * along_front + t * along_side
        h = np.abs(f) * hf + np.abs(t) * ht
        return (float(c[0] - h[0]), float(c[1] - h[1]), float(c[0] + h[0]), float(c[1] + h[1]))

    canopy_c = depth / 2 - 4.0
    out: list[tuple[Rect, bool]] = [(rect(canopy_c, 0.0, 3.5, width / 2 - 2.5), False)]
    for sf in (-2.8, 2.8):
        for st in (-(width / 2 - 3.0), width / 2 - 3.0):
            out.append((rect(canopy_c + sf, st, 0.2, 0.2), True))
    for st in (-2.0, 2.0):
        out.append((rect(canopy_c, st, 0.5, 0.3), True))
    out.append((rect(-depth / 2 + 2.6, 0.0, 2.5, 4.0), True))
    return out


def building_parts(b: Building) -> list[Part]:
    """Visual parts of a building, in world coordinates."""
    x0, y0, x1, y1 = b.footprint
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    hx, hy = (x1 - x0) / 2, (y1 - y0) / 2
    wall = COLOR_RGB[b.color]
    f = np.array(b.front, dtype=float)
    front_half = abs(f[0]) * hx + abs(f[1]) * hy
    side_half = abs(f[1]) * hx + abs(f[0]) * hy
    parts: list[Part] = []

    def front_quad(texture: str, height: float, z0: float = 0.0, inset: float = 0.0) -> Part:
        c = np.array([cx, cy]) + f * (front_half + 0.03 - inset)
        half = (abs(f[1]) * hx * 0.999 + 0.01, abs(f[0]) * hy * 0.999 + 0.01, height / 2)
        return Part("quad", (float(c[0]), float(c[1]), z0 + height / 2), half, (255, 255, 255), texture, b.front)

    if b.type == "gas station":
        canopy_rgb = wall
        for rect, solid in gas_station_parts(b.footprint, b.front):
            rx0, ry0, rx1, ry1 = rect
            c = ((rx0 + rx1) / 2, (ry0 + ry1) / 2)
            h = ((rx1 - rx0) / 2, (ry1 - ry0) / 2)
            if not solid:  # canopy slab with a white band
                parts.append(Part("box", (c[0], c[1], 4.6), (h[0], h[1], 0.35), canopy_rgb, "canopy_" + b.color))
            elif min(h) < 0.25:  # pillar
                parts.append(Part("box", (c[0], c[1], 2.15), (h[0], h[1], 2.15), (225, 225, 225)))
            elif max(h) < 0.6:  # pump
                parts.append(Part("box", (c[0], c[1], 0.8), (h[0], h[1], 0.8), (200, 40, 40), "pump"))
            else:  # shop
                parts.append(Part("box", (c[0], c[1], 1.75), (h[0], h[1], 1.75), (230, 230, 225)))
                sc = np.array(c) + f * (min(h[0], h[1]) + 0.03)
                parts.append(
                    Part(
                        "quad",
                        (float(sc[0]), float(sc[1]), 1.75),
                        (abs(f[1]) * h[0] + 0.01, abs(f[0]) * h[1] + 0.01, 1.75),
                        (255, 255, 255),
                        "shopfront",
                        b.front,
                    )
                )
        return parts

    if b.type == "garage":
        parts.append(Part("box", (cx, cy, b.height / 2), (hx, hy, b.height / 2), wall))
        parts.append(front_quad("garage_door_" + b.color, b.height))
        return parts

    if b.type == "house":
        tex = "house_" + b.color
        parts.append(Part("box", (cx, cy, b.height / 2), (hx, hy, b.height / 2), wall))
        parts.append(front_quad(tex + "_front", b.height))
        if b.texture == "roofed":
            roof_rgb = (120, 52, 40) if b.color not in ("red", "brown") else (70, 70, 78)
            parts.append(Part("prism", (cx, cy, b.height + 1.1), (hx + 0.4, hy + 0.4, 1.1), roof_rgb, None, b.front))
        elif b.texture == "gallery":
            # A colonnaded porch 2.2 m deep along the whole front, under a flat roof.
            pc = np.array([cx, cy]) + f * (front_half + 1.1)
            ph = (abs(f[0]) * 1.1 + abs(f[1]) * hx, abs(f[1]) * 1.1 + abs(f[0]) * hy)
            parts.append(Part("box", (float(pc[0]), float(pc[1]), b.height - 0.15), (ph[0], ph[1], 0.15), (235, 235, 230)))
            t = np.array([-f[1], f[0]])
            for k in np.linspace(-side_half + 0.3, side_half - 0.3, 5):
                cc = np.array([cx, cy]) + f * (front_half + 1.9) + t * k
                parts.append(
                    Part(
                        "box",
                        (float(cc[0]), float(cc[1]), (b.height - 0.3) / 2),
                        (0.16, 0.16, (b.height - 0.3) / 2),
                        (240, 240, 236),
                    )
                )
        else:
            parts.append(Part("box", (cx, cy, b.height + 0.1), (hx + 0.2, hy + 0.2, 0.1), _shade(wall, 0.6)))
        return parts

    # Office-type buildings: the facade texture carries the attribute.
    tex = {"glassed": "glass_", "concrete": "concrete_", "plain": "plain_"}[b.texture] + b.color
    parts.append(Part("box", (cx, cy, b.height / 2), (hx, hy, b.height / 2), wall, tex))
    parts.append(Part("box", (cx, cy, b.height + 0.3), (hx + 0.15, hy + 0.15, 0.3), _shade(wall, 0.7)))
    return parts


def building_obstacles(b: Building) -> tuple[Rect, ...]:
    """Solid 2D rectangles: the walls, and for galleries the colonnade in front."""
    return b.obstacles
