"""sdv-demo: the main job. One language-conditioned episode driven through the real
node graph by the learned policy on the shipped checkpoints: the memory policy (ModelV2
with an explicit progress state, `memory.pt`), which beat the Markovian ModelV2
(`policy.pt`, `--checkpoint` picks it) on every suite of the benchmark.

town_sim (at the policy's camera size), segmenter, instruction_encoder and policy run as
nodes in one process (composition, as ros2/demos composed.py) in lockstep, in a town of
the test split that no model was trained on. The instruction for the route is generated
from what the driver's seat sees and sent on instruction/text; the policy only ever sees
the camera, the segmentation, the speed and the instruction's embedding. Whether the car
got there is judged by a route monitor on the simulator's pose (the instructed route,
a wrong turn, a collision, no progress). `--agent expert` drives with the route-planner
expert instead. Pictures: the town map with the planned route coloured by low-level
command and the driven trajectory, and a montage of camera, depth, ground-truth
segmentation and the segmenter's prediction with the policy's predicted command, light
and speed limit written on the frames.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sdv_base.arguments import positive_int, ros_domain_id
from sdv_base.cli import HelpFormatter, one_line_errors


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sdv-demo", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument(
        "--agent",
        default="policy",
        choices=("policy", "expert"),
        help="who drives: the memory policy through the segmenter, or the route-planner expert",
    )
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="policy checkpoint (default: the shipped memory policy, memory.pt; policy.pt is ModelV2)",
    )
    ap.add_argument("--family", default="dense", help="town family")
    ap.add_argument("--town-seed", type=int, default=1100, help="default: a town of the test split (1100+)")
    ap.add_argument("--episode-seed", type=int, default=3, help="episode seed: spawn, NPCs, sensor noise")
    ap.add_argument("--weather", default="clear_noon", help="weather preset")
    ap.add_argument("--npcs", type=int, default=4, help="NPC vehicles")
    ap.add_argument("--decisions", type=int, default=1, choices=(1, 2), help="instructed junction decisions (1 or 2)")
    ap.add_argument("--max-frames", type=positive_int, default=1500, help="give up after this many 0.1 s frames")
    ap.add_argument("--out", default="out/demo", help="folder for route_map.png, camera_montage.png and summary.json")
    ap.add_argument(
        "--domain-id",
        type=ros_domain_id,
        default=int(os.environ.get("ROS_DOMAIN_ID", "42")),
        help="ROS domain of the demo's graph (default: $ROS_DOMAIN_ID, else 42)",
    )
    return ap


@dataclass
class _Episode:
    """What the demo drives: the town, the sampled route, the camera size the policy takes."""

    town: Any
    spec: Any
    route: Any
    checkpoint: str
    policy_agent: str | None
    width: int = 200
    height: int = 88


def _episode(a: argparse.Namespace) -> _Episode:
    """The episode the arguments name; a bad town, weather or checkpoint raises ValueError
    or PolicyCheckpointError (one line)."""
    from sdv_control.episodes import sample_episode
    from sdv_control.policy.network.checkpoint import read, shipped_checkpoint
    from sdv_sim.sim_env import EpisodeConfig
    from sdv_sim.town_generator import generate_town

    checkpoint = a.checkpoint or shipped_checkpoint("memory")
    EpisodeConfig(a.family, a.town_seed, a.episode_seed, a.weather, a.npcs).validate()
    town = generate_town(a.family, a.town_seed)
    spec, route = sample_episode(town, a.episode_seed, n_decisions=a.decisions)
    ep = _Episode(town, spec, route, checkpoint, None)
    if a.agent == "policy":
        from sdv_control.policy.network.model import AGENT_OF

        cfg = read(checkpoint)["config"]
        ep.width, ep.height = int(cfg["width"]), int(cfg["height"])
        ep.policy_agent = AGENT_OF.get(cfg.get("conditioning", "language"), "modelv2")
    return ep


def _nodes(a: argparse.Namespace, ep: _Episode, ctx: Any) -> tuple[Any, Any, Any, Any]:
    """town_sim at the policy's camera size on the episode's start, the encoder, the
    segmenter and the agent (the policy node, or the expert on the episode's route)."""
    from rclpy.parameter import Parameter as P

    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode

    spec = ep.spec
    sim = TownSimNode(
        context=ctx,
        parameter_overrides=[
            P("town_family", value=a.family),
            P("town_seed", value=a.town_seed),
            P("episode_seed", value=a.episode_seed),
            P("weather", value=a.weather),
            P("npc_count", value=a.npcs),
            P("spawn_lane", value=spec.start.lane),
            P("spawn_s", value=float(spec.start.s)),
            P("max_frames", value=a.max_frames),
            P("camera_width", value=ep.width),
            P("camera_height", value=ep.height),
        ],
    )
    encoder = InstructionEncoderNode(context=ctx)
    segmenter = SegmenterNode(
        context=ctx, parameter_overrides=[P("input_width", value=ep.width), P("input_height", value=ep.height)]
    )
    agent: Any
    if a.agent == "policy":
        from sdv_control.policy.runtime.policy_node import PolicyNode

        agent = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=ep.checkpoint)])
    else:
        from sdv_control.expert_node import ExpertNode

        agent = ExpertNode(
            context=ctx,
            parameter_overrides=[
                P("destination_lane", value=spec.goal.lane),
                P("destination_s", value=float(spec.goal.s)),
                P("route_seed", value=a.episode_seed),
                P("route_lanes", value=list(spec.lanes)),
                P("use_sim_time", value=True),
            ],
        )
    return sim, encoder, segmenter, agent


