"""Node `viewer`: the graph live in the Foxglove app, through foxglove-sdk's WebSocket server.

Open the Foxglove app, "Open connection", `ws://<host>:<port>` (default
ws://127.0.0.1:8765), and load docs/foxglove_layout.json. Channels:

- `/camera/overlay` (foxglove.CompressedImage, JPEG): the camera with the segmentation
  blended in and the instruction in force, the encoder's refusal if any, the policy's
  command / light / limit / speeds and a memory policy's progress written on it;
- `/policy/prediction` (JSON): every value of the latest policy/prediction;
- `/instruction` (JSON): the text in force and the encoder's last status;
- `/map` (foxglove.SceneUpdate): the episode's route (from benchmark/episode, when a
  benchmark runner publishes one), the driven trajectory, the car and the NPC vehicles
  (sim/npc_poses);
- `/camera/rgb/image_raw`, `/perception/segmentation` (foxglove.RawImage, rgb8, in
  camera_optical; the segmentation coloured by class) and `/camera/camera_info`
  (foxglove.CameraCalibration, once a second): the graph's images, as often as the overlay;
- `/tf` (foxglove.FrameTransform): the graph's /tf (map -> odom -> base_link) and
  /tf_static (base_link -> camera_link -> camera_optical), the static ones sent again
  every second for clients that connect later.

The camera frames are sent at most `max_rate_hz`; a frame that cannot be read is
counted and logged, never fatal.
"""

from __future__ import annotations

import math
import time

import foxglove
import numpy as np
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformChannel,
    RawImageChannel,
    SceneUpdateChannel,
)
from foxglove.messages import CameraCalibration, CompressedImage, FrameTransform, Quaternion, RawImage, Timestamp, Vector3
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sdv_interfaces.msg import PolicyPrediction
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from sdv_base import safe_json
from sdv_base.node_main import ranged, run_node
from sdv_base.ros_graph import EVENTS, LATCHED, NEWEST_FRAME, RELIABLE, SEGMENTATION
from sdv_bench.viewer.scene import jpeg, overlay_frame, prediction_lines, scene_update
from sdv_control.policy.runtime.prediction_msg import prediction_dict
from sdv_perception.classes import colorize
from sdv_sim import ros_io

DEFAULT_PORT = 8765


class ViewerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("viewer", **kwargs)
        P = ParameterDescriptor
        self.declare_parameter("host", "127.0.0.1", P(description="address the WebSocket server listens on"))
        self.declare_parameter("port", DEFAULT_PORT, ranged("WebSocket port (0 = any free one; see the log)", 0, 65535))
        self.declare_parameter("max_rate_hz", 10.0, ranged("camera frames sent per second at most", 0.01, 1000.0))
        self.declare_parameter("jpeg_quality", 80, ranged("JPEG quality of /camera/overlay", 1, 100))
        self.declare_parameter("scale", 3, ranged("the camera frame is enlarged this many times", 1, 6))
        rate, quality, scale = (self.get_parameter(n).value for n in ("max_rate_hz", "jpeg_quality", "scale"))
        if not (isinstance(rate, (int, float)) and rate > 0):
            raise ValueError(f"max_rate_hz must be positive, got {rate!r}")
        if not (isinstance(quality, int) and 1 <= quality <= 100):
            raise ValueError(f"jpeg_quality must be 1-100, got {quality!r}")
        if not (isinstance(scale, int) and 1 <= scale <= 6):
            raise ValueError(f"scale must be 1-6, got {scale!r}")
        self.period, self.quality, self.scale = 1.0 / rate, quality, scale
        host = str(self.get_parameter("host").value)
        if host not in ("127.0.0.1", "localhost", "::1"):
            # not silently: the server has no authentication and takes any Origin
            self.get_logger().warning(
                f"host:={host}: the viewer's WebSocket server listens beyond this machine, without "
                "authentication; anyone who reaches the port sees the camera and the graph"
            )
        self.fox = foxglove.Context()
        self.server = foxglove.start_server(
            name="sdv", host=self.get_parameter("host").value, port=self.get_parameter("port").value, context=self.fox
        )
        self.ch_image = CompressedImageChannel("/camera/overlay", context=self.fox)
        self.ch_pred = foxglove.Channel("/policy/prediction", context=self.fox)
        self.ch_ins = foxglove.Channel("/instruction", context=self.fox)
        self.ch_map = SceneUpdateChannel("/map", context=self.fox)
        self.ch_tf = FrameTransformChannel("/tf", context=self.fox)
        # the graph's own images, in camera_optical, for the 3D and image panels
        self.ch_rgb = RawImageChannel("/camera/rgb/image_raw", context=self.fox)
        self.ch_seg = RawImageChannel("/perception/segmentation", context=self.fox)
        self.ch_info = CameraCalibrationChannel("/camera/camera_info", context=self.fox)
        self.create_subscription(Image, "camera/rgb/image_raw", self._on_image, NEWEST_FRAME)
        self.create_subscription(Image, "perception/segmentation", self._on_seg, SEGMENTATION)
        self.create_subscription(PolicyPrediction, "policy/prediction", self._on_pred, RELIABLE)
        self.create_subscription(String, "instruction/text", self._on_text, LATCHED)
        self.create_subscription(String, "instruction/status", self._on_status, RELIABLE)
        self.create_subscription(Odometry, "vehicle/odometry", self._on_odom, RELIABLE)
        self.create_subscription(TFMessage, "/tf", self._on_tf, EVENTS)
        self.create_subscription(PoseArray, "sim/npc_poses", self._on_npcs, RELIABLE)
        self.create_subscription(CameraInfo, "camera/camera_info", self._on_info, NEWEST_FRAME)
        self.npcs: list[tuple[float, float, float, float]] = []
        self._last_info = 0.0
        self.create_subscription(TFMessage, "/tf_static", lambda m: self._on_tf(m, static=True), LATCHED)
        self.static_tf: dict[str, FrameTransform] = {}
        self.create_subscription(String, "benchmark/episode", self._on_episode, LATCHED)
        self.instruction, self.status, self.pred = "", {}, {}
        self.segs: dict[int, np.ndarray] = {}
        self.route: np.ndarray | None = None
        self.trajectory: list[tuple[float, float]] = []
        self.car: tuple[float, float, float] | None = None
        self.counts = {"frames_sent": 0, "bad_frames": 0}
        self._last_sent = self._last_map = self._last_seg_sent = 0.0
        self.get_logger().info(f"viewer: Foxglove WebSocket server on ws://{self.get_parameter('host').value}:{self.server.port}")

    # --- inputs ----------------------------------------------------------------------------
    def _on_seg(self, msg: Image) -> None:
        try:
            seg = self.segs[ros_io.stamp_ns(msg.header.stamp)] = ros_io.image_array(msg)
        except ValueError as exc:
            self._bad(f"segmentation: {exc}")
            return
        now = time.monotonic()
        if now - self._last_seg_sent >= self.period:  # its own rate: it comes after its camera frame
            self._last_seg_sent = now
            self._raw(self.ch_seg, msg.header.stamp, colorize(seg))
        while len(self.segs) > 10:
            self.segs.pop(next(iter(self.segs)))

    def _on_pred(self, msg: PolicyPrediction) -> None:
        # JSON has no NaN or infinity: a value that is not finite is sent as null
        self.pred = {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in prediction_dict(msg).items()}
        self.ch_pred.log(self.pred)

    def _on_text(self, msg: String) -> None:
        self.instruction = msg.data
        self.ch_ins.log({"text": self.instruction, "status": self.status})

    def _on_status(self, msg: String) -> None:
        try:
            self.status = safe_json.loads(msg.data)
        except ValueError:
            return
        self.ch_ins.log({"text": self.instruction, "status": self.status})

    def _on_episode(self, msg: String) -> None:
        from sdv_bench.benchmark_node import route_of

        try:
            self.route = np.asarray(route_of(safe_json.loads(msg.data))[1].waypoints)
        except (ValueError, KeyError, TypeError, IndexError, AttributeError) as exc:
            self.get_logger().warning(f"episode definition without a usable route: {exc}")
            return
        self.trajectory = []

    def _on_odom(self, msg: Odometry) -> None:
        x, y, yaw, _ = ros_io.odometry_pose(msg)
        self.car = (x, y, yaw)
        if not self.trajectory or np.hypot(x - self.trajectory[-1][0], y - self.trajectory[-1][1]) > 0.5:
            self.trajectory = (self.trajectory + [(x, y)])[-5000:]
        now = time.monotonic()
        if now - self._last_map > 1.0:
            self._last_map = now
            self.ch_map.log(scene_update(self.route, self.trajectory, self.car, self.npcs))
            # the static transforms again: a client that connected after /tf_static came
            # (ROS latches it; a Foxglove channel does not) still places the camera
            for t in self.static_tf.values():
                self.ch_tf.log(t)

    def _on_npcs(self, msg: PoseArray) -> None:
        self.npcs = ros_io.parse_npc_poses(msg)

    def _on_info(self, msg: CameraInfo) -> None:
        now = time.monotonic()
        if now - self._last_info < 1.0:  # it does not change within an episode
            return
        self._last_info = now
        self.ch_info.log(
            CameraCalibration(
                timestamp=Timestamp(msg.header.stamp.sec, msg.header.stamp.nanosec),
                frame_id=msg.header.frame_id or ros_io.CAMERA_FRAME,
                width=msg.width,
                height=msg.height,
                distortion_model=msg.distortion_model or "plumb_bob",
                D=[float(v) for v in msg.d],
                K=[float(v) for v in msg.k],
                R=[float(v) for v in msg.r],
                P=[float(v) for v in msg.p],
            )
        )

    def _raw(self, channel: RawImageChannel, stamp, img: np.ndarray) -> None:
        img = np.ascontiguousarray(img)
        channel.log(
            RawImage(
                timestamp=Timestamp(stamp.sec, stamp.nanosec),
                frame_id=ros_io.CAMERA_FRAME,
                width=int(img.shape[1]),
                height=int(img.shape[0]),
                encoding="rgb8",
                step=int(img.strides[0]),
                data=img.tobytes(),
            )
        )

    def _on_tf(self, msg: TFMessage, static: bool = False) -> None:
        """The graph's /tf and /tf_static, forwarded as Foxglove frame transforms."""
        for t in msg.transforms:
            tr, r = t.transform.translation, t.transform.rotation
            ft = FrameTransform(
                timestamp=Timestamp(t.header.stamp.sec, t.header.stamp.nanosec),
                parent_frame_id=t.header.frame_id,
                child_frame_id=t.child_frame_id,
                translation=Vector3(x=tr.x, y=tr.y, z=tr.z),
                rotation=Quaternion(x=r.x, y=r.y, z=r.z, w=r.w),
            )
            if static:
                self.static_tf[t.child_frame_id] = ft
            self.ch_tf.log(ft)

    def _on_image(self, msg: Image) -> None:
        now = time.monotonic()
        if now - self._last_sent < self.period:
            return
        try:
            rgb = ros_io.image_array(msg)
            if msg.encoding == "bgr8":
                rgb = rgb[:, :, ::-1]
            elif msg.encoding != "rgb8":
                raise ValueError(f"camera encoding {msg.encoding!r}, expected rgb8 or bgr8")
        except ValueError as exc:
            self._bad(f"camera: {exc}")
            return
        seg = self.segs.get(ros_io.stamp_ns(msg.header.stamp))
        self._raw(self.ch_rgb, msg.header.stamp, rgb)
        img = overlay_frame(rgb, seg, prediction_lines(self.instruction, self.status, self.pred), scale=self.scale)
        self.ch_image.log(
            CompressedImage(
                timestamp=Timestamp(msg.header.stamp.sec, msg.header.stamp.nanosec),
                frame_id=ros_io.CAMERA_FRAME,
                data=jpeg(img, self.quality),
                format="jpeg",
            )
        )
        self._last_sent = now
        self.counts["frames_sent"] += 1

    def _bad(self, why: str) -> None:
        self.counts["bad_frames"] += 1
        self.get_logger().warning(f"frame not shown: {why} ({self.counts['bad_frames']} so far)", throttle_duration_sec=5.0)

    def destroy_node(self) -> None:
        try:
            self.server.stop()
        finally:
            super().destroy_node()


def main(args=None) -> None:
    run_node(ViewerNode, "viewer", (ValueError, OSError, RuntimeError), args)


if __name__ == "__main__":
    main()
