"""sdv-expert-bench: how well the expert drives (a benchmark that prints figures).

Random single-decision episodes in each town family with NPC traffic, driven in-process
by the expert at 10 FPS. Sensors are not rendered (--render turns them on): rendering
does not change dynamics, traffic or infraction logic, only the wall time.
Prints completion, collisions, red-light / stop-sign runs, lane invasions per km, lateral
error, planner and controller timings, and the frames per low-level command (thesis
Table 5.4). Every failure is listed with the seeds that reproduce it.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter

import numpy as np

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_sim.town_generator import FAMILIES

from .behaviour import BEHAVIOURS


@one_line_errors("sdv-expert-bench")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-expert-bench", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="episodes per family")
    ap.add_argument("--families", nargs="+", default=["dense", "sparse"], choices=FAMILIES, help="town families")
    ap.add_argument("--towns", type=int, default=5, help="town seeds 0..N-1 per family")
    ap.add_argument("--npcs", type=int, default=10, help="NPC vehicles per episode")
    ap.add_argument("--noise-fraction", type=float, default=0.2, help="share of episodes with steering noise injected")
    ap.add_argument("--behaviour", default="normal", choices=tuple(BEHAVIOURS), help="expert driving style")
    ap.add_argument("--max-frames", type=int, default=1200, help="end an episode as a timeout after this many frames")
    ap.add_argument("--render", action="store_true", help="render the camera each frame (slower; measures the full loop)")
    ap.add_argument("--out", default="out/expert_bench", help="folder for the results JSON")
    a = ap.parse_args(argv)
    for name in ("episodes", "towns", "max_frames"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(a, name)}")
    if a.npcs < 0 or not 0.0 <= a.noise_fraction <= 1.0:
        ap.error("--npcs must be >= 0 and --noise-fraction within 0..1")

    from tqdm import tqdm

    from sdv_sim.commands import LowLevelCommand as C
    from sdv_sim.sim_env import SimConfig, TownEnv
    from sdv_sim.town_generator import generate_town

    from .drive import run_expert_episode
    from .episodes import sample_episode
    from .route_planner import RoutePlanner
    from .route_plot import plot_route

    os.makedirs(a.out, exist_ok=True)
    env = TownEnv(SimConfig(render=a.render))
    report = {}
    for family in a.families:
        towns = [generate_town(family, s) for s in range(a.towns)]
        planners = [RoutePlanner(t) for t in towns]
        agg: Counter = Counter()
        lat_clean, lat_noisy, ctrl_ms, plan_ms = [], [], [], []
        km_clean = km_noisy = 0.0
        inv_clean = inv_noisy = 0
        commands: Counter = Counter()
        failures = []
        completed = 0
        pictured = False
        for ep in tqdm(range(a.episodes), desc=f"expert {family}", unit="ep"):
            town, planner = towns[ep % a.towns], planners[ep % a.towns]
            spec, route = sample_episode(town, ep, planner=planner)
            t0 = time.perf_counter()
            planner.plan(spec.start, spec.goal)
            plan_ms.append((time.perf_counter() - t0) * 1e3)
            noisy = (ep * 7919 % 100) < a.noise_fraction * 100
            r = run_expert_episode(
                env, spec, route, npc_count=a.npcs, behaviour=a.behaviour, noise=noisy, max_frames=a.max_frames
            )
            c = r.counters
            completed += r.completed
            for k in ("collisions_vehicle", "collisions_static", "red_light_runs", "stop_sign_runs", "off_road"):
                agg[k] += getattr(c, k)
            ctrl_ms += r.control_ms
            commands.update(r.commands)
            km = c.distance_m / 1000.0
            if noisy:
                lat_noisy += r.lateral_errors
                km_noisy += km
                inv_noisy += c.lane_invasions
            else:
                lat_clean += r.lateral_errors
                km_clean += km
                inv_clean += c.lane_invasions
            bad = not r.completed or c.collisions_vehicle or c.collisions_static or c.red_light_runs or c.stop_sign_runs
            if bad:
                failures.append(
                    {
                        "town_seed": spec.town_seed,
                        "episode_seed": ep,
                        "completed": r.completed,
                        "frames": r.frames,
                        "noise": noisy,
                        "events": [
                            (e.kind, e.detail, e.frame) for e in r.events if e.kind in ("collision", "red_light", "stop_sign")
                        ][:5],
                    }
                )
            if not pictured and spec.skipped > 0 and r.completed:
                plot_route(
                    town,
                    route,
                    r.trajectory,
                    os.path.join(a.out, f"route_{family}.png"),
                    title=f"{town.name} episode {ep}: skip {spec.skipped}, then "
                    f"{spec.commands(route)[0].name} (expert, {a.npcs} NPCs)",
                )
                pictured = True
        n = a.episodes
        total = sum(commands.values())
        rep = {
            "episodes": n,
            "completed_pct": 100.0 * completed / n,
            "collisions_vehicle": agg["collisions_vehicle"],
            "collisions_static": agg["collisions_static"],
            "red_light_runs": agg["red_light_runs"],
            "stop_sign_runs": agg["stop_sign_runs"],
            "off_road": agg["off_road"],
            "lane_invasions_per_km_clean": inv_clean / max(km_clean, 1e-9),
            "lane_invasions_per_km_noisy": inv_noisy / max(km_noisy, 1e-9),
            "km_driven": km_clean + km_noisy,
            "lateral_error_mean_m_clean": float(np.mean(lat_clean)) if lat_clean else 0.0,
            "lateral_error_p95_m_clean": float(np.percentile(lat_clean, 95)) if lat_clean else 0.0,
            "lateral_error_p95_m_noisy": float(np.percentile(lat_noisy, 95)) if lat_noisy else 0.0,
            "plan_ms_mean": float(np.mean(plan_ms)),
            "control_ms_mean": float(np.mean(ctrl_ms)),
            "control_ms_p95": float(np.percentile(ctrl_ms, 95)),
            "frames_by_command": {C(k).name: v for k, v in sorted(commands.items())},
            "frames_by_command_pct": {C(k).name: round(100.0 * v / total, 1) for k, v in sorted(commands.items())},
            "failures": failures,
        }
        report[family] = rep
        print(
            f"\n== {family}: {n} single-decision episodes, {a.npcs} NPCs, noise on "
            f"{a.noise_fraction:.0%} of episodes, behaviour {a.behaviour}"
        )
        for k, v in rep.items():
            if k != "failures":
                print(f"  {k:32} {v:.3f}" if isinstance(v, float) else f"  {k:32} {v}")
        print(f"  failures: {len(failures)}")
        for f in failures:
            print(f"    {f}")
    env.close()
    with open(os.path.join(a.out, "report.json"), "w") as out:
        json.dump(report, out, indent=1)
    print(f"\nreport: {a.out}/report.json, pictures: {a.out}/route_<family>.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
