"""On-policy data: the safety driver's rule, its node over real rclpy, and a collection
where the shipped memory policy drives while the expert labels and takes over."""

from __future__ import annotations

import json
import os

import pytest

from sdv_control.intervention import Controls, Intervention

GO = Controls(0.0, 0.6, 0.0)
STOP = Controls(0.0, 0.0, 0.8)


def test_the_learner_drives_while_it_keeps_its_lane():
    rule = Intervention()
    for _ in range(50):
        assert rule.decide(GO, STOP, 5.0, 0.2, 0.05, "cruise", 8.0) is GO
    assert rule.frames == {"learner": 50, "expert": 0} and rule.takeovers == {}


def test_leaving_the_lane_hands_the_wheel_to_the_expert_until_calm_for_hold_frames():
    rule = Intervention(hold_frames=5)
    learner, expert = Controls(0.3, 0.5, 0.0), Controls(-0.2, 0.4, 0.0)
    assert rule.decide(learner, expert, 5.0, 1.2, 0.0, "cruise", 8.0) is expert
    assert rule.reason == "off_lane"
    # back under the threshold but not yet centred: the expert keeps it
    for _ in range(10):
        assert rule.decide(learner, expert, 5.0, 0.5, 0.0, "cruise", 8.0) is expert
    for _ in range(4):
        assert rule.decide(learner, expert, 5.0, 0.1, 0.0, "cruise", 8.0) is expert
    assert rule.decide(learner, expert, 5.0, 0.1, 0.0, "cruise", 8.0) is learner  # the fifth calm frame
    assert rule.takeovers == {"off_lane": 1} and rule.summary()["frames"] == {"learner": 1, "expert": 15}
    rule.decide(learner, expert, 5.0, 0.0, 0.7, "cruise", 8.0)
    assert rule.reason == "heading" and rule.takeovers == {"off_lane": 1, "heading": 1}


def test_a_learner_driving_on_at_a_red_light_is_stopped_and_not_handed_back_while_the_expert_stands():
    rule = Intervention(hold_frames=3)
    assert rule.decide(GO, STOP, 6.0, 0.0, 0.0, "red_light", 2.0) is STOP and rule.reason == "would_not_stop"
    for _ in range(20):  # standing at the line: the expert holds the car while the light is red
        assert rule.decide(GO, STOP, 0.0, 0.0, 0.0, "red_light", 0.0) is STOP
    for _ in range(3):  # green: the expert goes, calm frames count
        rule.decide(GO, GO, 0.5, 0.0, 0.0, "cruise", 8.0)
    assert rule.decide(GO, GO, 1.0, 0.0, 0.0, "cruise", 8.0) is GO
    # the expert slowing for a curve is not a reason to take over
    assert rule.decide(GO, STOP, 8.0, 0.0, 0.0, "curve", 3.0) is GO


def test_a_learner_that_never_starts_is_started_by_the_expert():
    rule = Intervention(stall_frames=5)
    for _ in range(4):
        assert rule.decide(STOP, GO, 0.0, 0.0, 0.0, "cruise", 8.0) is STOP
    assert rule.decide(STOP, GO, 0.0, 0.0, 0.0, "cruise", 8.0) is GO and rule.reason == "stalled"
    rule.reset()
    assert not rule.expert_driving and rule.frames == {"learner": 0, "expert": 0} and rule.takeovers == {}


def test_safety_driver_node_answers_the_lockstep_with_one_of_the_two(ros_context):
    from conftest import spin_until
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sdv_interfaces.msg import ExpertCommand, VehicleControl

    from sdv_base.ros_graph import RELIABLE
    from sdv_control.intervention_node import SafetyDriverNode
    from sdv_sim import ros_io

    ctx, _ = ros_context
    node = SafetyDriverNode(context=ctx)
    io = Node("probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(io)
    got: dict[int, tuple] = {}
    io.create_subscription(
        VehicleControl,
        "vehicle/control",
        lambda m: got.__setitem__(ros_io.stamp_ns(m.header.stamp), ros_io.parse_control(m)),
        RELIABLE,
    )
    pub_l = io.create_publisher(VehicleControl, "policy/control", RELIABLE)
    pub_e = io.create_publisher(ExpertCommand, "expert/command", RELIABLE)
    pub_o = io.create_publisher(Odometry, "vehicle/odometry", RELIABLE)
    try:
        assert spin_until(
            ex, lambda: pub_l.get_subscription_count() and pub_e.get_subscription_count() and pub_o.get_subscription_count()
        )

        def frame(k: int, lateral: float) -> None:
            stamp = ros_io.stamp_of(k * 0.1)
            pub_l.publish(ros_io.control_msg(0.25, 0.5, 0.0, stamp))
            cmd = ExpertCommand(steer=-0.1, throttle=0.3, brake=0.0, lateral_m=lateral, heading_error=0.0)
            cmd.target_speed, cmd.reason = 8.0, "cruise"
            cmd.header.stamp = stamp
            pub_e.publish(cmd)
            odom = Odometry()
            odom.header.stamp = stamp
            odom.twist.twist.linear.x = 5.0
            pub_o.publish(odom)

        frame(1, 0.1)
        assert spin_until(ex, lambda: len(got) == 1)
        assert got[100_000_000] == pytest.approx((0.25, 0.5, 0.0))  # the learner's
        frame(2, 1.5)
        assert spin_until(ex, lambda: len(got) == 2)
        assert got[200_000_000] == pytest.approx((-0.1, 0.3, 0.0))  # off the lane: the expert's
        frame(3, float("nan"))
        assert spin_until(ex, lambda: len(got) == 3)
        assert got[300_000_000] == pytest.approx((0.0, 0.0, 1.0)) and node.bad_inputs == 1  # unreadable: brake
        assert node.rule.summary()["takeovers"] == {"off_lane": 1}
    finally:
        ex.shutdown()
        io.destroy_node()
        node.destroy_node()


def test_collection_with_the_policy_driving_records_who_drove(tmp_path):
    """`--driver policy`: the shipped memory policy drives through the real segmenter and
    encoder, the expert labels; the frames advance in lockstep and episode.json says how
    many frames each drove (a 60-frame cap makes the episode end early, so it is kept as
    rejected, with its metadata)."""
    from conftest import reserved_domain

    from sdv_bench.data.collect import REJECTED_DIR, CollectionWorker, plan_episodes

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    plan = plan_episodes(["dense"], [3], 1, seed=21, npc_range=(0, 0), noise_fraction=0.0)[0]
    w = CollectionWorker(str(tmp_path), domain_id=reserved_domain(17), max_frames=60, driver="policy")
    try:
        r = w.run(plan)
    finally:
        w.close()
    assert r["status"] == "rejected" and r["frames"] >= 60, r
    meta = json.loads((tmp_path / REJECTED_DIR / f"{plan.name}.json").read_text())
    drv = meta["driver"]
    assert drv["kind"] == "policy" and drv["checkpoint"].endswith("memory.pt")
    assert sum(drv["frames"].values()) >= 55 and drv["frames"]["learner"] > 0
    assert meta["outcome"]["counters"]["lockstep_timeouts"] == 0


def test_collect_refuses_a_checkpoint_without_the_policy_driver(tmp_path, capsys):
    from sdv_bench.data.collect import main

    assert main(["--out", str(tmp_path / "c"), "--checkpoint", "x.pt"]) == 2
    assert "--checkpoint is for --driver policy" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "c"), "--driver", "policy", "--backend", "ray"]) == 2
    assert not (tmp_path / "c").exists()
