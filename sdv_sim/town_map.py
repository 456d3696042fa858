"""Top-down town maps and camera montages as pictures (matplotlib / OpenCV, no display)."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import semantics as sem  # noqa: E402
from .ground import GroundMap  # noqa: E402
from .town import COLOR_RGB, Town  # noqa: E402


def draw_town(town: Town, ax=None, labels: bool = True, ground: GroundMap | None = None):
    """Roads, buildings labelled with their descriptions, lights, signs, spawn points."""
    if ax is None:
        w = town.bounds[2] - town.bounds[0]
        h = town.bounds[3] - town.bounds[1]
        _, ax = plt.subplots(figsize=(max(8, w / 18), max(6, h / 18)), dpi=110)
    g = ground or GroundMap(town)
    x0, y0, x1, y1 = town.bounds
    ax.imshow(g.top_down(), extent=(x0, x0 + g.w * 0.1, y0, y0 + g.h * 0.1), interpolation="nearest")
    for b in town.buildings:
        for r in (b.footprint,):
            fc = np.array(COLOR_RGB[b.color]) / 255
            ax.add_patch(plt.Rectangle((r[0], r[1]), r[2] - r[0], r[3] - r[1], fc=fc, ec="black", lw=0.6))
        if labels:
            cx, cy = b.center
            ax.text(
                cx,
                cy,
                f"{b.id}: {b.description}",
                fontsize=4.5,
                ha="center",
                va="center",
                color="black",
                bbox=dict(fc="white", ec="none", alpha=0.6, pad=0.3),
            )
    for lt in town.lights:
        for pole in lt.poles:
            ax.plot(*pole, "o", ms=3.5, mfc="orange", mec="black", mew=0.4)
    for sg in town.signs:
        if sg.kind == "stop":
            ax.plot(*sg.position, "8", ms=4.5, mfc="red", mec="white", mew=0.4)
        else:
            ax.text(
                *sg.position,
                str(sg.value),
                fontsize=4.5,
                color="red",
                ha="center",
                va="center",
                bbox=dict(boxstyle="circle", fc="white", ec="red", lw=0.6, pad=0.15),
            )
    sp = np.array([town.lane_pose(l, s)[:2] for l, s in town.spawn_points])
    ax.plot(sp[:, 0], sp[:, 1], ".", ms=1.2, color="cyan", alpha=0.6)
    for n in town.nodes:
        ax.text(n.x, n.y, f"J{n.id}" if n.kind == "junction" else f"b{n.id}", fontsize=4, color="white", ha="center", va="center")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_title(
        f"{town.name}: {len(town.buildings)} buildings, {len(town.lights)} lights, "
        f"{sum(s.kind == 'stop' for s in town.signs)} stop signs",
        fontsize=8,
    )
    ax.tick_params(labelsize=6)
    return ax


def save(fig_or_ax, path: str) -> None:
    fig = fig_or_ax.figure if hasattr(fig_or_ax, "figure") else fig_or_ax
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def montage(frames: list[tuple[Any, Any, Any]], depth_max: float = 60.0) -> np.ndarray:
    """Rows of (RGB | depth | segmentation) as one RGB image."""
    rows = []
    for rgb, depth, seg in frames:
        d = (np.clip(depth / depth_max, 0, 1) * 255).astype(np.uint8)
        d = np.stack([255 - d] * 3, -1)
        rows.append(np.concatenate([rgb, d, sem.colorize(seg)], axis=1))
    return np.concatenate(rows, axis=0)
