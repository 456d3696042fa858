"""Node `segmenter`: camera image in, class-id image out, stamped like its input.

The subscription keeps only the newest image (depth 1): when inference falls behind,
older frames are overwritten rather than queued, and the node counts the frames it
never saw (gaps in the input stamps) and says so. Images of another size are resized
to the model's input size (logged once); encodings other than rgb8 / bgr8 are rejected
with a log line; nothing crashes the node.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import Image

from sdv_base.node_main import ranged, run_node
from sdv_base.ros_graph import EPISODE_CLOCK_GAP_S, NEWEST_FRAME, SEGMENTATION
from sdv_sim import ros_io

from .checkpoint import CheckpointError, load
from .classes import colorize

DEFAULT_CHECKPOINT = __file__.rsplit("/", 1)[0] + "/checkpoints/segmenter.pt"


class SegmenterNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("segmenter", **kwargs)
        P = ParameterDescriptor
        self.declare_parameter(
            "checkpoint", DEFAULT_CHECKPOINT, P(description="segmenter checkpoint (.pt); read at start", read_only=True)
        )
        self.declare_parameter("input_width", 200, ranged("model input width; other sizes are resized", 16, 4096))
        self.declare_parameter("input_height", 88, ranged("model input height", 16, 4096))
        self.declare_parameter("publish_color", False, P(description="also publish a colour overlay for viewing"))
        self.declare_parameter(
            "frame_period_s", 0.1, ranged("expected spacing of input stamps (for drop counting), s", 0.001, 3600.0)
        )
        self.declare_parameter("threads", 1, ranged("torch threads for inference; read at start", 1, 64, read_only=True))
        self._check(self.get_parameter("threads").value, self.get_parameter("frame_period_s").value)
        self.add_on_set_parameters_callback(self._on_set)
        torch.set_num_threads(self.get_parameter("threads").value)
        self.model, _ = load(self.get_parameter("checkpoint").value, inference=True)
        qos, out_qos = NEWEST_FRAME, SEGMENTATION
        self.pub = self.create_publisher(Image, "perception/segmentation", out_qos)
        self.pub_color = self.create_publisher(Image, "perception/segmentation_color", out_qos)
        self.create_subscription(Image, "camera/rgb/image_raw", self._on_image, qos)
        self.processed = self.dropped = self.rejected = 0
        self._last_stamp: int | None = None
        self._warned_size = False

    @staticmethod
    def _check(threads: int, period: float) -> None:
        if not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        if not isinstance(period, (int, float)) or not period > 0:
            raise ValueError(f"frame_period_s must be a positive number, got {period!r}")

    def _on_set(self, params: list) -> Any:
        from rcl_interfaces.msg import SetParametersResult

        values = {p.name: p.value for p in params}
        try:
            self._check(
                values.get("threads", self.get_parameter("threads").value),
                values.get("frame_period_s", self.get_parameter("frame_period_s").value),
            )
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_image(self, msg: Image) -> None:
        try:
            img = ros_io.image_array(msg)
        except ValueError as exc:
            self.rejected += 1
            self.get_logger().warning(f"image rejected: {exc}", throttle_duration_sec=5.0)
            return
        if msg.encoding == "bgr8":
            img = img[:, :, ::-1]
        elif msg.encoding != "rgb8":
            self.rejected += 1
            self.get_logger().warning(
                f"image rejected: encoding {msg.encoding!r}, expected rgb8 or bgr8", throttle_duration_sec=5.0
            )
            return
        stamp = ros_io.stamp_ns(msg.header.stamp)
        if self._last_stamp is not None:
            period = self.get_parameter("frame_period_s").value
            gap = round((stamp - self._last_stamp) / (period * 1e9)) - 1
            # A leap of EPISODE_CLOCK_GAP_S or more is a new episode (town_sim's clock leaps
            # ahead at a reset), not frames lost: counting it made every benchmark look lossy.
            if 0 < gap and (gap + 1) * period < EPISODE_CLOCK_GAP_S - 1e-6:
                self.dropped += gap
                self.get_logger().warning(f"fell behind: {self.dropped} frames dropped so far", throttle_duration_sec=5.0)
        self._last_stamp = stamp
        w, h = self.get_parameter("input_width").value, self.get_parameter("input_height").value
        if img.shape[:2] != (h, w):
            if not self._warned_size:
                self.get_logger().warning(f"resizing {img.shape[1]}x{img.shape[0]} images to {w}x{h}")
                self._warned_size = True
            img = cv2.resize(np.ascontiguousarray(img), (w, h), interpolation=cv2.INTER_AREA)
        with torch.inference_mode():
            # HWC memory seen as NCHW is already channels-last, the layout the fused model runs fastest in.
            x = torch.from_numpy(np.array(img)).permute(2, 0, 1)[None].float() / 255.0
            ids = self.model(x).argmax(1)[0].numpy().astype(np.uint8)
        self.pub.publish(ros_io.image_msg(ids, "mono8", msg.header.stamp))
        if self.get_parameter("publish_color").value:
            over = (0.5 * img + 0.5 * colorize(ids)).astype(np.uint8)
            self.pub_color.publish(ros_io.image_msg(over, "rgb8", msg.header.stamp))
        self.processed += 1


def main(args: list[str] | None = None) -> None:
    run_node(SegmenterNode, "segmenter", (CheckpointError,), args)


if __name__ == "__main__":
    main()
