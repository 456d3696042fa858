"""The ROS plumbing's one home (sdv_base/ros_graph.py): a composed graph that starts,
spins and stops cleanly, and QoS profiles whose publishers and subscribers match."""

from std_msgs.msg import String

from sdv_base.ros_graph import EVENTS, INSTRUCTION, LATCHED, NEWEST_FRAME, RELIABLE, SEGMENTATION, SENSOR, ComposedGraph, latched


def test_a_composed_graph_delivers_on_each_profile_pair_and_closes_twice():
    from conftest import _domain_id
    from rclpy.node import Node

    graph = ComposedGraph(_domain_id())
    try:
        a = graph.add(Node("a", context=graph.context))
        b = graph.add(Node("b", context=graph.context))
        got: dict[str, list[str]] = {}
        # (publisher profile, subscriber profile) as the graph's topics use them
        pairs = {
            "text": (INSTRUCTION, latched(100)),
            "latched": (LATCHED, LATCHED),
            "reliable": (RELIABLE, EVENTS),
            "camera": (SENSOR, NEWEST_FRAME),
            "seg": (SEGMENTATION, SEGMENTATION),
        }
        pubs = {}
        for name, (pq, sq) in pairs.items():
            pubs[name] = a.create_publisher(String, f"t/{name}", pq)
            b.create_subscription(String, f"t/{name}", lambda m, k=name: got.setdefault(k, []).append(m.data), sq)
        assert graph.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 10.0)
        pubs["text"].publish(String(data="said before anyone listened"))  # latched: kept for late joiners
        late = graph.add(Node("late", context=graph.context))
        heard: list[str] = []
        late.create_subscription(String, "t/text", lambda m: heard.append(m.data), latched(100))
        for name, p in pubs.items():
            if name != "text":
                p.publish(String(data=name))
        assert graph.spin_until(lambda: len(got) == len(pairs) and heard, 10.0), (got, heard)
        assert heard == ["said before anyone listened"]
    finally:
        graph.close()
    graph.close()  # twice is harmless
