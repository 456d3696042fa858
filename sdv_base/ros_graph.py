"""The ROS plumbing every sdv graph repeats, in one home: the QoS profiles of its topics
and the composed graph (nodes in one process, on their own rclpy context and domain,
spun by one executor) that the demo, collection, the benchmark, the loop benchmarks and
the tests build.

Why the profiles live here: a publisher and a subscriber only match when their QoS is
compatible (a volatile publisher of `instruction/text` is not heard by the encoder's
transient-local subscription; a best-effort camera publisher is not heard by a reliable
reader), so the profile of a topic is part of its contract, like its type. Each profile
is named for the role it plays:

- `RELIABLE`: every message of a lockstep frame must arrive (control, odometry, ground
  truth, predictions), depth 10;
- `EVENTS`: bursts that must not be lost (sim/events, a recorder's reliable topics),
  depth 100;
- `LATCHED`: state a late joiner needs at once (the instruction in force, the town, a
  route, a result), depth 1, transient local;
- `INSTRUCTION`: the operator's words (instruction/text publishers), depth 10, transient
  local, so an instruction sent before the encoder is up is still heard;
- `SENSOR`: camera streams, best effort, depth 5 (ROS's sensor-data profile, with the
  depth these consumers were measured with);
- `NEWEST_FRAME`: a reader that only ever wants the newest image (the segmenter, the
  viewer), best effort, depth 1: older frames are overwritten, never queued;
- `SEGMENTATION`: the segmenter's output, reliable, depth 5 (the policy waits for it).

Import rclpy only through here and sdv_base.node_main / ros_io; the pure cores never do.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def reliable(depth: int = 10) -> QoSProfile:
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


def latched(depth: int = 1) -> QoSProfile:
    return QoSProfile(
        depth=depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def best_effort(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)


RELIABLE = reliable(10)
EVENTS = reliable(100)
LATCHED = latched(1)
INSTRUCTION = latched(10)
SENSOR = best_effort(5)
NEWEST_FRAME = best_effort(1)
SEGMENTATION = reliable(5)
# How far town_sim's clock leaps at a new episode: a stamp gap this long is a new
# episode to a consumer, never frames it lost. It was 1 s, which the segmenter's drop
# count (gaps under 5 s) took for 10 lost frames at each of the benchmark's two resets
# per episode: "fell behind: 20 frames dropped" at every episode of a benchmark.
EPISODE_CLOCK_GAP_S = 10.0


class ComposedGraph:
    """Nodes in one process on a context of their own (so several graphs, or a graph and
    the tests, can live in one process on different domains), one single-threaded
    executor, and a shutdown that destroys every node before the context goes: a node
    that published while its context went down was the source of the `publisher's
    context is invalid` tracebacks on Ctrl-C.

        graph = ComposedGraph(domain_id=42)
        sim = graph.add(TownSimNode(context=graph.context))
        graph.spin_until(lambda: sim.obs is not None, timeout_s=10)
        graph.close()
    """

    def __init__(self, domain_id: int | None = None):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list[Any] = []
        self._closed = False

    def add(self, node: Any) -> Any:
        """Add a node made with `context=self.context`; returns it."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_once(self, timeout_sec: float = 0.01) -> None:
        self.executor.spin_once(timeout_sec=timeout_sec)

    def spin_until(self, done: Callable[[], bool], timeout_s: float, step_s: float = 0.01) -> bool:
        """Spin until `done()` or `timeout_s` of wall time; whether it got done."""
        end = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=step_s)
        return True

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        """Stop the executor, destroy the nodes (newest first), then the context. Twice is
        harmless."""
        if self._closed:
            return
        import rclpy

        self._closed = True
        self.executor.shutdown()
        for n in reversed(self.nodes):
            n.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> ComposedGraph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
