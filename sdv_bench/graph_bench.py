"""sdv-graph-bench: the closed loop's rate with the learned policy in it, composed in one
process and as separate processes.

The loop is town_sim (lockstep, 200x88) -> segmenter -> policy -> vehicle/control, with
the instruction_encoder beside it; the car drives "turn left at the next junction" in
dense-1100 (episode 3, no NPCs). Composed: every node in one process on one executor
(as the demo and the benchmark run them). Processes: each node its own process, started
as `sdv-graph` starts them (the same params file), and a probe that counts the sim's
frames on vehicle/odometry (distinct stamps); its warm-up ends once it has seen that many
frames answered end to end. After the warm-up, the rate is frames over wall time; lockstep
timeouts (a frame the sim stepped without a control) come from the sim's own counter
(composed) or its sim/events (processes); resident memory from /proc. Per node (mean,
p95): as processes, the latency on the wire from when a probe subscriber saw each frame's
camera image, segmentation and control (LatencyProbe); composed, the time each node
spends on a frame (CallTimer: the sim's step, render and publish, the segmenter's
network, the policy's answer).

`--flood-hz 1000` adds a neighbour process (sdv_bench.flood) that publishes that many
instructions a second on instruction/text through the timed part: the loop's rate under
a flood, and how many of the flood the encoder refused (answered "too many").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

from sdv_base.arguments import ros_domain_id
from sdv_base.cli import HelpFormatter, one_line_errors

WARMUP_LIMIT_S = 60.0  # as processes, the loop must have answered its warm-up frames by then


def rss_mb(pid: int) -> float | None:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        return None
    return None


def _ms_stats(seconds: list[float]) -> dict | None:
    """mean / p95 in ms and the count of a list of durations in seconds (None when empty)."""
    import numpy as np

    if not seconds:
        return None
    return {
        "mean_ms": round(float(np.mean(seconds)) * 1e3, 2),
        "p95_ms": round(float(np.percentile(seconds, 95)) * 1e3, 2),
        "frames": len(seconds),
    }


class LatencyProbe:
    """Per-node latency on the wire: when each frame's camera image, segmentation and
    control were seen by a subscriber (keyed by the frame's stamp), and when the next
    frame's camera image came. segmenter = segmentation - camera, policy = control -
    segmentation, town_sim = next camera - control (the step and render)."""

    def __init__(self, node):
        from sdv_interfaces.msg import VehicleControl
        from sensor_msgs.msg import Image

        from sdv_base.ros_graph import best_effort, reliable
        from sdv_sim.ros_io import stamp_ns

        self._stamp_ns = stamp_ns

        self.seen: dict[str, dict[int, float]] = {"rgb": {}, "seg": {}, "ctl": {}}
        be = best_effort(5)
        rel = reliable(20)
        for name, typ, topic, qos in (
            ("rgb", Image, "camera/rgb/image_raw", be),
            ("seg", Image, "perception/segmentation", rel),
            ("ctl", VehicleControl, "vehicle/control", rel),
        ):
            node.create_subscription(typ, topic, lambda m, n=name: self._mark(n, m.header.stamp), qos)
        self.t0 = 0.0

    def _mark(self, name: str, stamp) -> None:
        self.seen[name].setdefault(self._stamp_ns(stamp), time.perf_counter())

    def start(self) -> None:
        self.t0 = time.perf_counter()

    def answered(self) -> int:
        """Frames whose camera image, segmentation and control this probe has all seen: the
        loop is running and every one of the probe's own subscriptions is matched (each is
        matched on its own, and under load a node may take many seconds to answer at all
        while the sim re-publishes frame 0 every lockstep timeout)."""
        rgb, seg = self.seen["rgb"], self.seen["seg"]
        return sum(1 for k in self.seen["ctl"] if k in rgb and k in seg)

    def summary(self) -> dict:
        rgb, seg, ctl = self.seen["rgb"], self.seen["seg"], self.seen["ctl"]
        stamps = sorted(k for k, t in rgb.items() if t >= self.t0)
        stages: dict[str, list[float]] = {"segmenter": [], "policy": [], "town_sim": []}
        for a, b in zip(stamps, stamps[1:] + [None], strict=False):
            if a in seg:
                stages["segmenter"].append(seg[a] - rgb[a])
                if a in ctl:
                    stages["policy"].append(ctl[a] - seg[a])
            if a in ctl and b is not None:
                stages["town_sim"].append(rgb[b] - ctl[a])
        return {k: _ms_stats(v) for k, v in stages.items()}


class CallTimer:
    """Composed, where one executor runs every node and arrival order says nothing: the
    time each node spends on a frame, by wrapping what it calls per frame (town_sim's step,
    render and publish; the segmenter's network; the policy's answer)."""

    def __init__(self, sim, seg, pol):
        self.times: dict[str, list[float]] = {"town_sim": [], "segmenter": [], "policy": []}
        self.on = False
        sim._advance = self._wrap("town_sim", sim._advance)
        seg.model = self._wrap("segmenter", seg.model)
        pol._answer = self._wrap("policy", pol._answer)

    def _wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                if self.on:
                    self.times[name].append(time.perf_counter() - t)

        return timed

    def summary(self) -> dict:
        return {k: _ms_stats(v) for k, v in self.times.items()}


def _sim_params():
    return {
        "town_family": "dense",
        "town_seed": 1100,
        "episode_seed": 3,
        "npc_count": 0,
        "camera_width": 200,
        "camera_height": 88,
        "lockstep_timeout_s": 1.0,
    }


def _public(key_dir: str | None) -> str:
    return os.path.abspath(os.path.join(key_dir, "operator.pub")) if key_dir else ""


def _say(text: str, key_dir: str | None) -> str:
    if not key_dir:
        return text
    from sdv_language.authentication import load_private_key, sign

    return sign(text, load_private_key(key_dir))


def start_flood(domain: int, hz: float) -> subprocess.Popen | None:
    if not hz:
        return None
    return subprocess.Popen(
        [sys.executable, "-m", "sdv_bench.flood", "--domain", str(domain), "--hz", str(hz), "--seconds", "600"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=dict(os.environ, ROS_DOMAIN_ID=str(domain)),
    )


def stop_flood(p: subprocess.Popen | None) -> dict | None:
    if p is None:
        return None
    import signal

    p.send_signal(signal.SIGTERM)
    try:
        out, _ = p.communicate(timeout=20)
        return json.loads(out.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        p.kill()
        return {"sent": None}


def composed(
    frames: int, warmup: int, domain: int, checkpoint: str | None, flood_hz: float = 0.0, operator_key: str | None = None
) -> dict:
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION, ComposedGraph
    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode

    graph = ComposedGraph(domain)
    ctx = graph.context
    sim = TownSimNode(context=ctx, parameter_overrides=[P(k, value=v) for k, v in _sim_params().items()])
    pol = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=checkpoint)] if checkpoint else [])
    io = Node("graph_bench", context=ctx)
    pub = io.create_publisher(String, "instruction/text", INSTRUCTION)
    enc = InstructionEncoderNode(
        context=ctx, parameter_overrides=[P("operator_public_key", value=_public(operator_key))] if operator_key else []
    )
    seg = SegmenterNode(context=ctx)
    probe = CallTimer(sim, seg, pol)
    for n in (sim, seg, enc, pol, io):
        graph.add(n)
    ex = graph.executor
    try:
        pub.publish(String(data=_say("turn left at the next junction", operator_key)))
        end = time.monotonic() + 120
        while sim.obs.frame < warmup and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        flooder = start_flood(domain, flood_hz)
        if flooder is not None:
            settle = time.monotonic() + 3.0  # the flood reaches the encoder before timing starts
            while time.monotonic() < settle:
                ex.spin_once(timeout_sec=0.05)
        f0, t0, to0 = sim.obs.frame, time.perf_counter(), sim.obs.counters.lockstep_timeouts
        probe.on = True
        d0, r0, a0 = enc.dropped, enc.refused, enc.accepted
        while sim.obs.frame < f0 + frames and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        wall = time.perf_counter() - t0
        n = sim.obs.frame - f0
        res = {
            "frames": n,
            "hz": round(n / wall, 1),
            "lockstep_timeouts": sim.obs.counters.lockstep_timeouts - to0,
            "policy_answered": pol.counts["answered"],
            "policy_missing_inputs": pol.counts["missing_inputs"],
            "rss_mb": rss_mb(os.getpid()),
            "latency": probe.summary(),
        }
        if flooder is not None:
            res["flood"] = {
                "refused_too_many": enc.dropped - d0,
                "refused": enc.refused - r0,
                "put_in_force": enc.accepted - a0,
                "refused_per_s": round((enc.refused - r0) / wall, 1),
                "in_force": enc.current,
            }
            res["flood"].update(stop_flood(flooder) or {})
            flooder = None
        return res
    finally:
        stop_flood(flooder)
        graph.close()


def processes(
    frames: int, warmup: int, domain: int, checkpoint: str | None, flood_hz: float = 0.0, operator_key: str | None = None
) -> dict:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from sdv_interfaces.msg import SimEvents

    from sdv_base.ros_graph import latched, reliable
    from sdv_bench.graph import config_path, die_with_parent, node_command, send_instruction
    from sdv_sim.ros_io import stamp_ns

    exe_dir = os.path.dirname(sys.executable)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    overrides = {
        "town_sim": _sim_params(),
        "policy": {"checkpoint": checkpoint} if checkpoint else {},
        "instruction_encoder": {"operator_public_key": _public(operator_key)} if operator_key else {},
    }
    names = ("town_sim", "segmenter", "instruction_encoder", "policy")
    procs = {
        n: subprocess.Popen(
            node_command(exe_dir, n, config_path(), overrides.get(n, {})),
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=die_with_parent,
        )
        for n in names
    }
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("graph_bench_probe", context=ctx)
    probe = LatencyProbe(node)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    # frames are distinct odometry stamps: a lockstep sim re-publishes an unanswered frame
    # (same stamp) every timeout, and those are not frames of the loop
    stamps: dict[int, float] = {}
    timeouts = [0]  # the sim's running lockstep_timeouts counter (sim/events "counters")

    def on_odometry(m: Odometry) -> None:
        stamps.setdefault(stamp_ns(m.header.stamp), time.perf_counter())

    node.create_subscription(Odometry, "vehicle/odometry", on_odometry, reliable(100))

    def on_events(m: SimEvents) -> None:
        timeouts[0] = int(m.lockstep_timeouts)

    node.create_subscription(SimEvents, "sim/events", on_events, reliable(100))
    from std_msgs.msg import String

    refused = [0]
    node.create_subscription(
        String,
        "instruction/status",
        lambda m: refused.__setitem__(0, refused[0] + ('"ok": false' in getattr(m, "data", ""))),
        reliable(1000),
    )
    in_force: list[str] = []
    node.create_subscription(String, "instruction/normalized", lambda m: in_force.append(getattr(m, "data", "")), latched(1000))
    flooder = None
    try:
        send_instruction(
            domain,
            "turn left at the next junction",
            wait_s=30.0,
            key_path=os.path.join(operator_key, "operator.key") if operator_key else None,
        )
        end = time.monotonic() + 180
        warm_end = time.monotonic() + WARMUP_LIMIT_S
        while probe.answered() < max(1, warmup) and time.monotonic() < warm_end:
            ex.spin_once(timeout_sec=0.05)
        if probe.answered() < max(1, warmup):
            # the loop never ran end to end: seen under load (CI, a fresh clone) with the
            # policy and town_sim processes never matched; a figure of it would be a lie
            print(
                f"sdv-graph-bench: as processes the loop did not run within {WARMUP_LIMIT_S:.0f} s "
                f"({probe.answered()} frames answered end to end); reported as stalled",
                file=sys.stderr,
            )
            return {
                "stalled": True,
                "frames": 0,
                "hz": None,
                "lockstep_timeouts": timeouts[0],
                "rss_mb": {k: rss_mb(p.pid) for k, p in procs.items()},
                "latency": {k: None for k in ("segmenter", "policy", "town_sim")},
            }
        flooder = start_flood(domain, flood_hz)
        # spin a moment more: what queued while this process was busy (the instruction's
        # publisher, the probe's own start) is taken now, not stamped as arriving after t0
        settle = time.monotonic() + (3.0 if flooder is not None else 0.5)
        while time.monotonic() < settle:
            ex.spin_once(timeout_sec=0.05)
        n0, t0, to0, r0, a0 = len(stamps), time.perf_counter(), timeouts[0], refused[0], len(in_force)
        probe.start()
        while len(stamps) < n0 + frames and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        wall = time.perf_counter() - t0
        n = len(stamps) - n0
        res: dict[str, Any] = {
            "stalled": False,
            "frames": n,
            "hz": round(n / wall, 1) if wall > 0 else None,
            "lockstep_timeouts": timeouts[0] - to0,
            "rss_mb": {k: rss_mb(p.pid) for k, p in procs.items()},
            "latency": probe.summary(),
        }
        if flooder is not None:
            res["flood"] = {
                "refusals_seen": refused[0] - r0,
                "refusals_seen_per_s": round((refused[0] - r0) / wall, 1),
                "put_in_force": len(in_force) - a0,
                "in_force": in_force[-1] if in_force else None,
            }
            res["flood"].update(stop_flood(flooder) or {})
            flooder = None
        return res
    finally:
        stop_flood(flooder)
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


@one_line_errors("sdv-graph-bench")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-graph-bench", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--frames", type=int, default=200, help="frames timed after the warm-up")
    ap.add_argument("--warmup", type=int, default=20, help="frames run before timing")
    ap.add_argument("--checkpoint", help="policy checkpoint (default: the policy node's)")
    ap.add_argument(
        "--domain",
        type=ros_domain_id,
        default=int(os.environ.get("SDV_GRAPH_BENCH_DOMAIN", "93")),
        help="ROS domain of the measured graph (default: $SDV_GRAPH_BENCH_DOMAIN, else 93)",
    )
    ap.add_argument("--only", choices=("composed", "processes"), help="run one of the two")
    ap.add_argument(
        "--processes-domain",
        type=ros_domain_id,
        help="ROS domain of the processes part (default: --domain); a domain of its own leaves "
        "nothing of the composed part's participants in its discovery",
    )
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument(
        "--flood-hz",
        type=float,
        default=0.0,
        help="a neighbour publishes this many instructions a second while the loop is timed",
    )
    ap.add_argument(
        "--operator-key",
        metavar="DIR",
        help="authenticated mode (sdv-keystore create DIR): the bench's instruction is signed, the flood is not",
    )
    a = ap.parse_args(argv)
    if a.frames < 1 or a.warmup < 0 or a.flood_hz < 0:
        print("sdv-graph-bench: --frames must be positive and --warmup and --flood-hz non-negative", file=sys.stderr)
        return 2
    if a.checkpoint:
        from sdv_control.policy.network.checkpoint import PolicyCheckpointError, load_file

        try:  # a missing or unreadable file in one line, before any node starts
            load_file(a.checkpoint)
        except PolicyCheckpointError as exc:
            print(f"sdv-graph-bench: {exc}", file=sys.stderr)
            return 2
    if a.operator_key:
        from sdv_language.authentication import AuthenticationError, load_private_key, load_public_key

        try:  # both halves, before any node starts
            load_public_key(_public(a.operator_key))
            load_private_key(os.path.join(a.operator_key, "operator.key"))
        except AuthenticationError as exc:
            print(f"sdv-graph-bench: {exc}", file=sys.stderr)
            return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    res: dict = {
        "frames": a.frames,
        "camera": [200, 88],
        "checkpoint": a.checkpoint,
        "flood_hz": a.flood_hz,
        "authenticated": bool(a.operator_key),
    }
    if a.only != "processes":
        res["composed"] = composed(a.frames, a.warmup, a.domain, a.checkpoint, a.flood_hz, a.operator_key)
        res["composed_hz"] = res["composed"]["hz"]
    if a.only != "composed":
        pdom = a.domain if a.processes_domain is None else a.processes_domain
        res["processes"] = processes(a.frames, a.warmup, pdom, a.checkpoint, a.flood_hz, a.operator_key)
        res["processes_hz"] = res["processes"]["hz"]
    print(json.dumps(res, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
