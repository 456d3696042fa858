"""Pictures of routes: the planned route coloured by low-level command, the driven
trajectory on top, over the town map."""

from __future__ import annotations

import numpy as np

from sdv_sim.commands import LowLevelCommand as C
from sdv_sim.town import Town
from sdv_sim.town_map import draw_town, save

from .route_planner import Route

COMMAND_COLORS = {C.LANE_FOLLOW: "#1f77b4", C.LEFT: "#d62728", C.RIGHT: "#2ca02c", C.STRAIGHT: "#ff7f0e", C.STOP: "#9467bd"}


def plot_route(town: Town, route: Route, trajectory: list[tuple[float, float]] | None, path: str, title: str = "") -> None:
    ax = draw_town(town, labels=True)
    wp = route.waypoints
    for k in range(len(wp) - 1):
        ax.plot(
            wp[k : k + 2, 0],
            wp[k : k + 2, 1],
            "-",
            lw=3.5,
            color=COMMAND_COLORS[route.commands[k]],
            alpha=0.8,
            solid_capstyle="butt",
        )
    for cmd, col in COMMAND_COLORS.items():
        ax.plot([], [], "-", lw=3, color=col, label=cmd.name)
    if trajectory:
        tr = np.array(trajectory)
        ax.plot(tr[:, 0], tr[:, 1], "-", lw=1.0, color="black", label="driven")
    ax.plot(*wp[0], "o", ms=6, mfc="white", mec="black")
    ax.plot(*wp[-1], "*", ms=10, mfc="yellow", mec="black")
    ax.legend(fontsize=6, loc="upper right")
    if title:
        ax.set_title(title, fontsize=8)
    save(ax, path)