class _Watcher:
    """The demo's own node: the frames for the montage (by stamp), what the operator was
    told, the policy's predictions in words, and whether the embedding came; it says the
    instruction on instruction/text."""

    def __init__(self, ctx: Any):
        from rclpy.node import Node
        from sdv_interfaces.msg import InstructionEmbedding, PolicyPrediction
        from sensor_msgs.msg import Image
        from std_msgs.msg import String

        from sdv_base.ros_graph import INSTRUCTION, LATCHED, RELIABLE, SEGMENTATION, SENSOR

        self.node = Node("demo_viewer", context=ctx)
        self.latest: dict[str, dict[int, Any]] = {"rgb": {}, "depth": {}, "sem": {}, "pred": {}, "policy": {}}
        for key, topic, qos in (
            ("rgb", "camera/rgb/image_raw", SENSOR),
            ("depth", "camera/depth/image_raw", SENSOR),
            ("sem", "camera/semantic/image_raw", SENSOR),
            ("pred", "perception/segmentation", SEGMENTATION),
        ):
            self.node.create_subscription(Image, topic, self._keep(key), qos)
        self.told: list[dict] = []  # what the operator was told: the encoder's answers, the policy's notices
        self.node.create_subscription(String, "instruction/status", self._on_status, RELIABLE)
        self.node.create_subscription(PolicyPrediction, "policy/prediction", self._on_prediction, RELIABLE)
        self.say = self.node.create_publisher(String, "instruction/text", INSTRUCTION)
        self.embeddings: list = []
        self.node.create_subscription(InstructionEmbedding, "instruction/embedding", self.embeddings.append, LATCHED)

    def _keep(self, key: str) -> Callable[[Any], None]:
        from sdv_sim import ros_io

        return lambda m: self.latest[key].__setitem__(ros_io.stamp_ns(m.header.stamp), ros_io.image_array(m).copy())

    def _on_status(self, m: Any) -> None:
        try:
            self.told.append(json.loads(m.data))
        except ValueError:
            pass

    def _on_prediction(self, m: Any) -> None:
        from sdv_sim import ros_io

        self.latest["policy"][ros_io.stamp_ns(m.header.stamp)] = (
            f"{m.command} | light {m.light_state if m.light_present > 0.5 else '-'}"
            f" | limit {m.limit_kmh if m.limit_present > 0.5 else '-'} | v {m.speed:.1f}"
        )


def _drive(a: argparse.Namespace, graph: Any, sim: Any, agent: Any, monitor: Any) -> tuple[tuple[str, dict], list, bool]:
    """Spin the lockstep graph until the route monitor ends the episode (or a collision,
    or --max-frames): (the ending, the trajectory, whether the expert could not plan)."""
    from sdv_bench.closed_loop import waiting_reason

    trajectory = []
    end = None
    t_start = sim.obs.time
    last_frame = -1
    try:
        while sim.obs.frame < a.max_frames:
            graph.executor.spin_once(timeout_sec=0.1)
            obs = sim.obs
            if obs.frame == last_frame:
                continue
            last_frame = obs.frame
            trajectory.append((obs.x, obs.y))
            hit = [e for e in obs.events if e.kind == "collision"]
            if hit:
                end = ("collision", {"with": hit[0].detail, "frame": obs.frame})
                break
            r = monitor.update(obs.x, obs.y, obs.time - t_start, waiting_reason(obs))
            if r is not None:
                end = (r.reason, r.detail)
                break
            if a.agent == "expert" and agent.last_error:
                print(f"sdv-demo: expert could not plan: {agent.last_error}", file=sys.stderr)
                return ("no_plan", {}), trajectory, True
    except KeyboardInterrupt:
        pass
    return end or ("timeout", {"max_frames": a.max_frames}), trajectory, False


