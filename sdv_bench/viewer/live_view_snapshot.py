"""What a Foxglove client receives from the `viewer` node, drawn as one picture: the
Foxglove app cannot be installed here, so this connects to the viewer's WebSocket server
the way the app does (the `foxglove.sdk.v1` subprotocol), subscribes to every channel
while the real graph drives (town_sim, segmenter, instruction_encoder, the shipped memory
policy, viewer), and draws the last message of each: `/camera/overlay` (the JPEG as
sent), `/map` (the SceneUpdate decoded with its own protobuf schema: route, trajectory,
car, NPCs), `/camera/rgb/image_raw` and `/perception/segmentation` (RawImage), the frames
`/tf` linked (every FrameTransform received), `/policy/prediction` and `/instruction`
(their JSON).

    python -m sdv_bench.viewer.live_view_snapshot --out docs/live_view.png

Needs the `websockets` client of requirements-dev.txt (the viewer test's client).
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import os
import struct
import sys
import threading

import numpy as np

from sdv_base.cli import HelpFormatter, one_line_errors

CHANNELS = (
    "/camera/overlay",
    "/map",
    "/policy/prediction",
    "/instruction",
    "/camera/rgb/image_raw",
    "/perception/segmentation",
    "/tf",
)


@functools.lru_cache(maxsize=32)
def _decoder(schema_name: str, schema_b64: str):
    """A protobuf message class from the schema the server advertised (a FileDescriptorSet)."""
    import base64

    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def _receive(port: int, frames_wanted, stop: threading.Event) -> dict[str, tuple[dict, bytes]]:
    import websockets

    last: dict[str, tuple[dict, bytes]] = {}
    from websockets.typing import Subprotocol

    tree: dict[str, str] = {}

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None) as ws:
        chans: dict[str, dict] = {}
        while not set(CHANNELS) <= set(chans):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
            if msg["op"] == "advertise":
                chans.update({c["topic"]: c for c in msg["channels"]})
        by_sub = {k + 1: chans[t] for k, t in enumerate(CHANNELS)}
        await ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": c["id"]} for k, c in by_sub.items()]})
        )
        while not frames_wanted() and not stop.is_set():
            try:
                m = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            if isinstance(m, bytes) and m[0] == 1:  # message data: op, subscription id, log time, payload
                c = by_sub[struct.unpack("<I", m[1:5])[0]]
                last[c["topic"]] = (c, m[13:])
                if c["topic"] == "/tf":  # every transform: the tree, not only the last edge
                    edge = _decoder(c["schemaName"], c["schema"]).FromString(m[13:])
                    tree[edge.child_frame_id] = edge.parent_frame_id
    last["/tf tree"] = ({}, json.dumps(tree).encode())
    return last


def _raw_image(last: dict[str, tuple[dict, bytes]], topic: str) -> np.ndarray | None:
    if topic not in last:
        return None
    c, payload = last[topic]
    img = _decoder(c["schemaName"], c["schema"]).FromString(payload)
    return np.frombuffer(img.data, np.uint8).reshape(img.height, img.step)[:, : img.width * 3].reshape(img.height, img.width, 3)


def _draw(last: dict[str, tuple[dict, bytes]], path: str, title: str) -> None:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(15, 11.5))
    gs = fig.add_gridspec(3, 3, height_ratios=[1.15, 0.55, 1], width_ratios=[0.8, 0.8, 1])
    ax = fig.add_subplot(gs[0, 0:2])
    ax.axis("off")
    if "/camera/overlay" in last:
        c, payload = last["/camera/overlay"]
        img = _decoder(c["schemaName"], c["schema"]).FromString(payload)
        jpg = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
        if jpg is None:
            raise ValueError("/camera/overlay did not decode as a JPEG")
        ax.imshow(jpg[:, :, ::-1])
        ax.set_title(f"/camera/overlay ({c['schemaName']}, {img.format}, {jpg.shape[1]}x{jpg.shape[0]})", fontsize=9)
    ax = fig.add_subplot(gs[0, 2])
    if "/map" in last:
        c, payload = last["/map"]
        scene = _decoder(c["schemaName"], c["schema"]).FromString(payload)
        for e in scene.entities:
            for ln in e.lines:
                xy = np.array([(p.x, p.y) for p in ln.points])
                ax.plot(
                    xy[:, 0], xy[:, 1], color=(ln.color.r, ln.color.g, ln.color.b), lw=2.5 if e.id == "route" else 1.5, label=e.id
                )
            for cube in e.cubes:
                ax.plot(
                    cube.pose.position.x,
                    cube.pose.position.y,
                    "s",
                    color=(cube.color.r, cube.color.g, cube.color.b),
                    ms=9,
                    label=e.id,
                )
        ax.set_aspect("equal")
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles, strict=True))  # one legend entry per entity (the NPCs are many cubes)
        ax.legend(unique.values(), unique.keys(), fontsize=8, loc="best")
        ax.set_title(f"/map ({c['schemaName']}, frame map, m)", fontsize=9)
    for k, topic in enumerate(("/camera/rgb/image_raw", "/perception/segmentation")):
        ax = fig.add_subplot(gs[1, k])
        ax.axis("off")
        img = _raw_image(last, topic)
        if img is not None:
            ax.imshow(img)
            ax.set_title(f"{topic}\n(foxglove.RawImage rgb8, {img.shape[1]}x{img.shape[0]}, camera_optical)", fontsize=9)
    ax = fig.add_subplot(gs[1, 2])
    ax.axis("off")
    tree = json.loads(last.get("/tf tree", ({}, b"{}"))[1])
    ax.text(
        0.0,
        1.0,
        "\n".join(f"{parent} -> {child}" for child, parent in sorted(tree.items(), key=lambda kv: kv[1])),
        va="top",
        family="monospace",
        fontsize=8,
        transform=ax.transAxes,
    )
    ax.set_title("/tf (foxglove.FrameTransform): the frames linked", fontsize=9)
    for topic, cols in (("/policy/prediction", slice(0, 2)), ("/instruction", slice(2, 3))):
        ax = fig.add_subplot(gs[2, cols])
        ax.axis("off")
        if topic in last:
            c, payload = last[topic]
            text = json.dumps(json.loads(payload), indent=None if topic == "/instruction" else 0)
            if topic == "/policy/prediction":
                d = json.loads(payload)
                keys = [k for k in d if not k.startswith("p_light")]
                text = "\n".join(f"{k}: {d[k]}" for k in keys[:26])
            else:
                d = json.loads(payload)
                text = f"text: {d.get('text')}\nstatus:\n" + "\n".join(f"  {k}: {v}" for k, v in (d.get("status") or {}).items())
            ax.text(0.0, 1.0, text, va="top", family="monospace", fontsize=7.5, transform=ax.transAxes, wrap=True)
            ax.set_title(f"{topic} ({c['encoding']})", fontsize=9)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


@one_line_errors("sdv-live-view-snapshot")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--out", default="out/live_view.png")
    ap.add_argument("--frames", type=int, default=120, help="sim frames to drive before the picture")
    ap.add_argument("--town-seed", type=int, default=1100)
    ap.add_argument("--episode-seed", type=int, default=3)
    ap.add_argument("--domain", type=int, default=88)
    a = ap.parse_args(argv)
    try:
        import websockets  # noqa: F401
    except ImportError:
        print("sdv-live-view-snapshot: needs the websockets client (pip install -r requirements-dev.txt)", file=sys.stderr)
        return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION, LATCHED, ComposedGraph
    from sdv_bench.viewer.viewer_node import ViewerNode
    from sdv_control.episode_instruction import instruct
    from sdv_control.episodes import sample_episode
    from sdv_control.policy.network.checkpoint import shipped_checkpoint
    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_language.generator import InstructionGenerator
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode
    from sdv_sim.town_generator import generate_town

    town = generate_town("dense", a.town_seed)
    spec, route = sample_episode(town, a.episode_seed)
    graph = ComposedGraph(a.domain)
    ctx = graph.context
    sim = graph.add(
        TownSimNode(
            context=ctx,
            parameter_overrides=[
                P("town_family", value="dense"),
                P("town_seed", value=a.town_seed),
                P("episode_seed", value=a.episode_seed),
                P("npc_count", value=4),
                P("spawn_lane", value=spec.start.lane),
                P("spawn_s", value=float(spec.start.s)),
                P("camera_width", value=200),
                P("camera_height", value=88),
                P("lockstep_timeout_s", value=5.0),
            ],
        )
    )
    graph.add(SegmenterNode(context=ctx))
    graph.add(InstructionEncoderNode(context=ctx))
    graph.add(PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=shipped_checkpoint("memory"))]))
    viewer = graph.add(ViewerNode(context=ctx, parameter_overrides=[P("port", value=0)]))
    io = graph.add(Node("live_view_snapshot", context=ctx))
    say = io.create_publisher(String, "instruction/text", INSTRUCTION)
    episode = io.create_publisher(String, "benchmark/episode", LATCHED)
    ins = instruct(sim.env, route, spec, InstructionGenerator("train", 0), np.random.default_rng(a.episode_seed))
    episode.publish(
        String(
            data=json.dumps(
                {
                    "id": "snapshot",
                    "family": "dense",
                    "town_seed": a.town_seed,
                    "start": [spec.start.lane, spec.start.s],
                    "goal": [spec.goal.lane, spec.goal.s],
                    "lanes": list(spec.lanes),
                    "start_time": 0.0,
                    "instruction": {"text": ins.text},
                }
            )
        )
    )
    say.publish(String(data=ins.text))
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            graph.spin_once(0.02)

    t = threading.Thread(target=spin, daemon=True)
    t.start()
    try:
        last = asyncio.run(_receive(viewer.server.port, lambda: sim.obs.frame >= a.frames, stop))
    finally:
        stop.set()
        t.join(timeout=10)
        frame = sim.obs.frame
        graph.close()
    missing = [c for c in CHANNELS if c not in last]
    if missing:
        print(f"sdv-live-view-snapshot: nothing received on {', '.join(missing)}", file=sys.stderr)
        return 1
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    _draw(
        last,
        a.out,
        f"What a Foxglove client received from the viewer at frame {frame} of town dense-{a.town_seed} "
        f'episode {a.episode_seed}: "{ins.text}"',
    )
    print(f"live view drawn in {a.out} (frame {frame}; channels {', '.join(CHANNELS)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
