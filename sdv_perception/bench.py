"""sdv-segmenter-bench: segmenter latency and node throughput (a benchmark, not a test).

1. Inference latency per 200x88 frame on one core (torch.set_num_threads(1)).
2. The segmenter node (its own process, one thread) fed the camera frames of a recorded
   bag at a fixed offered rate: frames segmented per second, and frames dropped.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def latency(checkpoint: str, n: int = 200, inference: bool = True) -> dict:
    """Per-frame latency of the model as the node runs it (fused, channels-last) or as trained."""
    import torch

    from .checkpoint import load
    torch.set_num_threads(1)
    model, _ = load(checkpoint, inference=inference)
    # An image decoded HWC and permuted, exactly like the node's input.
    x = torch.rand(88, 200, 3).permute(2, 0, 1)[None]
    ts = []
    with torch.inference_mode():
        for k in range(n + 10):
            t0 = time.perf_counter()
            model(x).argmax(1)
            if k >= 10:
                ts.append((time.perf_counter() - t0) * 1e3)
    return {"ms_mean": round(float(np.mean(ts)), 2), "ms_p95": round(float(np.percentile(ts, 95)), 2),
            "params": sum(p.numel() for p in model.parameters())}


def node_rate(checkpoint: str, bag: str, rate_hz: float, seconds: float) -> dict:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import Image

    from sdv_bench.bag_io import decompress_image
    from sdv_sim import ros_io
    frames = []
    with AnyReader([Path(bag)]) as r:
        conns = [c for c in r.connections if c.topic == "camera/rgb/compressed"]
        for c, t, raw in r.messages(connections=conns):
            frames.append(decompress_image(r.deserialize(raw, c.msgtype)))
    dom = str(70 + os.getpid() % 20)
    env = dict(os.environ, ROS_DOMAIN_ID=dom, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    exe = os.path.join(os.path.dirname(sys.executable), "segmenter")
    proc = subprocess.Popen([exe, "--ros-args", "-p", f"checkpoint:={checkpoint}", "-p", "threads:=1"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.environ["ROS_DOMAIN_ID"] = dom
    rclpy.init()
    node = rclpy.create_node("seg_bench")
    pub = node.create_publisher(Image, "camera/rgb/image_raw", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    got = []
    node.create_subscription(Image, "perception/segmentation", lambda m: got.append(time.perf_counter()),
                             QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    try:
        t_end = time.monotonic() + 30
        while node.count_publishers("perception/segmentation") == 0 and time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.1)
        time.sleep(1.0)
        sent, k = 0, 0
        t0 = time.perf_counter()
        nxt = t0
        while time.perf_counter() - t0 < seconds:
            now = time.perf_counter()
            if now >= nxt:
                pub.publish(ros_io.image_msg(frames[k % len(frames)], "rgb8", ros_io.stamp_of(0.1 * sent)))
                sent += 1
                k += 1
                nxt += 1.0 / rate_hz
            rclpy.spin_once(node, timeout_sec=max(0.0, min(0.002, nxt - time.perf_counter())))
        end = time.perf_counter()
        for _ in range(50):
            rclpy.spin_once(node, timeout_sec=0.01)
        done = [t for t in got if t <= end]
        return {"offered_hz": rate_hz, "sent": sent, "segmented": len(got),
                "segmented_per_s": round(len(done) / (end - t0), 1), "not_segmented": sent - len(got)}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        proc.wait(timeout=10)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-segmenter-bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    here = os.path.dirname(__file__)
    ap.add_argument("--checkpoint", default=os.path.join(here, "checkpoints", "segmenter.pt"))
    ap.add_argument("--bag", default="bags/sample/dense-t0000-e500000")
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args(argv)
    res = {"latency_1_core": latency(a.checkpoint),
           "latency_1_core_unfused": latency(a.checkpoint, inference=False)}
    print(f"inference 200x88, one core, as the node runs it (BatchNorm folded, channels-last): "
          f"{res['latency_1_core']}", flush=True)
    print(f"inference 200x88, one core, the model as trained: {res['latency_1_core_unfused']}", flush=True)
    for hz in (10.0, 30.0, 100.0):
        r = node_rate(a.checkpoint, a.bag, hz, a.seconds)
        res[f"node_{int(hz)}hz"] = r
        print(f"segmenter node, frames offered at {hz:.0f} Hz: {r}", flush=True)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
