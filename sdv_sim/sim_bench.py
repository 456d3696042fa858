"""sdv-sim-bench: simulator throughput figures (a benchmark, not a test).

Prints frames per second of step + render (RGB, depth, segmentation, ground truth) for
each town family at the policy resolution (200x88) and the default camera (400x176),
with and without NPC traffic, and the lockstep loop rate of the town_sim node answered
by a trivial controller in the same process. Run it pinned to one core for the
one-core figure: `taskset -c 0 sdv-sim-bench`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors


def _lane_keeper(town, obs) -> tuple[float, float, float]:
    """Trivial controller: steer towards a point 6 m ahead on the nearest lane, ~25 km/h."""
    hit = town.nearest_lane(obs.x, obs.y, obs.yaw, max_dist=6.0)
    if hit is None:
        return 0.0, 0.0, 1.0
    lane = town.lanes[hit[0]]
    i = min(hit[1] + 12, len(lane.points) - 1)
    pts = lane.points
    if hit[1] + 12 >= len(pts) and lane.successors:
        nxt = town.lanes[lane.successors[(obs.frame // 200) % len(lane.successors)]]
        pts, i = nxt.points, min(hit[1] + 12 - len(lane.points), len(nxt.points) - 1)
    tx, ty = pts[i]
    a = math.atan2(ty - obs.y, tx - obs.x) - obs.yaw
    a = (a + math.pi) % (2 * math.pi) - math.pi
    steer = max(-1.0, min(1.0, 2.2 * a))
    return steer, (0.35 if obs.speed < 7.0 else 0.0), 0.0


def bench_env(family: str, width: int, height: int, npcs: int, frames: int) -> dict:
    from .camera import CameraConfig
    from .sim_env import EpisodeConfig, SimConfig, TownEnv

    env = TownEnv(SimConfig(camera=CameraConfig(width=width, height=height)))
    obs, _ = env.reset(options=EpisodeConfig(family, 0, 1, "clear_noon", npcs))
    for _ in range(10):
        obs, *_ = env.step(*_lane_keeper(env.town, obs))
    render_s = 0.0
    t0 = time.perf_counter()
    for _ in range(frames):
        obs, *_ = env.step(*_lane_keeper(env.town, obs))
    total = time.perf_counter() - t0
    # Render alone, for the split.
    t1 = time.perf_counter()
    assert env.scene is not None, "the timing loop renders"
    for _ in range(frames // 2):
        env.scene.render(obs.x, obs.y, obs.yaw, env.weather)
    render_s = (time.perf_counter() - t1) / (frames // 2)
    env.close()
    return {
        "family": family,
        "size": f"{width}x{height}",
        "npcs": npcs,
        "step_render_fps": frames / total,
        "render_ms": render_s * 1e3,
    }


def bench_lockstep(frames: int, width: int, height: int) -> dict:
    """town_sim + a controller node in one process and one executor."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sdv_interfaces.msg import VehicleControl

    from sdv_base.ros_graph import RELIABLE

    from .sim_node import TownSimNode

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=77)
    rel = RELIABLE
    sim = TownSimNode(
        context=ctx,
        parameter_overrides=[
            Parameter("camera_width", value=width),
            Parameter("camera_height", value=height),
            Parameter("max_frames", value=frames + 20),
        ],
    )
    ctl = Node("trivial_controller", context=ctx)
    pub = ctl.create_publisher(VehicleControl, "vehicle/control", rel)

    def answer(msg: Odometry) -> None:
        # stand still: the loop rate, not the driving, is measured
        pub.publish(VehicleControl(header=msg.header, steer=0.0, throttle=0.0, brake=1.0))

    ctl.create_subscription(Odometry, "vehicle/odometry", answer, rel)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(ctl)
    while sim.obs.frame < 20:
        ex.spin_once(timeout_sec=0.1)
    f0, t0 = sim.obs.frame, time.perf_counter()
    while sim.obs.frame < f0 + frames:
        ex.spin_once(timeout_sec=0.1)
    rate = (sim.obs.frame - f0) / (time.perf_counter() - t0)
    timeouts = sim.obs.counters.lockstep_timeouts
    ex.shutdown()
    sim.destroy_node()
    ctl.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return {"size": f"{width}x{height}", "lockstep_hz": rate, "timeouts": timeouts}


@one_line_errors("sdv-sim-bench")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-sim-bench", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--frames", type=positive_int, default=300, help="frames timed per measurement")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--quick", action="store_true", help="fewer frames, for a smoke run")
    a = ap.parse_args(argv)
    frames = 40 if a.quick else a.frames
    rows = []
    print(f"{'family':8} {'size':8} {'npcs':>4} {'step+render fps':>16} {'render ms':>10}")
    for family in ("dense", "sparse"):
        for w, h in ((200, 88), (400, 176)):
            for npcs in (0, 10):
                r = bench_env(family, w, h, npcs, frames)
                rows.append(r)
                print(f"{family:8} {r['size']:8} {npcs:>4} {r['step_render_fps']:>16.1f} {r['render_ms']:>10.2f}", flush=True)
    lock = []
    for w, h in ((200, 88), (400, 176)):
        r = bench_lockstep(frames, w, h)
        lock.append(r)
        print(f"lockstep node loop {r['size']}: {r['lockstep_hz']:.1f} Hz ({r['timeouts']} timeouts)", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"env": rows, "lockstep": lock, "cpu_affinity": sorted(os.sched_getaffinity(0))}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
