"""sdv-graph: the graph as separate processes, in one command.

Starts town_sim, instruction_encoder, the agent (`policy` with the segmenter, or the
`expert`) and optionally `benchmark` and the Foxglove `viewer`, each its own process on one ROS domain, every one
reading config/sdv.yaml (the file launch/sdv.launch.py reads too) with the command
line's choices on top. It prints the topic graph once the nodes are up, forwards every
node's log lines prefixed with its name, sends `--instruction` when the graph is ready,
and on Ctrl-C (or after `--duration`) stops them all, each with SIGINT, and exits 0.

A node that dies is restarted, with a backoff (1, 2, 4 ... 30 s) and a log line, while the
others keep running (the car brakes meanwhile: town_sim steps braked when no control
answers, the policy brakes on a frame without segmentation); a node that exits 2 (a
start-up error it prints in one line: a bad parameter or checkpoint) or dies more than
`MAX_RESTARTS` times in `RESTART_WINDOW_S` stops the graph with exit 1.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from sdv_base.arguments import non_negative_int, ros_domain_id, tcp_port
from sdv_base.cli import HelpFormatter, one_line_errors

MAX_RESTARTS = 5
RESTART_WINDOW_S = 120.0


class Restarts:
    """When to start a dead node again: after 1, 2, 4 ... 30 s, and not at all after
    MAX_RESTARTS deaths within RESTART_WINDOW_S (a node that cannot stay up)."""

    def __init__(self, max_restarts: int = MAX_RESTARTS, window_s: float = RESTART_WINDOW_S):
        self.max_restarts, self.window_s = max_restarts, window_s
        self.deaths: dict[str, list[float]] = {}

    def delay(self, name: str, now: float) -> float | None:
        """Seconds to wait before the restart of `name`, dead at `now`; None: give up."""
        recent = [t for t in self.deaths.get(name, []) if now - t < self.window_s] + [now]
        self.deaths[name] = recent
        if len(recent) > self.max_restarts:
            return None
        return min(30.0, 2.0 ** (len(recent) - 1))


NODES = {
    "expert": ("town_sim", "instruction_encoder", "expert"),
    "policy": ("town_sim", "segmenter", "instruction_encoder", "policy"),
}


def die_with_parent(sig: int = signal.SIGINT) -> None:
    """Popen preexec_fn: the node gets SIGINT (or `sig`) when the process that started it
    dies, even by SIGKILL (Linux PR_SET_PDEATHSIG). Found by fuzzing the CLIs: a killed
    sdv-graph left its nodes running (they are in sessions of their own, so a Ctrl-C
    reaches them once, through sdv-graph)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(sig))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def config_path() -> str:
    """config/sdv.yaml of the source tree, else the installed share/sdv/config/sdv.yaml."""
    here = Path(__file__).resolve().parents[1] / "config" / "sdv.yaml"
    if here.exists():
        return str(here)
    return str(Path(sys.prefix) / "share" / "sdv" / "config" / "sdv.yaml")


def node_command(exe_dir: str, name: str, config: str, overrides: dict[str, object]) -> list[str]:
    cmd = [os.path.join(exe_dir, name), "--ros-args", "--params-file", config]
    for k, v in overrides.items():
        cmd += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return cmd


def node_overrides(
    family: str | None = None,
    town_seed: int | None = None,
    episode_seed: int | None = None,
    weather: str | None = None,
    npcs: int | None = None,
    checkpoint: str | None = None,
    viewer_port: int | None = None,
    operator_public_key: str | None = None,
) -> dict[str, dict[str, object]]:
    """The parameters each node takes on top of the params file, from the graph's options
    (None: the file's value). sdv-graph and launch/sdv.launch.py both build the graph from
    this, so an option means the same in both."""
    sim: dict[str, object] = {
        k: v
        for k, v in (
            ("town_family", family),
            ("town_seed", town_seed),
            ("episode_seed", episode_seed),
            ("weather", weather),
            ("npc_count", npcs),
        )
        if v is not None
    }
    return {
        "town_sim": sim,
        "policy": {"checkpoint": checkpoint} if checkpoint else {},
        "viewer": {"port": viewer_port} if viewer_port is not None else {},
        "instruction_encoder": {"operator_public_key": operator_public_key} if operator_public_key else {},
    }


