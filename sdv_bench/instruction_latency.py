"""sdv-instruction-latency: how soon a new instruction acts, through the real graph.

town_sim (lockstep), segmenter, instruction_encoder and policy run composed in one
process, the car driving with the shipped policy. Every few frames a new instruction is
published on instruction/text; the policy names in each policy/prediction the instruction
it used (`instruction_seq`), so the latency is measured, not inferred: frames answered
with the old instruction after the text was published, and wall milliseconds from the
publish to the first control computed with the new embedding. Aim (memory issue): at most
one frame.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from sdv_base.cli import HelpFormatter, one_line_errors

TEXTS = (
    "turn left at the next intersection",
    "take the second right",
    "drive straight at the light",
    "turn right at the next junction",
)


def measure(trials: int = 10, domain_id: int = 91, checkpoint: str | None = None, seed: int = 0) -> dict:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import numpy as np
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from sdv_interfaces.msg import PolicyPrediction
    from std_msgs.msg import String

    from sdv_base.ros_graph import EVENTS, INSTRUCTION, ComposedGraph
    from sdv_control.policy.network.checkpoint import DEFAULT_CHECKPOINT
    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode

    graph = ComposedGraph(domain_id)
    ctx = graph.context
    sim = TownSimNode(
        context=ctx,
        parameter_overrides=[
            P("town_family", value="dense"),
            P("town_seed", value=1100),
            P("episode_seed", value=3),
            P("camera_width", value=200),
            P("camera_height", value=88),
            P("lockstep_timeout_s", value=5.0),
            P("npc_count", value=0),
        ],
    )
    pol = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=checkpoint or DEFAULT_CHECKPOINT)])
    io = Node("latency_probe", context=ctx)
    pub = io.create_publisher(String, "instruction/text", INSTRUCTION)
    preds: list[tuple[float, int]] = []

    def on_pred(m: PolicyPrediction) -> None:
        preds.append((time.perf_counter(), int(m.instruction_seq)))

    io.create_subscription(PolicyPrediction, "policy/prediction", on_pred, EVENTS)
    for n in (sim, SegmenterNode(context=ctx), InstructionEncoderNode(context=ctx), pol, io):
        graph.add(n)

    def spin_until(pred, timeout=30.0) -> bool:
        return graph.spin_until(pred, timeout)

    rng = np.random.default_rng(seed)
    rows = []
    try:
        pub.publish(String(data=TEXTS[0]))
        if not spin_until(lambda: pol.instruction_seq >= 1 and len(preds) >= 20, 60.0):
            raise RuntimeError("the graph did not start answering frames within 60 s")
        for i in range(trials):
            n0 = len(preds)
            gap = int(rng.integers(5, 15))
            spin_until(lambda n0=n0, gap=gap: len(preds) >= n0 + gap, 30.0)
            want = pol.instruction_seq + 1
            start = len(preds)
            t0 = time.perf_counter()
            pub.publish(String(data=TEXTS[(i + 1) % len(TEXTS)]))
            if not spin_until(lambda want=want, start=start: any(s >= want for _, s in preds[start:]), 30.0):
                raise RuntimeError(f"trial {i}: no control with the new instruction within 30 s")
            after = preds[start:]
            k = next(j for j, (_, s) in enumerate(after) if s >= want)
            rows.append({"frames": k, "ms": round(1000 * (after[k][0] - t0), 2)})
    finally:
        graph.close()
    frames, ms = [r["frames"] for r in rows], [r["ms"] for r in rows]
    return {
        "trials": rows,
        "frames_mean": round(statistics.mean(frames), 2),
        "frames_max": max(frames),
        "ms_mean": round(statistics.mean(ms), 1),
        "ms_max": max(ms),
        "within_one_frame": sum(f <= 1 for f in frames),
    }


@one_line_errors("sdv-instruction-latency")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-instruction-latency", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--trials", type=int, default=10, help="instructions timed")
    ap.add_argument("--checkpoint", help="policy checkpoint (default: the shipped one)")
    ap.add_argument("--domain", type=int, default=91, help="ROS domain id of the composed graph")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    try:
        res = measure(a.trials, a.domain, a.checkpoint)
    except (RuntimeError, ValueError) as exc:
        print(f"sdv-instruction-latency: {exc}", file=sys.stderr)
        return 2
    print(
        f"{a.trials} instruction changes: {res['frames_mean']} frames mean, {res['frames_max']} max answered with the "
        f"old instruction after the publish; {res['ms_mean']} ms mean, {res['ms_max']} ms max to the first control "
        f"with the new one; {res['within_one_frame']}/{a.trials} within one frame"
    )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
