"""The running graph as a picture: every node on the left publishes to topics in the
middle, which every node on the right subscribes to (the same node on both sides), as
discovered from DDS by `sdv-graph --graph-png`, so the README's picture is of the graph
that ran, not of a drawing that can drift from it.

Pure (matplotlib, no rclpy): it draws rows of (topic, type, publishers, subscribers).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

Row = tuple[str, str, list[str], list[str]]  # topic, type, publishers, subscribers

ORDER = ("town_sim", "segmenter", "instruction_encoder", "policy", "expert", "benchmark", "recorder", "viewer")


def _order(names: set[str]) -> list[str]:
    return sorted(names, key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n))


def draw_topic_graph(rows: list[Row], path: str, title: str = "") -> None:
    """Publishers -> topic -> subscribers, one line per edge, coloured by publisher."""
    rows = [r for r in rows if r[2] or r[3]]
    nodes = _order({n for r in rows for n in r[2] + r[3]})
    rank = {n: k for k, n in enumerate(nodes)}
    topics = sorted(rows, key=lambda r: (min((rank[n] for n in r[2]), default=len(nodes)), r[0]))
    n_t, n_n = len(topics), max(len(nodes), 1)
    height = max(n_t, n_n) * 0.42 + 1.2
    fig, ax = plt.subplots(figsize=(15, height))
    ax.set_xlim(-0.2, 3.2)
    ax.set_ylim(-1.0, max(n_t, n_n) - 0.5)
    ax.invert_yaxis()
    ax.axis("off")
    span = max(n_t, n_n) - 1

    def node_y(k: int) -> float:
        return k * span / max(n_n - 1, 1)

    def topic_y(k: int) -> float:
        return k * span / max(n_t - 1, 1)

    colours = plt.get_cmap("tab10")
    y_of = {n: node_y(k) for k, n in enumerate(nodes)}
    for k, (topic, typ, pubs, subs) in enumerate(topics):
        ty = topic_y(k)
        for p in pubs:
            if p in y_of:
                ax.plot([0.45, 1.15], [y_of[p], ty], color=colours(nodes.index(p) % 10), lw=1.2, alpha=0.8)
        for s in subs:
            if s in y_of:
                ax.plot([1.95, 2.65], [ty, y_of[s]], color=colours(rank[pubs[0]] % 10 if pubs else 7), lw=1.2, alpha=0.8)
        ax.text(
            1.55,
            ty,
            f"{topic}\n{typ.split('/')[-1]}",
            ha="center",
            va="center",
            fontsize=7.5,
            bbox=dict(boxstyle="round,pad=0.25", fc="#f4f4f4", ec="#999999"),
        )
    for n in nodes:
        c = colours(nodes.index(n) % 10)
        for x in (0.2, 2.85):
            ax.text(
                x,
                y_of[n],
                n,
                ha="center",
                va="center",
                fontsize=9,
                fontweight="bold",
                color="white",
                bbox=dict(boxstyle="round,pad=0.4", fc=c, ec="black"),
            )
    for x, label in ((0.2, "publishes"), (1.55, "topic and message type"), (2.85, "subscribes")):
        ax.text(x, -0.75, label, ha="center", fontsize=9, style="italic")
    if title:
        ax.set_title(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
