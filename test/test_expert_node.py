"""The expert node and town_sim together over real rclpy, in lockstep."""

from __future__ import annotations

from conftest import spin_until
from nav_msgs.msg import Path
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sdv_interfaces.msg import ExpertCommand

from sdv_control.episodes import sample_episode
from sdv_control.expert_node import ExpertNode
from sdv_sim.commands import LowLevelCommand as C
from sdv_sim.sim_node import TownSimNode
from sdv_sim.town_generator import generate_town


def test_episode_end_to_end_through_nodes_in_lockstep(ros_context):
    ctx, _ = ros_context
    town = generate_town("dense", 1)
    spec, route = sample_episode(town, 5)
    P = Parameter
    sim = TownSimNode(
        context=ctx,
        parameter_overrides=[
            P("town_family", value="dense"),
            P("town_seed", value=1),
            P("episode_seed", value=5),
            P("npc_count", value=4),
            P("spawn_lane", value=spec.start.lane),
            P("spawn_s", value=float(spec.start.s)),
            P("camera_width", value=96),
            P("camera_height", value=48),
        ],
    )
    expert = ExpertNode(
        context=ctx,
        parameter_overrides=[
            P("destination_lane", value=spec.goal.lane),
            P("destination_s", value=float(spec.goal.s)),
            P("route_lanes", value=list(spec.lanes)),
        ],
    )
    probe = Node("probe", context=ctx)
    commands, paths = [], []
    probe.create_subscription(
        ExpertCommand,
        "expert/command",
        lambda m: commands.append(m.command),
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
    )
    probe.create_subscription(
        Path,
        "expert/route",
        paths.append,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    ex = SingleThreadedExecutor(context=ctx)
    for n in (sim, expert, probe):
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: expert.done, timeout=120.0), (sim.obs.frame, expert.last_error)
        c = sim.obs.counters
        assert c.lockstep_timeouts == 0
        assert c.collisions_vehicle == c.collisions_static == c.red_light_runs == c.stop_sign_runs == 0
        spin_until(ex, lambda: bool(paths), timeout=2.0)
        assert paths and len(paths[-1].poses) == len(route.waypoints)
        assert expert.route.lanes == list(spec.lanes)  # the episode's lanes, not any shortest route
        decision = spec.commands(route)[0].name
        assert decision in commands and commands[0] == C.LANE_FOLLOW.name
        assert 50 <= sim.obs.frame <= 1200
    finally:
        ex.shutdown()
        for n in (sim, expert, probe):
            n.destroy_node()


def test_expert_survives_silence_and_bad_town_message(ros_context):
    from std_msgs.msg import String

    ctx, _ = ros_context
    expert = ExpertNode(context=ctx, parameter_overrides=[Parameter("odometry_timeout_s", value=0.3)])
    pub_node = Node("bad_town", context=ctx)
    pub = pub_node.create_publisher(
        String,
        "sim/town",
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(expert)
    ex.add_node(pub_node)
    try:
        pub.publish(String(data="{not json"))
        spin_until(ex, lambda: False, timeout=1.5)  # spins through silence and the bad message
        assert expert.town is None and expert.expert is None
    finally:
        ex.shutdown()
        expert.destroy_node()
        pub_node.destroy_node()
