"""Node `expert`: the route planner + PID expert on the ROS graph.

It rebuilds the town's lane graph from sim/town (family + seed), plans a route from the
car's first pose of each episode (to `destination_lane`/`destination_s`, or a sampled
single- or two-decision episode), and answers every frame with a vehicle/control stamped
like that frame. A frame is answered once its odometry, ground truth and NPC poses (all
stamped alike) are in. It also publishes the low-level command it executes and the
route. Without odometry it keeps running and says so.
"""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sdv_interfaces.msg import ExpertCommand, GroundTruth, InstructionIntent, VehicleControl
from std_msgs.msg import String

from sdv_base import safe_json
from sdv_base.node_main import WALL, check_choices, choice, ranged, run_node
from sdv_base.ros_graph import LATCHED, RELIABLE
from sdv_sim import ros_io
from sdv_sim.geometry import to_body_frame
from sdv_sim.town_generator import generate_town

from .behaviour import BEHAVIOURS
from .episodes import sample_episode
from .expert import Expert, WorldView
from .intent_hold import IntentHold
from .noise import SteeringNoise
from .route_planner import LanePosition, RouteError, RoutePlanner


class ExpertNode(Node):
    def __init__(self, **kwargs):
        super().__init__("expert", **kwargs)
        P = ParameterDescriptor
        self.declare_parameter("behaviour", "normal", choice("driving style", tuple(BEHAVIOURS)))
        self.declare_parameter("noise", False, P(description="inject triangular steering noise (the label stays clean)"))
        self.declare_parameter("route_seed", 0, P(description="seed of the sampled episode when no destination is given"))
        self.declare_parameter("decisions", 1, ranged("instructed junction decisions of a sampled episode", 1, 5))
        self.declare_parameter("destination_lane", -1, P(description="destination lane id; -1 samples an episode"))
        self.declare_parameter("destination_s", 0.0, P(description="metres along destination_lane"))
        self.declare_parameter(
            "route_lanes",
            [-1],
            P(description="lane sequence to follow to the destination (an episode's lanes); [-1] = shortest route"),
        )
        self.declare_parameter(
            "odometry_timeout_s", 2.0, ranged("warn when odometry is silent this long, in seconds", 0.01, 3600.0)
        )
        self.declare_parameter(
            "drive",
            True,
            P(
                description="answer vehicle/control; false = route advisor only (expert/command, expert/route) "
                "for the privileged baselines cil and gcil"
            ),
        )
        check_choices(self, {"behaviour": tuple(BEHAVIOURS)})
        self.bad_ground_truth = 0
        self.pub_control = self.create_publisher(VehicleControl, "vehicle/control", RELIABLE)
        self.pub_command = self.create_publisher(ExpertCommand, "expert/command", RELIABLE)
        self.pub_route = self.create_publisher(Path, "expert/route", LATCHED)
        self.create_subscription(String, "sim/town", self._on_town, LATCHED)
        self.create_subscription(Odometry, "vehicle/odometry", self._on_odom, RELIABLE)
        # the passenger's stop / wait / go on / cancel: the expert follows its route, not
        # the words, but it stops when told to (sdv_control.intent_hold)
        self.hold = IntentHold()
        self._normalized: str | None = None
        self._speed = 0.0
        self.create_subscription(InstructionIntent, "instruction/intent", self._on_intent, LATCHED)
        self.create_subscription(String, "instruction/normalized", self._on_normalized, LATCHED)
        self.create_subscription(GroundTruth, "sim/ground_truth", self._on_gt, RELIABLE)
        self.create_subscription(PoseArray, "sim/npc_poses", self._on_npcs, RELIABLE)
        self.create_timer(0.5, self._check_alive, clock=WALL)
        self.town = None
        self.expert: Expert | None = None
        self.route = None
        self.done = False
        self._start_time = 0.0
        self._frames: dict[int, dict] = {}
        self._last_odom = time.monotonic()
        self._episode_key = None
        self.last_error: str | None = None

    # --- inputs ---------------------------------------------------------------------------
    def _on_town(self, msg: String) -> None:
        try:
            info = safe_json.loads(msg.data)
            key = (info["family"], info["seed"], info["episode"]["start_time"])
        except (ValueError, KeyError, TypeError) as exc:
            self.get_logger().error(f"malformed sim/town message ignored: {exc}")
            return
        if self.town is None or (self.town.family, self.town.seed) != key[:2]:
            self.town = generate_town(info["family"], info["seed"])
        self._start_time = float(info["episode"]["start_time"])
        self._episode_key = key
        self.expert, self.route, self.done, self.last_error = None, None, False, None
        self._frames.clear()
        self.get_logger().info(f"new episode in {self.town.name}")

    def _part(self, stamp, name, value) -> None:
        k = ros_io.stamp_ns(stamp)
        if self._episode_key is not None and k < round(self._start_time * 1e9) - 1000:
            return  # a late message of the previous episode: planning on it would use its pose
        self._frames.setdefault(k, {})[name] = value
        frame = self._frames[k]
        if {"odom", "gt", "npcs"} <= frame.keys():
            del self._frames[k]
            for old in [s for s in self._frames if s < k]:
                del self._frames[old]  # frames that will never complete
            self._answer(k, frame)

    def _on_odom(self, msg: Odometry) -> None:
        self._last_odom = time.monotonic()
        self._speed = float(msg.twist.twist.linear.x)
        self._part(msg.header.stamp, "odom", msg)

    def _on_gt(self, msg: GroundTruth | DiagnosticArray) -> None:
        self._part(msg.header.stamp, "gt", ros_io.parse_ground_truth(msg))

    def _on_npcs(self, msg: PoseArray) -> None:
        self._part(msg.header.stamp, "npcs", ros_io.parse_npc_poses(msg))

    def _check_alive(self) -> None:
        silent = time.monotonic() - self._last_odom
        if silent > self.get_parameter("odometry_timeout_s").value:
            self.get_logger().warning(f"no vehicle/odometry for {silent:.1f} s; waiting", throttle_duration_sec=5.0)

    # --- planning and control -------------------------------------------------------------
    def _plan(self, x: float, y: float, yaw: float) -> None:
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        planner = RoutePlanner(self.town)
        start = planner.locate(x, y, yaw)
        lanes = [int(v) for v in g("route_lanes")]
        if g("destination_lane") >= 0 and lanes and lanes[0] >= 0:
            # Follow the episode's own lanes: between two places a grid town often has
            # several equally short routes, and the instruction describes this one.
            if start.lane != lanes[0]:
                raise RouteError(f"the car is on lane {start.lane}, the route starts on lane {lanes[0]}")
            route = planner.route_along(lanes, start, LanePosition(g("destination_lane"), g("destination_s")))
        elif g("destination_lane") >= 0:
            route = planner.plan(start, LanePosition(g("destination_lane"), g("destination_s")))
        else:
            _, route = sample_episode(self.town, g("route_seed"), n_decisions=g("decisions"), start=start)
        rng = np.random.default_rng([0x401, self.town.seed, g("route_seed")])
        self.expert = Expert(self.town, route, g("behaviour"), SteeringNoise(rng, enabled=g("noise")))
        self.route = route
        path = Path()
        path.header.frame_id = ros_io.MAP_FRAME
        path.header.stamp = self.get_clock().now().to_msg()
        for (px, py), cmd in zip(route.waypoints, route.commands, strict=False):
            ps = PoseStamped()
            ps.header.frame_id = ros_io.MAP_FRAME
            ps.pose.position.x, ps.pose.position.y = float(px), float(py)
            ps.pose.position.z = float(int(cmd))  # the low-level command id of the waypoint
            path.poses.append(ps)
        self.pub_route.publish(path)
        cmds = [j.command.name for j in route.junctions]
        self.get_logger().info(f"route planned: {route.length:.0f} m through {cmds}")

    def _answer(self, stamp_ns: int, frame: dict) -> None:
        stamp = frame["odom"].header.stamp
        if self.town is None:
            self._publish_control(stamp, (0.0, 0.0, 1.0))
            return
        x, y, yaw, speed = ros_io.odometry_pose(frame["odom"])
        if self.expert is None and self.last_error is None:
            try:
                self._plan(x, y, yaw)
            except (RouteError, ValueError) as exc:
                self.last_error = str(exc)
                self.get_logger().error(f"cannot plan: {exc}; holding the brake")
        if self.expert is None:
            self._publish_control(stamp, (0.0, 0.0, 1.0))
            return
        gt = frame["gt"]
        tl, ss = gt.get("traffic_light", {}), gt.get("stop_sign", {})
        t = stamp_ns * 1e-9 - self._start_time
        try:
            w = WorldView(
                t,
                x,
                y,
                yaw,
                speed,
                tl.get("state") if tl.get("present") == "1" else None,
                float(tl["distance_m"]) if tl.get("present") == "1" else None,
                int(ss["id"]) if ss.get("present") == "1" else None,
                float(ss["distance_m"]) if ss.get("present") == "1" else None,
                tuple(frame["npcs"]),
            )
        except (KeyError, ValueError, TypeError) as exc:
            # found by fuzzing: a light "present" without a readable distance raised out
            # of the callback and killed the node; an expert that cannot read the light
            # it must obey brakes, and says so
            self.bad_ground_truth += 1
            self.get_logger().warning(
                f"unreadable sim/ground_truth ({type(exc).__name__}: {exc}); braking ({self.bad_ground_truth} so far)",
                throttle_duration_sec=5.0,
            )
            self._publish_control(stamp, (0.0, 0.0, 1.0))
            return
        out = self.expert.step(w)
        if out.done and not self.done:
            self.done = True
            self.get_logger().info("destination reached")
        control = (0.0, 0.0, 1.0) if self.done else out.executed
        self._publish_control(stamp, control)
        gx, gy = self.route.waypoints[-1]
        forward, left = to_body_frame(float(gx), float(gy), x, y, yaw)
        msg = ExpertCommand(
            command=out.command.name,
            command_id=int(out.command),
            goal_forward=float(forward),
            goal_left=float(left),
            steer=float(out.steer),
            throttle=float(out.throttle),
            brake=float(out.brake),
            target_speed=float(out.target_speed),
            reason=out.reason,
            remaining_m=float(out.remaining_m),
            done=bool(self.done),
            noise_active=bool(self.expert.noise and self.expert.noise.active),
            lateral_m=float(out.lateral_error_m),
            heading_error=float(out.heading_error_rad),
        )
        msg.header.stamp = stamp
        self.pub_command.publish(msg)

    def _on_intent(self, msg: InstructionIntent) -> None:
        if self.hold.on_intent(msg.intent, msg.seq, msg.instruction or None, self._normalized) == "cancel":
            self.hold.hold_until_new("cancel")  # no instruction in force: it stops and waits for one

    def _on_normalized(self, msg: String) -> None:
        self.hold.new_instruction()  # every instruction taken (said again too) releases a stop
        self._normalized = msg.data

    def _publish_control(self, stamp, control: tuple[float, float, float]) -> None:
        if not self.get_parameter("drive").value:
            return
        steer, throttle, brake = self.hold.apply_control(control, self._speed)
        self.pub_control.publish(ros_io.control_msg(steer, throttle, brake, stamp))


def main(args=None) -> None:
    run_node(ExpertNode, "expert", (ValueError,), args)


if __name__ == "__main__":
    main()