def _write_montage(latest: dict, agent_kind: str, path: str) -> None:
    """Six frames across the drive: camera | depth | ground truth | the segmenter's
    prediction, the policy's prediction written on each row."""
    import cv2
    import numpy as np

    from sdv_perception.classes import colorize
    from sdv_sim.town_map import montage

    stamps = sorted(set(latest["rgb"]) & set(latest["depth"]) & set(latest["sem"]) & set(latest["pred"]))
    pick = [stamps[int(i)] for i in np.linspace(0, len(stamps) - 1, min(6, len(stamps)))] if stamps else []
    if not pick:
        return
    img = montage([(latest["rgb"][s], latest["depth"][s], latest["sem"][s]) for s in pick])
    h, w = latest["rgb"][pick[0]].shape[:2]
    preds = [cv2.resize(colorize(latest["pred"][s]), (w, h), interpolation=cv2.INTER_NEAREST) for s in pick]
    img = np.concatenate([img, np.concatenate(preds, 0)], axis=1)
    img = cv2.resize(img, (img.shape[1] * 2, img.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
    for row, s in enumerate(pick):
        text = latest["policy"].get(s, "expert" if agent_kind == "expert" else "")
        cv2.putText(img, text, (6, row * 2 * h + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 2)
    cv2.imwrite(path, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


@one_line_errors("sdv-demo")
def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from sdv_control.policy.network.checkpoint import PolicyCheckpointError

    try:
        ep = _episode(a)
    except (ValueError, PolicyCheckpointError) as exc:
        print(f"sdv-demo: {exc}", file=sys.stderr)
        return 2

    import numpy as np
    from std_msgs.msg import String

    from sdv_base.ros_graph import ComposedGraph
    from sdv_bench.scoring.route_monitor import RouteMonitor
    from sdv_control.episode_instruction import instruct
    from sdv_control.route_plot import plot_route
    from sdv_language.generator import InstructionGenerator

    graph = ComposedGraph(a.domain_id)
    sim, encoder, segmenter, agent = _nodes(a, ep, graph.context)
    watcher = _Watcher(graph.context)
    for n in (sim, encoder, segmenter, agent, watcher.node):
        graph.add(n)
    # The instruction a person would give for this route, from what the driver's seat sees.
    ins = instruct(sim.env, ep.route, ep.spec, InstructionGenerator("train", 0), np.random.default_rng(a.episode_seed))
    watcher.say.publish(String(data=ins.text))
    print(f"instruction: {ins.text!r} ({ins.kind}; {', '.join(c.name for c in ins.commands)}); agent {a.agent}")
    monitor = RouteMonitor(ep.route)
    t0 = time.perf_counter()
    end, trajectory, no_plan = _drive(a, graph, sim, agent, monitor)
    if no_plan:
        return 1
    reached = end[0] == "success"
    wall = time.perf_counter() - t0
    obs = sim.obs
    os.makedirs(a.out, exist_ok=True)
    _write_montage(watcher.latest, a.agent, os.path.join(a.out, "camera_montage.png"))
    plot_route(
        ep.town,
        ep.route,
        trajectory,
        os.path.join(a.out, "route_map.png"),
        title=f'{ep.town.name} episode {a.episode_seed} ({a.agent}): "{ins.text}" -> {end[0]}',
    )
    policy = a.agent == "policy"
    summary = {
        "agent": a.agent,
        "policy_agent": ep.policy_agent,
        "checkpoint": ep.checkpoint if policy else None,
        "decision": agent.get_parameter("decision").value if policy else None,
        "rules": list(getattr(agent.runner, "rules", {})) if policy else None,  # the rules it ran
        "told": watcher.told,
        "town": ep.town.name,
        "episode_seed": a.episode_seed,
        "weather": a.weather,
        "npcs": a.npcs,
        "instruction": ins.text,
        "instruction_kind": ins.kind,
        "instruction_embedding_received": bool(watcher.embeddings),
        "decisions": [c.name for c in ep.spec.commands(ep.route)],
        "skipped_junctions": ep.spec.skipped,
        "end": end[0],
        "end_detail": end[1],
        "reached": reached,
        "route_completion": round(monitor.completion, 3),
        "frames": obs.frame,
        "wall_s": round(wall, 2),
        "counters": vars(obs.counters),
    }
    if policy:
        summary["policy_counts"] = dict(agent.counts)
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(json.dumps(summary))
    print(f"pictures in {a.out}/ (route_map.png, camera_montage.png)")
    graph.close()
    return 0 if reached else 1


if __name__ == "__main__":
    raise SystemExit(main())
