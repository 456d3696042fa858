"""sdv-replay: publish a recorded episode back onto its topics.

At the recorded rate (--rate 1, or any factor) or as fast as reliable subscribers
acknowledge (--fast). Compressed camera topics are published as recorded and, with
--decompress, also as sensor_msgs/Image on the original image_raw topics, so the
segmenter and the policy can run offline on recorded data. /clock follows the bag.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Any

from sdv_base.cli import HelpFormatter, one_line_errors


@one_line_errors("sdv-replay")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-replay", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("bag", help="an episode bag folder")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    ap.add_argument("--fast", action="store_true", help="no pacing; wait for reliable subscribers instead")
    ap.add_argument("--decompress", action="store_true", help="also publish raw images on camera/*/image_raw")
    ap.add_argument("--topics", nargs="*", help="only these (stored) topics")
    ap.add_argument("--reliable", action="store_true", help="publish sensor topics reliable (default best effort)")
    a = ap.parse_args(argv)
    bag = Path(a.bag)
    if not bag.is_dir():
        print(f"sdv-replay: {bag}: no such bag folder", file=sys.stderr)
        return 2
    from rosbags.highlevel import AnyReader

    from sdv_data.bag_io import BagIntegrityError, verify_bag

    try:
        # A damaged bag is refused whole rather than replayed in part.
        verify_bag(bag)
        reader = AnyReader([bag])
        reader.open()
    except BagIntegrityError as exc:
        print(f"sdv-replay: {bag}: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001
        print(f"sdv-replay: cannot open {bag}: {exc}", file=sys.stderr)
        return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock

    from sdv_base.ros_graph import EVENTS, LATCHED, SENSOR
    from sdv_data.bag_io import LATCHED_TOPICS, SENSOR_TOPICS, decompress_image, image_of, topic_of
    from sdv_sim import ros_io

    latched_names = {t.lstrip("/") for t in LATCHED_TOPICS}

    rclpy.init()
    node = rclpy.create_node("replay")
    reliable, latched = EVENTS, LATCHED
    pubs, raw_pubs = {}, {}
    sensor = reliable if (a.reliable or a.fast) else SENSOR
    from sensor_msgs.msg import Image

    for c in reader.connections:
        topic = topic_of(c)  # published relative to the node, as the live graph's nodes do
        # the recorded /clock is left out: the replay's own follows the bag (below), and a
        # second publisher would double it
        if topic == "clock" or (a.topics and topic not in {t.lstrip("/") for t in a.topics}):
            continue
        pkg, _, name = c.msgtype.split("/")
        cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
        # offered as the live publishers offer them (bag_io's table): the town, the instruction
        # and the static transforms latched, the cameras and the IMU / GNSS as sensor data
        qos = latched if topic in latched_names else (sensor if image_of(topic) or topic in SENSOR_TOPICS else reliable)
        pubs[c.topic] = node.create_publisher(cls, topic, qos)
        camera = image_of(topic)
        if a.decompress and camera is not None:
            raw_pubs[c.topic] = node.create_publisher(Image, f"camera/{camera}/image_raw", sensor)
    clock = node.create_publisher(Clock, "/clock", reliable)
    time.sleep(0.5)  # discovery
    t_first: int | None = None
    wall0 = 0.0
    n = 0
    try:
        for c, t, raw in reader.messages():
            if c.topic not in pubs:
                continue
            if t_first is None:
                t_first, wall0 = t, time.monotonic()
            if not a.fast:
                delay = (t - t_first) * 1e-9 / max(a.rate, 1e-6) - (time.monotonic() - wall0)
                if delay > 0:
                    time.sleep(delay)
            clock.publish(Clock(clock=ros_io.stamp_of(t * 1e-9)))
            pubs[c.topic].publish(bytes(raw))
            if c.topic in raw_pubs:
                msg: Any = reader.deserialize(raw, c.msgtype)
                img = decompress_image(msg)
                enc = "rgb8" if img.ndim == 3 else ("32FC1" if img.dtype.kind == "f" else "mono8")
                raw_pubs[c.topic].publish(
                    ros_io.image_msg(img.astype("float32") if enc == "32FC1" else img, enc, msg.header.stamp)
                )
            if a.fast:
                pubs[c.topic].wait_for_all_acked(Duration(seconds=2.0))
            n += 1
    except KeyboardInterrupt:
        pass
    finally:
        reader.close()
        print(f"replayed {n} messages from {bag}")
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