def graph_nodes(agent: str, benchmark: bool = False, viewer: bool = False) -> tuple[str, ...]:
    """The nodes of the graph, in start order."""
    return NODES[agent] + (("benchmark",) if benchmark else ()) + (("viewer",) if viewer else ())


def topic_graph(domain: int, expect: tuple[str, ...], timeout: float = 20.0) -> list[tuple[str, str, list[str], list[str]]]:
    """Each topic with its type, publishers and subscribers, once every expected node
    (and its endpoints) has been discovered."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("sdv_graph_probe", context=ctx)
    try:
        end = time.monotonic() + timeout
        while time.monotonic() < end and not set(expect) <= set(node.get_node_names()):
            time.sleep(0.2)
        time.sleep(1.0)  # endpoints are announced after the participant
        topics = [t for t in node.get_topic_names_and_types() if not t[0].startswith(("/rosout", "/parameter_events"))]
        rows = []
        for name, types in sorted(topics):
            pubs = sorted({i.node_name for i in node.get_publishers_info_by_topic(name)} - {"sdv_graph_probe"})
            subs = sorted({i.node_name for i in node.get_subscriptions_info_by_topic(name)} - {"sdv_graph_probe"})
            rows.append((name, types[0], pubs, subs))
        return rows
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def send_instruction(domain: int, text: str, wait_s: float = 10.0, key_path: str | None = None) -> bool:
    """Publish one instruction (signed with the operator's key when key_path is given)."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("sdv_graph_operator", context=ctx)
    try:
        pub = node.create_publisher(String, "instruction/text", INSTRUCTION)
        end = time.monotonic() + wait_s
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            time.sleep(0.1)
        if key_path:
            from sdv_language.authentication import load_private_key, sign

            text = sign(text, load_private_key(key_path))
        pub.publish(String(data=text))
        time.sleep(0.5)  # let the reliable sample go out before the node goes
        return pub.get_subscription_count() > 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@one_line_errors("sdv-graph")
def main(argv: list[str] | None = None) -> int:  # noqa: C901 (over the cap of 15: to split, issue 34)
    from sdv_sim.town_generator import FAMILIES
    from sdv_sim.weather import PRESETS

    ap = argparse.ArgumentParser(prog="sdv-graph", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument(
        "--agent",
        default="policy",
        choices=tuple(NODES),
        help="who drives: the policy (with the segmenter) or the route-planner expert",
    )
    ap.add_argument("--family", choices=FAMILIES, help="town family (default: the params file's)")
    ap.add_argument("--town-seed", type=non_negative_int, help="town seed (default: the params file's)")
    ap.add_argument("--episode-seed", type=non_negative_int, help="episode seed (default: the params file's)")
    ap.add_argument("--weather", choices=PRESETS, help="weather preset (default: the params file's)")
    ap.add_argument("--npcs", type=non_negative_int, help="NPC vehicles (default: the params file's)")
    ap.add_argument("--checkpoint", help="policy checkpoint (default: the shipped one)")
    ap.add_argument("--benchmark", action="store_true", help="also start the benchmark node")
    ap.add_argument(
        "--viewer",
        action="store_true",
        help="also start the viewer node (Foxglove app: open ws://127.0.0.1:8765 or --viewer-port, docs/foxglove_layout.json)",
    )
    ap.add_argument(
        "--viewer-port", type=tcp_port, help="the viewer's WebSocket port (default: the params file's, 8765; 0 = any free one)"
    )
    ap.add_argument("--instruction", help="publish this instruction once the graph is up")
    ap.add_argument(
        "--operator-key",
        metavar="DIR",
        help="authenticated instructions: the encoder takes only text signed with the key in DIR "
        "(sdv-keystore create DIR; say with sdv-say --key DIR)",
    )
    ap.add_argument("--config", default=None, help="params file (default: config/sdv.yaml)")
    ap.add_argument(
        "--domain",
        type=ros_domain_id,
        default=int(os.environ.get("ROS_DOMAIN_ID", "0")),
        help="ROS domain of the graph (default: $ROS_DOMAIN_ID, else 0)",
    )
    ap.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until Ctrl-C)")
    ap.add_argument("--graph-png", metavar="FILE", help="also draw the discovered topic graph as a picture")
    a = ap.parse_args(argv)
    config = a.config or config_path()
    if not os.path.isfile(config):
        print(f"sdv-graph: params file {config} does not exist", file=sys.stderr)
        return 2
    exe_dir = os.path.dirname(sys.executable)
    overrides = node_overrides(
        family=a.family,
        town_seed=a.town_seed,
        episode_seed=a.episode_seed,
        weather=a.weather,
        npcs=a.npcs,
        checkpoint=a.checkpoint,
        viewer_port=a.viewer_port,
    )
    signing_key = None
    if a.operator_key:
        from sdv_language.authentication import PRIVATE_NAME, PUBLIC_NAME

        pub = os.path.join(a.operator_key, PUBLIC_NAME) if os.path.isdir(a.operator_key) else a.operator_key
        if not os.path.isfile(pub):
            print(f"sdv-graph: no operator public key at {pub} (make one with sdv-keystore create DIR)", file=sys.stderr)
            return 2
        overrides["instruction_encoder"] = {"operator_public_key": os.path.abspath(pub)}
        priv = os.path.join(os.path.dirname(pub), PRIVATE_NAME)
        signing_key = priv if os.path.isfile(priv) else None
        if a.instruction and signing_key is None:
            print(f"sdv-graph: --instruction needs {priv} to sign with in authenticated mode", file=sys.stderr)
            return 2
    names = graph_nodes(a.agent, a.benchmark, a.viewer)
    env = dict(os.environ, ROS_DOMAIN_ID=str(a.domain), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.pop("ROS_LOCALHOST_ONLY", None)
    procs: dict[str, subprocess.Popen] = {}
    lock = threading.Lock()

    def forward(name: str, stream) -> None:
        for line in iter(stream.readline, ""):
            with lock:
                print(f"[{name}] {line.rstrip()}", flush=True)

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    code = 0

    def start(name: str) -> None:
        cmd = node_command(exe_dir, name, config, overrides.get(name, {}))
        p = subprocess.Popen(
            cmd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,  # our Ctrl-C reaches them through us, once
            preexec_fn=die_with_parent,
        )
        procs[name] = p
        threading.Thread(target=forward, args=(name, p.stdout), daemon=True).start()

    restarts = Restarts()
    due: dict[str, float] = {}  # a dead node's restart time
    try:
        for name in names:
            start(name)
        print(f"sdv-graph: {', '.join(names)} on ROS domain {a.domain} ({config})", flush=True)
        rows = topic_graph(a.domain, names)
        with lock:
            print(
                "topic graph (publishers -> subscribers):\n"
                + "\n".join(
                    f"  {t} [{typ}]  {', '.join(pubs) or '-'} -> {', '.join(subs) or '-'}" for t, typ, pubs, subs in rows
                ),
                flush=True,
            )
        if a.graph_png:
            from sdv_bench.graph_picture import draw_topic_graph

            draw_topic_graph(rows, a.graph_png, f"sdv-graph --agent {a.agent}: the topic graph discovered on domain {a.domain}")
            print(f"sdv-graph: topic graph drawn in {a.graph_png}", flush=True)
        if a.instruction:
            send_instruction(a.domain, a.instruction, key_path=signing_key)
        end = time.monotonic() + a.duration if a.duration > 0 else None
        while not stop.is_set() and (end is None or time.monotonic() < end):
            now = time.monotonic()
            for n, p in procs.items():
                rc = p.poll()
                if rc is None or n in due:
                    continue
                wait = None if rc == 2 else restarts.delay(n, now)
                if wait is None:
                    why = "a start-up error" if rc == 2 else f"more than {MAX_RESTARTS} deaths in {RESTART_WINDOW_S:g} s"
                    print(f"sdv-graph: {n} exited ({rc}), {why}; stopping the graph", file=sys.stderr, flush=True)
                    code = 1
                    stop.set()
                    break
                line = f"sdv-graph: {n} exited ({rc}); restarting it in {wait:g} s (the others run on)"
                print(line, file=sys.stderr, flush=True)
                due[n] = now + wait
            for n, t in list(due.items()):
                if not stop.is_set() and time.monotonic() >= t:
                    del due[n]
                    start(n)
                    print(f"sdv-graph: {n} restarted", flush=True)
            stop.wait(0.2)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for name, p in procs.items():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                print(f"sdv-graph: {name} did not stop within 10 s; killing it", file=sys.stderr)
                p.kill()
                code = 1
        print("sdv-graph: stopped", flush=True)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
