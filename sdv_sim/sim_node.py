"""Node `town_sim`: the simulator on the ROS graph.

It owns the clock. In lockstep mode (the default) it publishes every sensor of frame k
stamped with the frame's sim time, waits for a vehicle/control whose header stamp equals
that time, then steps 0.1 s; a control that does not come within `lockstep_timeout_s`
of wall time is counted in sim/events (lockstep_timeouts) and the frame is stepped
braked, with the last steering (a control stamped for another frame is counted as stale
and dropped). Until a controller has answered the first frame of an episode, the sim re-offers
that frame (same stamp) every timeout instead of stepping, so a graph that is still
discovering itself loses nothing; consumers de-duplicate by stamp.
In free-running mode it steps on a wall timer with the latest control, for live driving.
"""

from __future__ import annotations

import math
import time

from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sdv_interfaces.msg import GroundTruth, SimEvents, VehicleControl
from sensor_msgs.msg import CameraInfo, Image, Imu, NavSatFix
from std_msgs.msg import String
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage

from sdv_base.node_main import WALL, ranged, run_node
from sdv_base.ros_graph import EPISODE_CLOCK_GAP_S, EVENTS, LATCHED, RELIABLE, SENSOR

from . import ros_io
from .camera import CameraConfig
from .sim_env import EpisodeConfig, SimConfig, TownEnv
from .town_generator import FAMILIES
from .weather import PRESETS


class TownSimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("town_sim", **kwargs)
        P = ParameterDescriptor
        self.declare_parameter("town_family", "dense", P(description=f"town family: {', '.join(FAMILIES)}"))
        self.declare_parameter(
            "town_seed", 1100, P(description="town seed (non-negative); the town is a pure function of family and seed")
        )
        self.declare_parameter("episode_seed", 3, P(description="episode seed: spawn, NPCs, sensor noise"))
        self.declare_parameter("weather", "clear_noon", P(description=f"weather preset: {', '.join(PRESETS)}"))
        self.declare_parameter("npc_count", 4, P(description="number of NPC vehicles (0 allowed)"))
        self.declare_parameter("spawn_lane", -1, P(description="road lane id to spawn on; -1 = random from episode_seed"))
        self.declare_parameter("spawn_s", 0.0, P(description="metres along spawn_lane"))
        # 200x88: what the shipped segmenter and policies take (a policy resizes another size, saying so once)
        self.declare_parameter("camera_width", 200, ranged("camera width in pixels; read at start", 16, 4096, read_only=True))
        self.declare_parameter("camera_height", 88, ranged("camera height in pixels; read at start", 16, 4096, read_only=True))
        self.declare_parameter(
            "renderer",
            "tiny",
            P(description="tiny (CPU TinyRenderer; egl is refused, see README); read at start", read_only=True),
        )
        self.declare_parameter(
            "mode", "lockstep", P(description="lockstep: wait for the control of each frame; free: step on a wall timer")
        )
        self.declare_parameter(
            "lockstep_timeout_s",
            1.0,
            P(description="wall seconds to wait for a frame's control before stepping braked (counted)"),
        )
        self.declare_parameter("real_time_factor", 1.0, P(description="free mode: sim seconds per wall second"))
        self.declare_parameter("max_frames", 0, P(description="stop stepping after this many frames of an episode (0 = never)"))
        self.declare_parameter(
            "sensor_qos",
            "sensor_data",
            P(description="camera/imu/gnss QoS: sensor_data (best effort) or reliable; read at start", read_only=True),
        )
        # Values given at start (overrides, --ros-args -p) are checked like later changes.
        first = self._check_params(
            [
                self.get_parameter(n)
                for n in (
                    "town_family",
                    "weather",
                    "town_seed",
                    "episode_seed",
                    "npc_count",
                    "max_frames",
                    "lockstep_timeout_s",
                    "real_time_factor",
                    "mode",
                    "sensor_qos",
                )
            ]
        )
        if not first.successful:
            raise ValueError(first.reason)
        self.add_on_set_parameters_callback(self._check_params)

        g = self.get_parameter
        cam = CameraConfig(width=g("camera_width").value, height=g("camera_height").value)
        self.env = TownEnv(SimConfig(camera=cam, renderer=g("renderer").value))
        self.cam = cam
        sensor_qos = SENSOR if g("sensor_qos").value != "reliable" else RELIABLE
        self.pub_clock = self.create_publisher(Clock, "/clock", RELIABLE)
        self.pub_rgb = self.create_publisher(Image, "camera/rgb/image_raw", sensor_qos)
        self.pub_depth = self.create_publisher(Image, "camera/depth/image_raw", sensor_qos)
        self.pub_sem = self.create_publisher(Image, "camera/semantic/image_raw", sensor_qos)
        self.pub_info = self.create_publisher(CameraInfo, "camera/camera_info", sensor_qos)
        self.pub_imu = self.create_publisher(Imu, "vehicle/imu", sensor_qos)
        self.pub_gnss = self.create_publisher(NavSatFix, "vehicle/gnss", sensor_qos)
        # Odometry, ground truth and events are small and every lockstep consumer needs
        # every frame of them, so they are reliable.
        self.pub_odom = self.create_publisher(Odometry, "vehicle/odometry", RELIABLE)
        self.pub_gt = self.create_publisher(GroundTruth, "sim/ground_truth", RELIABLE)
        self.pub_npcs = self.create_publisher(PoseArray, "sim/npc_poses", RELIABLE)
        self.pub_events = self.create_publisher(SimEvents, "sim/events", EVENTS)
        self.pub_town = self.create_publisher(String, "sim/town", LATCHED)
        # TF as tf2's own broadcasters offer it: /tf reliable (depth 100), /tf_static latched
        self.pub_tf = self.create_publisher(TFMessage, "/tf", EVENTS)
        self.pub_tf_static = self.create_publisher(TFMessage, "/tf_static", LATCHED)
        self.create_subscription(VehicleControl, "vehicle/control", self._on_control, RELIABLE)
        self.create_service(Trigger, "~/reset", self._on_reset)

        self._time_base = 0.0  # sim time keeps rising across episodes; /clock never jumps back
        self._control = (0.0, 0.0, 1.0)
        self._awaiting: int | None = None
        self._published_wall = 0.0
        self._stale = 0
        self._running = False
        self.reset_episode()
        mode = g("mode").value
        if mode == "free":
            period = self.env.config.dt / max(g("real_time_factor").value, 1e-3)
            self.create_timer(period, self._free_step, clock=WALL)
        else:
            # wall time: under use_sim_time a timer on the node's clock would wait for the
            # /clock this node only advances when it steps
            self.create_timer(0.01, self._watchdog, clock=WALL)
        self.get_logger().info(f"town_sim ready: {self.env.town.name}, {mode} mode, {cam.width}x{cam.height} camera")

    # --- parameters and reset -------------------------------------------------------------
    def _check_params(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "town_family" and p.value not in FAMILIES:
                return SetParametersResult(
                    successful=False, reason=f"unknown town family {p.value!r}; choose one of {', '.join(FAMILIES)}"
                )
            if p.name == "weather" and p.value not in PRESETS:
                return SetParametersResult(
                    successful=False, reason=f"unknown weather {p.value!r}; choose one of {', '.join(PRESETS)}"
                )
            if p.name in ("town_seed", "episode_seed", "npc_count", "max_frames") and (
                not isinstance(p.value, int) or p.value < 0
            ):
                return SetParametersResult(successful=False, reason=f"{p.name} must be a non-negative integer, got {p.value!r}")
            if p.name == "spawn_s" and (not isinstance(p.value, (int, float)) or not math.isfinite(p.value)):
                return SetParametersResult(successful=False, reason=f"spawn_s must be a finite number of metres, got {p.value!r}")
            if p.name in ("lockstep_timeout_s", "real_time_factor") and (
                not isinstance(p.value, (int, float)) or not p.value > 0 or not math.isfinite(p.value)
            ):
                return SetParametersResult(successful=False, reason=f"{p.name} must be a positive number, got {p.value!r}")
            if p.name == "mode" and p.value not in ("lockstep", "free"):
                return SetParametersResult(successful=False, reason=f"unknown mode {p.value!r}; choose lockstep or free")
            if p.name == "sensor_qos" and p.value not in ("sensor_data", "reliable"):
                return SetParametersResult(
                    successful=False, reason=f"unknown sensor_qos {p.value!r}; choose sensor_data or reliable"
                )
        return SetParametersResult(successful=True)

    def _episode_config(self) -> EpisodeConfig:
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        spawn = (g("spawn_lane"), g("spawn_s")) if g("spawn_lane") >= 0 else None
        return EpisodeConfig(g("town_family"), g("town_seed"), g("episode_seed"), g("weather"), g("npc_count"), spawn)

    def reset_episode(self) -> None:
        """Start the episode the parameters name (the ~/reset service's work; the benchmark
        and collection call it in-process between episodes)."""
        if self._running:
            # whole milliseconds: a sum of 0.1 s frames drifts (844.9999999999999)
            self._time_base = round(self._time_base + self.env.time + EPISODE_CLOCK_GAP_S, 3)
        ep = self._episode_config()
        self.obs, _ = self.env.reset(options=ep)
        self._control = (0.0, 0.0, 1.0)
        self._answered = False
        self._running = True
        self._publish_town(ep)
        self.pub_tf_static.publish(ros_io.tf_static_msg(self.cam, self._stamp()))
        self._publish_frame()

    def _on_reset(self, request, response):
        try:
            self.reset_episode()
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().error(f"reset refused: {exc}")
            return response
        response.success = True
        response.message = f"episode started in {self.env.town.name} (episode seed {self._episode_config().episode_seed})"
        return response

    def _publish_town(self, ep: EpisodeConfig) -> None:
        import json

        info = json.loads(self.env.town.to_json())
        info["episode"] = {
            "episode_seed": ep.episode_seed,
            "weather": ep.weather,
            "npc_count": ep.npc_count,
            "start_time": self._time_base,
        }
        self.pub_town.publish(String(data=json.dumps(info)))

    # --- frame loop -----------------------------------------------------------------------
    def _stamp(self):
        return ros_io.stamp_of(self._time_base + self.obs.time)

    def _publish_frame(self) -> None:
        obs, stamp = self.obs, self._stamp()
        self.pub_clock.publish(Clock(clock=stamp))
        self.pub_tf.publish(ros_io.tf_msg(obs, stamp))
        if obs.rgb is not None:
            self.pub_rgb.publish(ros_io.image_msg(obs.rgb, "rgb8", stamp))
            self.pub_depth.publish(ros_io.image_msg(obs.depth, "32FC1", stamp))
            self.pub_sem.publish(ros_io.image_msg(obs.semantic, "mono8", stamp))
            self.pub_info.publish(ros_io.camera_info_msg(self.cam, stamp))
        self.pub_imu.publish(ros_io.imu_msg(obs, stamp))
        self.pub_gnss.publish(ros_io.gnss_msg(obs, stamp, self.env.config.gnss_noise_m))
        self.pub_gt.publish(ros_io.ground_truth_msg(obs, stamp))
        self.pub_npcs.publish(ros_io.npc_poses_msg(obs, stamp))
        self.pub_events.publish(ros_io.events_msg(obs, stamp, {"stale_controls": self._stale}))
        # Odometry last: a controller that waits for it has the rest of the frame too
        # (it should still match by stamp; DDS does not order different topics).
        self.pub_odom.publish(ros_io.odometry_msg(obs, stamp))
        self._awaiting = ros_io.stamp_ns(stamp)
        self._published_wall = time.monotonic()

    def _done(self) -> bool:
        mf = self.get_parameter("max_frames").value
        return mf > 0 and self.obs.frame >= mf

    def _advance(self) -> None:
        if self._done():
            self._awaiting = None
            return
        self.obs, *_ = self.env.step(*self._control)
        self._publish_frame()

    def _on_control(self, msg: VehicleControl) -> None:
        # a typed control always has its three values; one that is not finite is braked
        # on and counted by the simulator (invalid_controls in sim/events)
        control = ros_io.parse_control(msg)
        if self.get_parameter("mode").value != "lockstep":
            self._control = control
            return
        if self._awaiting is not None and ros_io.stamp_ns(msg.header.stamp) == self._awaiting:
            self._control = control
            self._answered = True
            self._advance()
        else:
            # A control for another frame is counted and dropped: holding it would let a
            # timeout apply an old command (a braked car pulled away on a stale throttle).
            self._stale += 1

    def _watchdog(self) -> None:
        if self._awaiting is None:
            return
        if time.monotonic() - self._published_wall < self.get_parameter("lockstep_timeout_s").value:
            return
        if not self._answered or self.count_publishers("vehicle/control") == 0:
            # Nobody drives yet (no controller, or it has not answered any frame of this
            # episode, e.g. still discovering us): offer the same frame again, do not step.
            self._publish_frame()
            return
        self.env.count_lockstep_timeout()
        # no controller answered: brake, keeping the steering (re-applying the last
        # control drove a car from 0.35 to 2.66 m/s over 8 timeouts on a stale throttle)
        self._control = (self._control[0], 0.0, 1.0)
        self.get_logger().warning(f"no control for frame {self.obs.frame} within timeout; braking", throttle_duration_sec=2.0)
        self._advance()

    def _free_step(self) -> None:
        self._advance()

    def destroy_node(self) -> None:
        self.env.close()
        super().destroy_node()


def main(args=None) -> None:
    run_node(TownSimNode, "town_sim", (ValueError,), args)


if __name__ == "__main__":
    main()
