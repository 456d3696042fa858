"""Node `recorder`: writes the live topics of an episode into one ROS 2 bag.

Subscriptions are raw: messages are written as the bytes that arrived (camera images
are re-encoded losslessly as CompressedImage, see bag_io). The log time of a message
with a header is its header stamp, i.e. the frame's sim time; others get the node's
(sim) clock. Services: ~/start (opens a bag named by the `bag_name` parameter),
~/finish (adds the `metadata` JSON parameter, then renames the bag into place),
~/abort (discards the bag). Messages outside an episode are dropped.
"""

from __future__ import annotations

import importlib
import json

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_srvs.srv import Trigger

from sdv_base.node_main import check_choices, choice, run_node
from sdv_base.ros_graph import EVENTS, INSTRUCTION, SENSOR
from sdv_data.bag_io import LATCHED_TOPICS, RECORDED_TOPICS, SENSOR_TOPICS, EpisodeBagWriter


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        P = ParameterDescriptor
        self.declare_parameter("output_dir", "bags", P(description="folder that receives one bag per episode"))
        self.declare_parameter("topics", list(RECORDED_TOPICS), P(description="topics to record (read at start)", read_only=True))
        self.declare_parameter("storage", "mcap", choice("bag storage: mcap opens in Foxglove", ("mcap", "sqlite3")))
        self.declare_parameter("compress_images", True, P(description="store camera images as lossless PNG CompressedImage"))
        self.declare_parameter(
            "sensor_qos",
            "sensor_data",
            choice("QoS for camera/imu/gnss (match town_sim); read at start", ("sensor_data", "reliable"), read_only=True),
        )
        self.declare_parameter("bag_name", "episode", P(description="name of the bag ~/start opens"))
        self.declare_parameter("metadata", "{}", P(description="episode metadata (JSON) that ~/finish stores"))
        check_choices(self, {"storage": ("mcap", "sqlite3"), "sensor_qos": ("sensor_data", "reliable")})
        self.bag: EpisodeBagWriter | None = None
        self.errors = 0
        reliable = EVENTS
        sensor = SENSOR if self.get_parameter("sensor_qos").value != "reliable" else reliable
        for topic in self.get_parameter("topics").value:
            if topic not in RECORDED_TOPICS:
                raise ValueError(f"cannot record {topic!r}; recordable topics: {', '.join(RECORDED_TOPICS)}")
            pkg, _, name = RECORDED_TOPICS[topic].split("/")
            msg_cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
            if topic in LATCHED_TOPICS:
                qos = INSTRUCTION
            else:
                qos = sensor if topic in SENSOR_TOPICS else reliable
            self.create_subscription(msg_cls, topic, lambda raw, t=topic: self._on_message(t, raw), qos, raw=True)
        self.create_service(Trigger, "~/start", self._srv_start)
        self.create_service(Trigger, "~/finish", self._srv_finish)
        self.create_service(Trigger, "~/abort", self._srv_abort)

    # --- episode control (also called directly by the in-process collector) ---------------
    def start(self, name: str) -> None:
        if self.bag is not None:
            self.bag.abort()
        g = self.get_parameter
        self.bag = EpisodeBagWriter(
            g("output_dir").value,
            name,
            g("storage").value,
            g("compress_images").value,
            sensor_reliable=g("sensor_qos").value == "reliable",
        )

    def finish(self, metadata: dict):
        if self.bag is None:
            raise RuntimeError("no episode is being recorded")
        bag, self.bag = self.bag, None
        metadata = dict(metadata, message_counts=bag.counts, bytes=bag.bytes)
        return bag.finish(metadata)

    def abort(self) -> None:
        if self.bag is not None:
            self.bag.abort()
        self.bag = None

    def _on_message(self, topic: str, raw: bytes) -> None:
        if self.bag is None:
            return
        try:
            t = None if topic not in LATCHED_TOPICS else self.get_clock().now().nanoseconds
            self.bag.write(topic, raw, t)
        except OSError as exc:
            self.errors += 1
            self.get_logger().error(f"writing {topic} failed ({exc}); aborting this episode's bag")
            self.abort()
        except Exception as exc:  # noqa: BLE001 - one bad message must not stop the recording
            self.errors += 1
            self.get_logger().warning(f"dropped a {topic} message: {exc}", throttle_duration_sec=2.0)

    # --- services -------------------------------------------------------------------------
    def _srv_start(self, req, res):
        try:
            self.start(self.get_parameter("bag_name").value)
            res.success, res.message = True, f"recording {self.bag.partial}"
        except (OSError, ValueError) as exc:
            res.success, res.message = False, str(exc)
        return res

    def _srv_finish(self, req, res):
        try:
            path = self.finish(json.loads(self.get_parameter("metadata").value))
            res.success, res.message = True, f"wrote {path}"
        except (RuntimeError, OSError, ValueError) as exc:
            res.success, res.message = False, str(exc)
        return res

    def _srv_abort(self, req, res):
        self.abort()
        res.success, res.message = True, "discarded"
        return res

    def destroy_node(self) -> None:
        self.abort()
        super().destroy_node()


def main(args=None) -> None:
    run_node(RecorderNode, "recorder", (ValueError,), args)


if __name__ == "__main__":
    main()
