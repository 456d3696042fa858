"""One message must never stop a node (issue 37): deeply nested and huge JSON on every
JSON topic a node reads, through real DDS, and the nodes still answer afterwards; the
viewer draws a frame after a prediction whose numbers are not numbers; a lockstep
timeout brakes instead of re-applying the last control; a NaN spawn is refused in a line."""

from __future__ import annotations

import math

import pytest

from sdv_base import safe_json

NESTED = '{"sdv_signed":' + "[" * 995
DEEP = "[" * 5000


def test_safe_json_refuses_what_would_recurse_and_what_is_too_big():
    assert safe_json.loads('{"a": [1, {"b": "[[[["}]}') == {"a": [1, {"b": "[[[["}]}
    assert safe_json.nesting_depth('{"a": "\\"[[[[", "b": [[1]]}') == 3
    for bad in (NESTED, DEEP, "[" * 40 + "]" * 40, "not json", "x" * (2 << 20), b"\xff\xfe"):
        with pytest.raises(ValueError):
            safe_json.loads(bad)
    with pytest.raises(ValueError, match="expected a JSON dict"):
        safe_json.loads("[1, 2]")
    assert safe_json.loads("[1, 2]", want=list) == [1, 2]


def test_viewer_draws_after_a_prediction_whose_numbers_are_not_numbers():
    import numpy as np

    from sdv_bench.viewer.scene import overlay_frame, prediction_lines

    for bad in ("n/a", "", None, "1e999x", "nan"):
        lines = prediction_lines(
            "turn left",
            {"understood": True},
            {"command": "LEFT", "p_LEFT": bad, "light_present": bad, "speed": bad, "target_speed": bad},
        )
        img = overlay_frame(np.zeros((88, 200, 3), np.uint8), None, lines)
        assert img.shape[2] == 3


@pytest.mark.timeout(120)
def test_hostile_json_on_every_json_topic_leaves_every_node_up(ros_context):
    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION, LATCHED, RELIABLE
    from sdv_bench.benchmark_node import BenchmarkNode
    from sdv_bench.viewer.viewer_node import ViewerNode
    from sdv_control.expert_node import ExpertNode
    from sdv_language.encoder_node import InstructionEncoderNode

    ctx, _ = ros_context
    nodes = [
        ExpertNode(context=ctx),
        BenchmarkNode(context=ctx),
        InstructionEncoderNode(context=ctx),
        ViewerNode(context=ctx, parameter_overrides=[P("port", value=0)]),
    ]
    attacker = Node("attacker", context=ctx)
    pubs = {
        "sim/town": attacker.create_publisher(String, "sim/town", LATCHED),
        "benchmark/episode": attacker.create_publisher(String, "benchmark/episode", LATCHED),
        "instruction/status": attacker.create_publisher(String, "instruction/status", RELIABLE),
        "instruction/text": attacker.create_publisher(String, "instruction/text", INSTRUCTION),
    }
    results: list[dict] = []
    statuses: list[dict] = []

    def keep(into: list[dict]):
        def on(m) -> None:  # the attacker's own messages come back on instruction/status
            try:
                into.append(safe_json.loads(m.data))
            except ValueError:
                pass

        return on

    attacker.create_subscription(String, "benchmark/result", keep(results), LATCHED)
    attacker.create_subscription(String, "instruction/status", keep(statuses), RELIABLE)
    ex = SingleThreadedExecutor(context=ctx)
    for n in [*nodes, attacker]:
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), timeout=20.0)
        for payload in (NESTED, DEEP, '{"id": 1e999}', '{"family": [], "seed": {}}', "\x00\x01", "[]", '"x"'):
            for p in pubs.values():
                p.publish(String(data=payload))
            ex.spin_once(timeout_sec=0.05)
        spin_until(ex, lambda: False, timeout=2.0)
        # every node is still there and serving: the benchmark answers a bad definition, the
        # encoder a good instruction
        assert any(r.get("end_reason") == "invalid_episode" for r in results)
        pubs["instruction/text"].publish(String(data="turn left at the next junction"))
        assert spin_until(ex, lambda: any(s.get("text") == "turn left at the next junction" for s in statuses), timeout=10.0)
        assert all(n.context.ok() for n in nodes)
    finally:
        ex.shutdown()
        for n in [*nodes, attacker]:
            n.destroy_node()


def test_a_lockstep_timeout_brakes_and_a_nan_spawn_is_refused(ros_context):
    from rclpy.parameter import Parameter as P

    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
    sim = TownSimNode(
        context=ctx, parameter_overrides=[P("camera_width", value=64), P("camera_height", value=32), P("npc_count", value=0)]
    )
    try:
        sim._control = (0.2, 1.0, 0.0)  # a full-throttle control from the last frame answered
        sim._answered = True
        sim.count_publishers = lambda topic: 1  # a controller is there, but silent
        sim._published_wall = -1e9
        sim._awaiting = 1
        sim._watchdog()
        assert sim._control == (0.2, 0.0, 1.0) and sim.obs.counters.lockstep_timeouts == 1
        r = sim.set_parameters([P("spawn_s", value=math.nan)])[0]
        assert not r.successful and "spawn_s must be a finite number" in r.reason
    finally:
        sim.destroy_node()
