"""sdv-segmenter-bench: segmenter latency and node throughput (a benchmark, not a test).

1. Inference latency per 200x88 frame on one core (torch.set_num_threads(1)).
2. The segmenter node (its own process, one thread) fed the camera frames of a recorded
   bag at a fixed offered rate: frames segmented per second, and frames dropped.
3. With `--resolution-check`: the same expert drives rendered twice, at 200x88 (what the
   model was trained on) and at 400x176 (town_sim's default camera) brought down to
   200x88 the way the node does it; both predictions are scored against the native
   200x88 labels of the same poses, next to how well the 400x176 render's own labels
   (every 2nd pixel) agree with them: what sampling alone changes.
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

from sdv_base.cli import HelpFormatter, one_line_errors


def latency(checkpoint: str, n: int = 200, inference: bool = True) -> dict:
    """Per-frame latency of the model as the node runs it (fused, channels-last) or as trained."""
    import torch

    from sdv_perception.checkpoint import load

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
    return {
        "ms_mean": round(float(np.mean(ts)), 2),
        "ms_p95": round(float(np.percentile(ts, 95)), 2),
        "params": sum(p.numel() for p in model.parameters()),
    }


def node_rate(checkpoint: str, bag: str, rate_hz: float, seconds: float) -> dict:
    import rclpy
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import Image

    from sdv_base.ros_graph import best_effort, reliable
    from sdv_data.bag_io import decompress_image, image_of
    from sdv_sim import ros_io

    frames = []
    with AnyReader([Path(bag)]) as r:
        conns = [c for c in r.connections if image_of(c.topic) == "rgb"]
        for c, _t, raw in r.messages(connections=conns):
            frames.append(decompress_image(r.deserialize(raw, c.msgtype)))
    dom = str(70 + os.getpid() % 20)
    env = dict(os.environ, ROS_DOMAIN_ID=dom, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    exe = os.path.join(os.path.dirname(sys.executable), "segmenter")
    proc = subprocess.Popen(
        [exe, "--ros-args", "-p", f"checkpoint:={checkpoint}", "-p", "threads:=1"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.environ["ROS_DOMAIN_ID"] = dom
    rclpy.init()
    node = rclpy.create_node("seg_bench")
    pub = node.create_publisher(Image, "camera/rgb/image_raw", best_effort(1))
    got = []
    node.create_subscription(Image, "perception/segmentation", lambda m: got.append(time.perf_counter()), reliable(50))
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
        return {
            "offered_hz": rate_hz,
            "sent": sent,
            "segmented": len(got),
            "segmented_per_s": round(len(done) / (end - t0), 1),
            "not_segmented": sent - len(got),
        }
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        proc.wait(timeout=10)


def resolution_check(
    checkpoint: str, town_seeds: tuple[int, ...] = (1100, 1101, 1102), episodes: int = 2, every: int = 5
) -> dict:
    import cv2
    import torch

    from sdv_control.drive import run_expert_episode
    from sdv_control.episodes import sample_episode
    from sdv_perception.checkpoint import load
    from sdv_perception.classes import CLASS_NAMES, NUM_CLASSES, merge
    from sdv_perception.metrics import confusion, iou
    from sdv_sim import CameraConfig, SimConfig, TownEnv, generate_town

    model, _ = load(checkpoint, inference=True)
    conf = {k: np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64) for k in ("native", "resized", "labels")}

    def seg(rgb: np.ndarray):
        with torch.inference_mode():
            return model(torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255).argmax(1)

    for town_seed in town_seeds:
        town = generate_town("dense", town_seed)
        for ep in range(episodes):
            spec, route = sample_episode(town, 7000 + ep)
            frames: dict[int, dict] = {}
            for mode, (w, h) in (("native", (200, 88)), ("big", (400, 176))):
                env = TownEnv(SimConfig(camera=CameraConfig(width=w, height=h)))
                count = [0]

                def on_frame(obs, _out, mode=mode, count=count, frames=frames):
                    count[0] += 1
                    if count[0] % every == 0:
                        frames.setdefault(count[0], {})[mode] = (obs.rgb.copy(), merge(obs.semantic))

                run_expert_episode(env, spec, route, npc_count=6, max_frames=300, on_frame=on_frame)
                env.close()
            for f in frames.values():
                if len(f) < 2:
                    continue
                gt = torch.from_numpy(f["native"][1].astype(np.int64))
                conf["native"] += confusion(seg(f["native"][0]), gt, NUM_CLASSES)
                small = cv2.resize(f["big"][0], (200, 88), interpolation=cv2.INTER_AREA)  # as the node resizes
                conf["resized"] += confusion(seg(small), gt, NUM_CLASSES)
                conf["labels"] += confusion(torch.from_numpy(f["big"][1][::2, ::2].astype(np.int64)), gt, NUM_CLASSES)
    out = {}
    for k, c in conf.items():
        ious = iou(c)
        out[k] = {
            "frames": int(c.sum() // (200 * 88)),
            "miou": round(float(np.nanmean(ious)), 3),
            "iou": dict(zip(CLASS_NAMES, np.round(ious, 3).tolist(), strict=False)),
        }
    return out


@one_line_errors("sdv-segmenter-bench")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-segmenter-bench", description=__doc__, formatter_class=HelpFormatter)
    from sdv_perception.segmenter_node import DEFAULT_CHECKPOINT

    ap.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="segmenter checkpoint (default: the shipped one)")
    ap.add_argument("--bag", default="bags/sample/dense-t0000-e500000", help="bag whose camera frames are replayed")
    ap.add_argument("--seconds", type=float, default=10.0, help="how long each measurement runs")
    ap.add_argument(
        "--resolution-check",
        action="store_true",
        help="also score 400x176 renders resized to 200x88 against native 200x88 labels",
    )
    a = ap.parse_args(argv)
    # found by fuzzing the CLIs: the default checkpoint pointed into sdv_bench/ (absent),
    # and a missing bag ended in a traceback
    for what, path in (("checkpoint", a.checkpoint), ("bag", a.bag)):
        if not os.path.exists(path):
            print(f"sdv-segmenter-bench: {what} {path} does not exist", file=sys.stderr)
            return 2
    if not a.seconds > 0:
        print("sdv-segmenter-bench: --seconds must be positive", file=sys.stderr)
        return 2
    from sdv_perception.checkpoint import CheckpointError

    try:
        res = {"latency_1_core": latency(a.checkpoint), "latency_1_core_unfused": latency(a.checkpoint, inference=False)}
    except CheckpointError as exc:
        print(f"sdv-segmenter-bench: {exc}", file=sys.stderr)
        return 2
    print(
        f"inference 200x88, one core, as the node runs it (BatchNorm folded, channels-last): {res['latency_1_core']}", flush=True
    )
    print(f"inference 200x88, one core, the model as trained: {res['latency_1_core_unfused']}", flush=True)
    for hz in (10.0, 30.0, 100.0):
        r = node_rate(a.checkpoint, a.bag, hz, a.seconds)
        res[f"node_{int(hz)}hz"] = r
        print(f"segmenter node, frames offered at {hz:.0f} Hz: {r}", flush=True)
    if a.resolution_check:
        res["resolution_check"] = r = resolution_check(a.checkpoint)
        names = {
            "native": "200x88 renders",
            "resized": "400x176 renders, area-resized",
            "labels": "400x176 labels, every 2nd pixel",
        }
        for k, v in r.items():
            print(
                f"{names[k]:38} {v['frames']} frames, mIoU {v['miou']:.3f}: "
                + " ".join(f"{n}={x:.3f}" for n, x in v["iou"].items()),
                flush=True,
            )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
