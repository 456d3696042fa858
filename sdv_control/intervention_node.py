"""Node `safety_driver`: a learner drives, the expert takes the wheel when it must.

For on-policy (DAgger) data collection: the policy's control comes in on `policy/control`
(the policy node remapped, `vehicle/control:=policy/control`), the expert runs with
`drive:=false` and advises on `expert/command` (its clean control, its reason and target
speed, the car's lateral and heading error against the route), and this node answers
town_sim's lockstep on `vehicle/control`, stamped like the frame, with one of the two
(`sdv_control.intervention`). The recorder records the executed control; the dataset's
labels stay the expert's. A frame whose inputs are unreadable is answered with the brake.
"""

from __future__ import annotations

import math

from nav_msgs.msg import Odometry
from rclpy.node import Node
from sdv_interfaces.msg import ExpertCommand, VehicleControl

from sdv_base.node_main import ranged, run_node
from sdv_base.ros_graph import RELIABLE
from sdv_sim import ros_io

from .intervention import Controls, Intervention

_KEEP = 50  # frames waiting for their other half


class SafetyDriverNode(Node):
    def __init__(self, **kwargs):
        super().__init__("safety_driver", **kwargs)
        self.declare_parameter("max_lateral_m", 0.9, ranged("take over beyond this distance from the route, m", 0.1, 5.0))
        self.declare_parameter(
            "max_heading_rad", 0.5, ranged("take over beyond this heading error against the route, rad", 0.05, 3.2)
        )
        self.declare_parameter("hold_frames", 15, ranged("calm frames before handing back", 1, 1000))
        self.declare_parameter(
            "stall_frames", 30, ranged("standing frames, while the expert would go, before taking over", 1, 1000)
        )
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        self.rule = Intervention(
            g("max_lateral_m"), g("max_heading_rad"), stall_frames=g("stall_frames"), hold_frames=g("hold_frames")
        )
        self.pub_control = self.create_publisher(VehicleControl, "vehicle/control", RELIABLE)
        self.create_subscription(VehicleControl, "policy/control", lambda m: self._part(m.header.stamp, "learner", m), RELIABLE)
        self.create_subscription(ExpertCommand, "expert/command", lambda m: self._part(m.header.stamp, "expert", m), RELIABLE)
        self.create_subscription(Odometry, "vehicle/odometry", lambda m: self._part(m.header.stamp, "odom", m), RELIABLE)
        self._frames: dict[int, dict] = {}
        self.bad_inputs = 0

    def reset(self) -> None:
        """A new episode: the learner starts with the wheel."""
        self.rule.reset()
        self._frames.clear()

    def _part(self, stamp, name: str, msg) -> None:
        key = ros_io.stamp_ns(stamp)
        f = self._frames.setdefault(key, {})
        f[name] = msg
        if len(f) == 3:
            del self._frames[key]
            self._answer(stamp, f)
        while len(self._frames) > _KEEP:
            self._frames.pop(min(self._frames))

    def _answer(self, stamp, f: dict) -> None:
        try:
            learner = Controls(*ros_io.parse_control(f["learner"]))
            kv = ros_io.expert_command_fields(f["expert"])
            expert = Controls(float(kv["steer"]), float(kv["throttle"]), float(kv["brake"]))
            lat, head = float(kv["lateral_m"]), float(kv["heading_error"])
            target, reason = float(kv["target_speed"]), kv["reason"]
            speed = float(f["odom"].twist.twist.linear.x)
            if not all(map(math.isfinite, (*vars(learner).values(), *vars(expert).values(), lat, head, target, speed))):
                raise ValueError("a value is not finite")
        except (IndexError, KeyError, ValueError) as exc:
            self.bad_inputs += 1
            self.get_logger().warning(f"unreadable inputs ({exc}); braking ({self.bad_inputs} so far)", throttle_duration_sec=5.0)
            self.pub_control.publish(ros_io.control_msg(0.0, 0.0, 1.0, stamp))
            return
        was = self.rule.expert_driving
        c = self.rule.decide(learner, expert, speed, lat, head, reason, target)
        if self.rule.expert_driving != was:
            self.get_logger().debug(
                f"expert takes the wheel ({self.rule.reason})" if self.rule.expert_driving else "learner drives again"
            )
        self.pub_control.publish(ros_io.control_msg(c.steer, c.throttle, c.brake, stamp))


def main(args=None) -> None:
    run_node(SafetyDriverNode, "safety_driver", (ValueError,), args)


if __name__ == "__main__":
    main()
