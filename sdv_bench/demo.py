"""sdv-demo: the main job. One episode driven through the real node graph.

town_sim, expert, instruction_encoder and (when its checkpoint is shipped) segmenter run
as nodes in one process (composition, as ros2/demos composed.py) in lockstep. The
instruction for the route is generated from what the driver's seat sees and sent on
instruction/text. The drive is recorded as pictures: the town map with the planned route
coloured by low-level command and the driven trajectory, and a montage of camera, depth,
ground-truth segmentation and the segmenter's prediction along the way. Until the
learned policy lands, the expert is the controller.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", default="dense")
    ap.add_argument("--town-seed", type=int, default=0)
    ap.add_argument("--episode-seed", type=int, default=3)
    ap.add_argument("--weather", default="clear_noon")
    ap.add_argument("--npcs", type=int, default=8)
    ap.add_argument("--decisions", type=int, default=1, choices=(1, 2))
    ap.add_argument("--max-frames", type=int, default=1200)
    ap.add_argument("--out", default="out/demo")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "42")))
    a = ap.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    from sdv_control.episodes import sample_episode
    from sdv_sim.sim_env import EpisodeConfig
    from sdv_sim.town_generator import generate_town
    try:
        EpisodeConfig(a.family, a.town_seed, a.episode_seed, a.weather, a.npcs).validate()
        town = generate_town(a.family, a.town_seed)
        spec, route = sample_episode(town, a.episode_seed, n_decisions=a.decisions)
    except ValueError as exc:
        print(f"sdv-demo: {exc}", file=sys.stderr)
        return 2

    import cv2
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float32MultiArray, String

    from sdv_control.expert_node import ExpertNode
    from sdv_control.route_plot import plot_route
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_language.episode_instruction import instruct
    from sdv_language.generator import InstructionGenerator
    from sdv_perception.segmenter_node import DEFAULT_CHECKPOINT as SEG_CK, SegmenterNode
    from sdv_sim import ros_io
    from sdv_sim.sim_node import TownSimNode
    from sdv_sim.town_map import montage

    ctx = Context()
    rclpy.init(context=ctx, domain_id=a.domain_id)
    P = Parameter
    sim = TownSimNode(context=ctx, parameter_overrides=[
        P("town_family", value=a.family), P("town_seed", value=a.town_seed),
        P("episode_seed", value=a.episode_seed), P("weather", value=a.weather),
        P("npc_count", value=a.npcs), P("spawn_lane", value=spec.start.lane),
        P("spawn_s", value=float(spec.start.s)), P("max_frames", value=a.max_frames)])
    expert = ExpertNode(context=ctx, parameter_overrides=[
        P("destination_lane", value=spec.goal.lane), P("destination_s", value=float(spec.goal.s)),
        P("route_seed", value=a.episode_seed), P("route_lanes", value=list(spec.lanes)),
        P("use_sim_time", value=True)])
    encoder = InstructionEncoderNode(context=ctx)
    nodes = [sim, expert, encoder]
    segmenter = None
    if os.path.exists(SEG_CK):
        segmenter = SegmenterNode(context=ctx, parameter_overrides=[P("checkpoint", value=SEG_CK)])
        nodes.append(segmenter)
    viewer = Node("demo_viewer", context=ctx)
    nodes.append(viewer)
    latest: dict[str, dict[int, object]] = {"rgb": {}, "depth": {}, "sem": {}, "pred": {}}
    for key, topic, qos in (("rgb", "camera/rgb/image_raw", qos_profile_sensor_data),
                            ("depth", "camera/depth/image_raw", qos_profile_sensor_data),
                            ("sem", "camera/semantic/image_raw", qos_profile_sensor_data),
                            ("pred", "perception/segmentation", QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))):
        viewer.create_subscription(Image, topic, lambda m, k=key: latest[k].__setitem__(
            ros_io.stamp_ns(m.header.stamp), ros_io.image_array(m).copy()), qos)
    say = viewer.create_publisher(String, "instruction/text", QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    embeddings: list = []
    viewer.create_subscription(Float32MultiArray, "instruction/embedding", embeddings.append, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ex = SingleThreadedExecutor(context=ctx)
    for n in nodes:
        ex.add_node(n)
    # The instruction a person would give for this route, from what the driver's seat sees.
    import numpy as np
    ins = instruct(sim.env, route, spec, InstructionGenerator("train", 0), np.random.default_rng(a.episode_seed))
    say.publish(String(data=ins.text))
    print(f"instruction: {ins.text!r} ({ins.kind}; {', '.join(c.name for c in ins.commands)})")
    trajectory = []
    t0 = time.perf_counter()
    try:
        while not expert.done and sim.obs.frame < a.max_frames:
            ex.spin_once(timeout_sec=0.1)
            if not trajectory or trajectory[-1] != (sim.obs.x, sim.obs.y):
                trajectory.append((sim.obs.x, sim.obs.y))
            if expert.last_error:
                print(f"sdv-demo: expert could not plan: {expert.last_error}", file=sys.stderr)
                return 1
    except KeyboardInterrupt:
        pass
    wall = time.perf_counter() - t0
    obs = sim.obs
    os.makedirs(a.out, exist_ok=True)
    stamps = sorted(set(latest["rgb"]) & set(latest["depth"]) & set(latest["sem"]))
    if segmenter is not None and set(stamps) & set(latest["pred"]):
        stamps = sorted(set(stamps) & set(latest["pred"]))   # the segmenter drops frames it cannot keep up with
    pick = [stamps[int(i)] for i in
            __import__("numpy").linspace(0, len(stamps) - 1, min(6, len(stamps)))] if stamps else []
    if pick:
        img = montage([(latest["rgb"][s], latest["depth"][s], latest["sem"][s]) for s in pick])
        if segmenter is not None and all(s in latest["pred"] for s in pick):
            from sdv_perception.classes import colorize
            import cv2 as _cv
            h, w = latest["rgb"][pick[0]].shape[:2]
            preds = [_cv.resize(colorize(latest["pred"][s]), (w, h), interpolation=_cv.INTER_NEAREST) for s in pick]
            img = np.concatenate([img, np.concatenate(preds, 0)], axis=1)
        cv2.imwrite(os.path.join(a.out, "camera_montage.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    cmds = [c.name for c in spec.commands(route)]
    plot_route(town, expert.route or route, trajectory, os.path.join(a.out, "route_map.png"),
               title=f"{town.name} episode {a.episode_seed}: \"{ins.text}\""
                     f" ({'reached' if expert.done else 'not reached'})")
    summary = {"town": town.name, "episode_seed": a.episode_seed, "weather": a.weather,
               "instruction": ins.text, "instruction_embedding_received": bool(embeddings),
               "segmenter": segmenter is not None, "decisions": cmds, "skipped_junctions": spec.skipped, "reached": expert.done,
               "frames": obs.frame, "wall_s": round(wall, 2), "counters": vars(obs.counters)}
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(json.dumps(summary))
    print(f"pictures in {a.out}/ (route_map.png, camera_montage.png)")
    ex.shutdown()
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0 if expert.done else 1


if __name__ == "__main__":
    raise SystemExit(main())
