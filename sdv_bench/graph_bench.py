"""sdv-graph-bench: the closed loop's rate with the learned policy in it, composed in one
process and as separate processes.

The loop is town_sim (lockstep, 200x88) -> segmenter -> policy -> vehicle/control, with
the instruction_encoder beside it; the car drives "turn left at the next junction" in
dense-1100 (episode 3, no NPCs). Composed: every node in one process on one executor
(as the demo and the benchmark run them). Processes: each node its own process, started
as `sdv-graph` starts them (the same params file), and a probe that counts the sim's
frames on vehicle/odometry. After a warm-up, the rate is frames over wall time; lockstep
timeouts (a frame the sim stepped without a control) come from the sim's own counter
(composed) or its sim/events (processes); resident memory from /proc.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def rss_mb(pid: int) -> float | None:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        return None
    return None


def _sim_params():
    return {"town_family": "dense", "town_seed": 1100, "episode_seed": 3, "npc_count": 0, "camera_width": 200,
            "camera_height": 88, "lockstep_timeout_s": 1.0}


def composed(frames: int, warmup: int, domain: int, checkpoint: str | None) -> dict:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from sdv_control.policy.policy_node import PolicyNode
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    sim = TownSimNode(context=ctx, parameter_overrides=[P(k, value=v) for k, v in _sim_params().items()])
    pol = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=checkpoint)] if checkpoint else [])
    io = Node("graph_bench", context=ctx)
    pub = io.create_publisher(String, "instruction/text", QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    nodes = [sim, SegmenterNode(context=ctx), InstructionEncoderNode(context=ctx), pol, io]
    ex = SingleThreadedExecutor(context=ctx)
    for n in nodes:
        ex.add_node(n)
    try:
        pub.publish(String(data="turn left at the next junction"))
        end = time.monotonic() + 120
        while sim.obs.frame < warmup and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        f0, t0, to0 = sim.obs.frame, time.perf_counter(), sim.obs.counters.lockstep_timeouts
        while sim.obs.frame < f0 + frames and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        wall = time.perf_counter() - t0
        n = sim.obs.frame - f0
        return {"frames": n, "hz": round(n / wall, 1), "lockstep_timeouts": sim.obs.counters.lockstep_timeouts - to0,
                "policy_answered": pol.counts["answered"], "policy_missing_inputs": pol.counts["missing_inputs"],
                "rss_mb": rss_mb(os.getpid())}
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def processes(frames: int, warmup: int, domain: int, checkpoint: str | None) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from .graph import config_path, node_command, send_instruction
    exe_dir = os.path.dirname(sys.executable)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    overrides = {"town_sim": _sim_params(), "policy": {"checkpoint": checkpoint} if checkpoint else {}}
    names = ("town_sim", "segmenter", "instruction_encoder", "policy")
    procs = {n: subprocess.Popen(node_command(exe_dir, n, config_path(), overrides.get(n, {})), env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
             for n in names}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    from rclpy.executors import SingleThreadedExecutor
    node = rclpy.create_node("graph_bench_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stamps: list[float] = []
    timeouts = [0]        # the sim's running lockstep_timeouts counter (sim/events "counters")
    node.create_subscription(Odometry, "vehicle/odometry", lambda m: stamps.append(time.perf_counter()),
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def on_events(m: DiagnosticArray) -> None:
        for st in m.status:
            if st.name == "counters":
                kv = {v.key: v.value for v in st.values}
                timeouts[0] = int(kv.get("lockstep_timeouts", timeouts[0]))
    node.create_subscription(DiagnosticArray, "sim/events", on_events,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    try:
        send_instruction(domain, "turn left at the next junction", wait_s=30.0)
        end = time.monotonic() + 180
        while len(stamps) < warmup and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        n0, t0, to0 = len(stamps), time.perf_counter(), timeouts[0]
        while len(stamps) < n0 + frames and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        wall = time.perf_counter() - t0
        n = len(stamps) - n0
        return {"frames": n, "hz": round(n / wall, 1) if wall > 0 else None, "lockstep_timeouts": timeouts[0] - to0,
                "rss_mb": {k: rss_mb(p.pid) for k, p in procs.items()}}
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        import signal
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-graph-bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200, help="frames timed after the warm-up")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--checkpoint", help="policy checkpoint (default: the policy node's)")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("SDV_GRAPH_BENCH_DOMAIN", "93")))
    ap.add_argument("--only", choices=("composed", "processes"), help="run one of the two")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    if a.frames < 1 or a.warmup < 0:
        print("sdv-graph-bench: --frames must be positive and --warmup non-negative", file=sys.stderr)
        return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    res: dict = {"frames": a.frames, "camera": [200, 88], "checkpoint": a.checkpoint}
    if a.only != "processes":
        res["composed"] = composed(a.frames, a.warmup, a.domain, a.checkpoint)
        res["composed_hz"] = res["composed"]["hz"]
    if a.only != "composed":
        res["processes"] = processes(a.frames, a.warmup, a.domain, a.checkpoint)
        res["processes_hz"] = res["processes"]["hz"]
    print(json.dumps(res, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
