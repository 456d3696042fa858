"""sdv-closed-loop: drive episodes in-process (TownEnv, no ROS) with an agent and score
where each one ended. The policy agent runs the same cores as the graph: the segmenter
model on the RGB frame (or the ground truth with `--seg gt`), the instruction encoder on
the episode's instruction, and `PolicyRunner.act`, i.e. what the `segmenter`,
`instruction_encoder` and `policy` nodes do per frame. The episode list is a pure
function of the arguments; the instruction of each is generated from what the driver's
seat sees, as in collection.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdv_base.arguments import int_range, non_negative_int, positive_int
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_bench.scoring.episode_scorer import EpisodeScorer, should_wait, summarize
from sdv_bench.scoring.route_monitor import ENDINGS
from sdv_sim.weather import PRESETS


@dataclass(frozen=True)
class EpisodeCase:
    family: str
    town_seed: int
    episode_seed: int
    weather: str
    npcs: int
    decisions: int = 1

    @property
    def name(self) -> str:
        return f"{self.family}-t{self.town_seed:04d}-e{self.episode_seed:06d}"


def plan_cases(families, town_seeds, per_family: int, seed: int, weathers, npc_range, decisions: int = 1):
    out = []
    for fam in families:
        for k in range(per_family):
            rng = np.random.default_rng([0xC105ED, seed, ("dense", "sparse").index(fam), k])
            out.append(
                EpisodeCase(
                    fam,
                    town_seeds[k % len(town_seeds)],
                    900_000 + seed * 1000 + k,
                    weathers[int(rng.integers(len(weathers)))],
                    int(rng.integers(npc_range[0], npc_range[1] + 1)),
                    decisions,
                )
            )
    return out


def waiting_reason(obs) -> bool:
    tl = obs.traffic_light
    return should_wait(tl.state if tl is not None else None, obs.x, obs.y, obs.yaw, obs.npcs)


def trace_row(control, cmd, out: Any) -> list:
    """One frame of a trace: the control sent and what the policy said about it, exact
    (repr of the floats), so two runs of the same code agree bit for bit."""
    row = [repr(float(v)) for v in control] + [cmd or ""]
    if out is not None:
        row += [repr(float(out.target_speed)), out.reason, out.stopped, out.notice, out.command]
    return row


def run_episode(
    env,
    case: EpisodeCase,
    agent,
    max_frames: int = 1500,
    wording: str = "train",
    endings: str = "leaderboard",
    trace: list | None = None,
) -> dict | None:
    """The episode's result (EpisodeScorer.result plus what it was), or None when it cannot
    be set up (an unplannable route is not the agent's failure). `trace`, when given, gets
    one trace_row per frame: the in-process loop is deterministic, so traces of two
    versions of the code tell whether a change of structure changed behaviour."""
    from sdv_control.episode_instruction import instruct
    from sdv_control.episodes import sample_episode
    from sdv_language.generator import InstructionGenerator
    from sdv_sim.sim_env import EpisodeConfig
    from sdv_sim.town_generator import generate_town

    t0 = time.perf_counter()
    town = generate_town(case.family, case.town_seed)
    try:
        spec, route = sample_episode(town, case.episode_seed, n_decisions=case.decisions)
    except ValueError:
        return None
    obs, _ = env.reset(
        options=EpisodeConfig(
            case.family, case.town_seed, case.episode_seed, case.weather, case.npcs, (spec.start.lane, spec.start.s)
        )
    )
    ins = instruct(env, route, spec, InstructionGenerator(wording, 0), np.random.default_rng(case.episode_seed))
    agent.reset(env, spec, route, ins.text)
    scorer = EpisodeScorer(route, town=town, endings=endings)
    traj = [(obs.x, obs.y)]
    t_start = obs.time
    for _ in range(max_frames):
        control, cmd = agent.act(obs)
        if trace is not None:
            trace.append(trace_row(control, cmd, getattr(agent, "last", None)))
        obs, *_ = env.step(*control)
        traj.append((obs.x, obs.y))
        if (
            scorer.update(
                obs.frame,
                obs.time - t_start,
                obs.x,
                obs.y,
                [(e.kind, e.detail) for e in obs.events],
                waiting_reason(obs),
                cmd,
                speed=abs(obs.speed),
                traffic_speeds=[abs(n[3]) for n in obs.npcs],
            )
            is not None
        ):
            break
    scorer.finish("timeout", {"max_frames": max_frames})
    return {
        "name": case.name,
        "case": vars(case),
        "instruction": ins.text,
        "kind": ins.kind,
        "counters": dict(vars(obs.counters)),
        **scorer.result(),
        "trajectory": traj,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


@one_line_errors("sdv-closed-loop")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-closed-loop", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument(
        "--agent",
        default="policy",
        choices=("policy", "expert"),
        help="who drives: a policy checkpoint or the route-planner expert",
    )
    ap.add_argument(
        "--checkpoint", default=None, help="policy checkpoint (default: the shipped main driver, memory.pt, as the policy node's)"
    )
    ap.add_argument(
        "--seg",
        default="pred",
        choices=("pred", "gt"),
        help="segmentation channel in the loop: the segmenter's prediction or ground truth",
    )
    ap.add_argument("--families", nargs="+", choices=("dense", "sparse"), default=["dense", "sparse"], help="town families")
    ap.add_argument(
        "--town-seeds",
        type=int_range,
        default="1000-1009",
        help="e.g. 0-9 (seen), 1000-1009 (default: the dev split's validation towns, for tuning) or 1100-1109 "
        "(the test split: only for figures that are reported)",
    )
    ap.add_argument(
        "--endings",
        choices=ENDINGS,
        default="leaderboard",
        help="how routes end: leaderboard 2.0's (default) or sdv's earlier strict ones (a collision ends one)",
    )
    ap.add_argument("--episodes", type=int, default=10, help="per family")
    ap.add_argument("--seed", type=non_negative_int, default=0, help="seed of the episode list")
    ap.add_argument("--npcs", type=int_range, default="0-6", help="NPC vehicles per episode, a range LO-HI drawn per episode")
    ap.add_argument(
        "--weathers",
        nargs="+",
        choices=tuple(PRESETS),
        default=["clear_noon", "cloudy_noon", "wet_noon", "clear_sunset"],
        help="weather presets drawn from",
    )
    ap.add_argument("--decisions", type=int, default=1, choices=(1, 2), help="instructed junction decisions per episode")
    ap.add_argument("--max-frames", type=int, default=1500, help="end an episode as a timeout after this many frames")
    ap.add_argument("--threads", type=positive_int, default=1, help="torch threads")
    ap.add_argument("--json", help="write the summary and every episode here")
    ap.add_argument("--maps", help="draw the route map of every failed episode into this folder")
    ap.add_argument(
        "--trace",
        help="write every frame's control and prediction here (JSON; compare two with python -m sdv_bench.trace_diff)",
    )
    ap.add_argument(
        "--vehicle-rule", action="store_true", help="the policy also keeps short of a vehicle in its path (vehicle_rule.py)"
    )
    a = ap.parse_args(argv)
    from sdv_base.arguments import parse_range
    from sdv_control.agents import ExpertAgent, PolicyAgent
    from sdv_control.policy.network.checkpoint import MAIN_DRIVER, PolicyCheckpointError
    from sdv_control.policy.runtime.config import DEFAULT_DECISION, RunnerConfig, rules_text
    from sdv_sim.camera import CameraConfig
    from sdv_sim.sim_env import SimConfig, TownEnv

    try:
        seeds = parse_range(a.town_seeds)
        npcs = parse_range(a.npcs)
        lo, hi = min(npcs), max(npcs)
        agent = (
            PolicyAgent(
                RunnerConfig.build(
                    a.checkpoint or MAIN_DRIVER,
                    DEFAULT_DECISION,
                    rules_text(DEFAULT_DECISION, a.vehicle_rule),
                    threads=a.threads,
                ),
                a.seg,
            )
            if a.agent == "policy"
            else ExpertAgent()
        )
    except (ValueError, PolicyCheckpointError) as exc:
        print(f"sdv-closed-loop: {exc}")
        return 2
    import torch

    torch.set_num_threads(a.threads)
    from tqdm import tqdm

    cases = plan_cases(a.families, seeds, a.episodes, a.seed, a.weathers, (lo, hi), a.decisions)
    env = TownEnv(SimConfig(camera=CameraConfig(width=200, height=88)))
    results, unplannable = [], []
    traces: dict[str, list] = {}
    bar = tqdm(cases, desc="closed loop", unit="ep")
    for case in bar:
        rows: list | None = [] if a.trace else None
        r = run_episode(env, case, agent, a.max_frames, endings=a.endings, trace=rows)
        if rows is not None:
            traces[case.name] = rows
        if r is None:
            unplannable.append(case.name)
            continue
        results.append(r)
        ok = sum(x["success"] for x in results)
        bar.set_postfix(success=f"{ok}/{len(results)}", last=r["end_reason"])
        if not r["success"] and a.maps:
            from sdv_control.episodes import sample_episode
            from sdv_control.route_plot import plot_route
            from sdv_sim.town_generator import generate_town

            os.makedirs(a.maps, exist_ok=True)
            town = generate_town(case.family, case.town_seed)
            _, route = sample_episode(town, case.episode_seed, n_decisions=case.decisions)
            plot_route(
                town,
                route,
                r["trajectory"],
                os.path.join(a.maps, f"{case.name}.png"),
                title=f'{case.name}: "{r["instruction"]}" -> {r["end_reason"]} {r["end_detail"]}',
            )
    summary = {
        "agent": a.agent,
        "checkpoint": a.checkpoint if a.agent == "policy" else None,
        "seg": a.seg,
        "town_seeds": a.town_seeds,
        "unplannable": unplannable,
        "families": {f: summarize([r for r in results if r["case"]["family"] == f]) for f in a.families},
        "all": summarize(results),
    }
    print(json.dumps(summary, indent=1))
    for r in results:
        print(
            f"{r['name']:24s} {r['end_reason']:16s} rc={r['route_completion']:.2f} {r['kind']:9s} "
            f"{r['instruction']!r} {r['end_detail']} {[i['kind'] for i in r['infractions']]}"
        )
    if a.trace:
        os.makedirs(os.path.dirname(a.trace) or ".", exist_ok=True)
        with open(a.trace, "w") as f:
            json.dump(traces, f)
    if a.json:
        os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(summary | {"results": [{k: v for k, v in r.items() if k != "trajectory"} for r in results]}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
