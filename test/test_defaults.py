"""The nodes' own defaults make one working graph: config/sdv.yaml holds exactly the
nodes' declared defaults, and four nodes started one by one with no parameters (as `ros2
run` starts them) drive the car through a junction on a spoken instruction."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _node_classes():
    from sdv_bench.benchmark_node import BenchmarkNode
    from sdv_control.expert_node import ExpertNode
    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode

    return {
        "town_sim": TownSimNode,
        "segmenter": SegmenterNode,
        "instruction_encoder": InstructionEncoderNode,
        "policy": PolicyNode,
        "expert": ExpertNode,
        "benchmark": BenchmarkNode,
    }


def test_the_params_file_holds_the_nodes_own_defaults(ros_context):
    from rclpy.parameter import Parameter

    from sdv_bench.viewer.viewer_node import DEFAULT_PORT, ViewerNode

    ctx, _ = ros_context
    cfg = yaml.safe_load((ROOT / "config" / "sdv.yaml").read_text())
    classes = _node_classes()
    assert set(cfg) == set(classes) | {"viewer", "/**"}
    # beyond the defaults, the graph sets one thing for every node: their clocks on /clock
    assert cfg["/**"]["ros__parameters"] == {"use_sim_time": True}
    for name, cls in classes.items():
        node = cls(context=ctx)
        try:
            for key, value in cfg[name]["ros__parameters"].items():
                assert node.get_parameter(key).value == value, (
                    f"{name}.{key}: yaml {value!r}, node default {node.get_parameter(key).value!r}"
                )
        finally:
            node.destroy_node()
    # the viewer listens on its port as it starts: started on any free one, its default read from the module
    viewer = ViewerNode(context=ctx, parameter_overrides=[Parameter("port", value=0)])
    try:
        for key, value in cfg["viewer"]["ros__parameters"].items():
            want = DEFAULT_PORT if key == "port" else viewer.get_parameter(key).value
            assert want == value, f"viewer.{key}: yaml {value!r}, node default {want!r}"
    finally:
        viewer.destroy_node()


def _yaw(msg) -> float:
    q = msg.pose.pose.orientation
    return 2.0 * math.atan2(q.z, q.w)


@pytest.mark.timeout(420)
def test_four_nodes_started_with_no_parameters_drive_on_an_instruction(tmp_path):
    """town_sim, segmenter, instruction_encoder and policy, each its own process through its
    console script, with no parameter at all; sdv-say says "turn left at the next junction"
    and the car turns left through the junction."""
    import rclpy
    from conftest import reserved_domain
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from sdv_base.ros_graph import RELIABLE

    dom = reserved_domain(19)
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop("ROS_LOCALHOST_ONLY", None)
    names = ("town_sim", "segmenter", "instruction_encoder", "policy")
    # each node's log to a file (a pipe nobody reads fills and blocks the node)
    logs = {n: open(tmp_path / f"{n}.log", "w") for n in names}
    procs = [
        subprocess.Popen([str(BIN / n)], env=env, stdout=logs[n], stderr=subprocess.STDOUT, start_new_session=True) for n in names
    ]

    def tails() -> str:
        return "\n".join(f"--- {n}:\n" + (tmp_path / f"{n}.log").read_text()[-1500:] for n in names)

    ctx = Context()
    rclpy.init(context=ctx, domain_id=dom)
    poses: list[tuple[int, float, float, float]] = []
    try:
        node = Node("watcher", context=ctx)

        def on_odom(m):
            poses.append(
                (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.pose.pose.position.x, m.pose.pose.position.y, _yaw(m))
            )

        node.create_subscription(Odometry, "vehicle/odometry", on_odom, RELIABLE)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)

        def spin(seconds: float, until=lambda: False) -> bool:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
                if until():
                    return True
                for p in procs:
                    assert p.poll() is None, f"{p.args[0]} exited {p.returncode}:\n{tails()}"
            return until()

        # lockstep: frames advance only once the policy answers each one, so a growing
        # stamp says the four are up and talking (the car holds the brake: no instruction yet)
        # (minutes on a loaded 2-core machine: four processes load torch and their checkpoints)
        assert spin(240, lambda: len({p[0] for p in poses}) >= 20), f"the graph did not come up on its defaults:\n{tails()}"
        x0, y0, yaw0 = poses[-1][1:]
        assert math.hypot(poses[0][1] - x0, poses[0][2] - y0) < 0.5  # no instruction, no driving
        say = subprocess.run(
            [str(BIN / "sdv-say"), "--wait", "20", "turn left at the next junction"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert say.returncode == 0, say.stdout + say.stderr

        def turned_left() -> bool:
            _, x, y, yaw = poses[-1]
            d = (yaw - yaw0 + math.pi) % (2 * math.pi) - math.pi
            return d > math.radians(70) and math.hypot(x - x0, y - y0) > 15.0

        assert spin(150, turned_left), f"the car did not turn left: from {(x0, y0, yaw0)} to {poses[-1][1:]}\n{tails()}"
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        for f in logs.values():
            f.close()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize(
    "node, param",
    [
        ("town_sim", "camera_width"),
        ("segmenter", "input_width"),
        ("instruction_encoder", "max_rate_hz"),
        ("policy", "decision"),
        ("expert", "behaviour"),
        ("benchmark", "status_every"),
        ("viewer", "port"),
        ("recorder", "storage"),
        ("safety_driver", None),
    ],
)
def test_every_node_answers_help_with_its_parameters_and_exits(node, param):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    extra = ["--ros-args", "-p", "port:=0"] if node == "viewer" else []  # the viewer listens as it starts
    r = subprocess.run([str(BIN / node), "--help", *extra], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith(f"usage: ros2 run sdv {node}") and "parameters (" in r.stdout
    if param:
        assert f"\n  {param} = " in r.stdout, r.stdout
