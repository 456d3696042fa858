"""sdv-benchmark: run named suites through the real node graph and score every episode.

Each worker process runs one lockstep graph of real nodes on its own ROS domain, as
sdv-collect does: town_sim (at the agent's camera size), segmenter, instruction_encoder,
the agent (`policy` or `expert`) and `benchmark`, composed in one process. Per episode
the worker resets the sim, generates the instruction from what the driver's seat sees
(in the suite's wording), publishes it on instruction/text and the episode's definition
on benchmark/episode, and waits for benchmark/result. Results are written one file per
episode under `<out>/episodes/`, so a re-run of the same command resumes: finished
episodes are kept, the rest are run. A worker that dies has its episode redone by a new
worker. Every episode counts, as on the leaderboard: a town that cannot give the wanted
instruction kind is replaced by another of the episode's range (drawn from its seed), and
an episode that raises or runs past its wall-clock limit is scored as failed with the
route completion it reached. Scoring is leaderboard 2.0's (sdv_bench.scoring.leaderboard), each
result with sdv-1's beside it (`legacy`); towns come from `--split dev` (the default, for
tuning) or `--split test` (for reported figures), or a user's own `--towns LO-HI`.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import multiprocessing as mp
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sdv_base import safe_json
from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_bench.domains import claim_domains
from sdv_bench.fault_injection import BENCH_KILL_ONCE, maybe_die
from sdv_bench.scoring.episode_scorer import judge_told, summarize
from sdv_bench.scoring.leaderboard import SCORING
from sdv_bench.scoring.route_monitor import ENDINGS
from sdv_bench.suites import (
    INTENT_SCENARIOS,
    SPLITS,
    SUITES,
    WRONG_SCENARIOS,
    BenchEpisode,
    build_suite,
    parse_towns,
    read_phrasings,
)

AGENTS = ("expert", "policy", "modelv2", "memory", "noconditional", "gcil", "cil", "modelv1")
GUIDED = ("goal", "command")  # conditionings that read the route planner's guidance (cil, gcil)
MAX_SEED_TRIES = 60
MAX_TOWN_DRAWS = 12


def town_draws(ep: BenchEpisode):
    """The listed town, then other towns of the episode's range, a pure function of the
    episode (so every run draws the same ones)."""
    yield ep.town_seed
    if ep.town_range is None:
        return
    lo, hi = (int(v) for v in ep.town_range)
    rng = np.random.default_rng([0xBE7C, 0x7045, ep.episode_seed, ep.town_seed])
    for _ in range(MAX_TOWN_DRAWS - 1):
        yield int(rng.integers(lo, hi + 1))


def failed_scores(reason: str, why: str) -> dict:
    """The scores of an episode that ended before it was driven: failed, nothing driven."""
    return {
        "end_reason": reason,
        "end_detail": {"why": why},
        "success": False,
        "route_completion": 0.0,
        "driving_score": 0.0,
        "penalty": 1.0,
        "distance_m": 0.0,
        "infraction_counts": {},
        "command_similarity": None,
    }


def failed_result(ep: BenchEpisode, reason: str, why: str, scorer=None, used: dict | None = None) -> dict:
    """An episode the benchmark could not finish, scored as failed (the leaderboard scores
    every route): with the route completion the car had reached where a scorer ran."""
    res: dict = {"name": ep.name, "episode": ep.to_dict() | (used or {})} | failed_scores(reason, why) | {"scoring": SCORING}
    if scorer is not None and scorer.end is None:
        scorer.finish(reason, {"why": why})
        res |= {k: v for k, v in scorer.result().items() if k not in ("end_reason", "end_detail", "success")}
        res["success"] = False
        res["driving_score"] = round(res["route_completion"] * res["penalty"], 4)
    return res


class BenchWorker:
    """The node graph of one worker, reused across its episodes."""

    def __init__(
        self,
        agent: str,
        checkpoints: dict[str, str],
        domain_id: int,
        max_frames: int = 2000,
        decision: str | None = None,
        trace: bool = False,
        vehicle_rule: bool = False,
        lane_guard: bool = True,
        endings: str = "leaderboard",
        understanding: str = "learned",
    ):
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.endings = endings
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from std_msgs.msg import String

        from sdv_base.ros_graph import INSTRUCTION, LATCHED, RELIABLE, ComposedGraph
        from sdv_bench.benchmark_node import BenchmarkNode
        from sdv_language.encoder_node import InstructionEncoderNode
        from sdv_perception.segmenter_node import SegmenterNode
        from sdv_sim.sim_node import TownSimNode

        self.P, self.String = Parameter, String
        self.agent_kind, self.checkpoints, self.max_frames = agent, checkpoints, max_frames
        self.trace = trace
        width, height = 200, 88
        learned = agent != "expert"
        guided = False
        if learned:
            from sdv_control.policy.network.checkpoint import peek_config
            from sdv_control.policy.runtime.config import DEFAULT_DECISION, rules_text

            decision = decision or DEFAULT_DECISION
            rules = rules_text(decision, vehicle_rule, lane_guard)

            cfg = peek_config(next(iter(checkpoints.values())))
            width, height = int(cfg["width"]), int(cfg["height"])
            guided = cfg.get("conditioning") in GUIDED
        self.graph = ComposedGraph(domain_id)
        self.ctx = self.graph.context
        P = Parameter
        self.sim = TownSimNode(
            context=self.ctx,
            parameter_overrides=[
                P("camera_width", value=width),
                P("camera_height", value=height),
                P("lockstep_timeout_s", value=5.0),
            ],
        )
        self.bench = BenchmarkNode(context=self.ctx)
        self.encoder = InstructionEncoderNode(context=self.ctx, parameter_overrides=[P("understanding", value=understanding)])
        self.nodes: list[Any] = [self.sim, self.encoder, self.bench]
        self.policies: dict[str, Any] = {}
        self.expert = None
        if learned:
            from sdv_control.policy.runtime.policy_node import PolicyNode

            self.nodes.append(
                SegmenterNode(
                    context=self.ctx, parameter_overrides=[P("input_width", value=width), P("input_height", value=height)]
                )
            )
            # One policy node per training family; only the active one answers (the others
            # are paused by pointing them at no camera), so no topic has two answers.
            for fam, path in checkpoints.items():
                self.policies[fam] = PolicyNode(
                    context=self.ctx,
                    parameter_overrides=[
                        P("checkpoint", value=path),
                        P("agent", value="" if agent == "policy" else agent),
                        P("decision", value=decision),
                        P("rules", value=rules),
                        # lockstep: a late segmentation is waited for, never braked on, so a
                        # loaded machine cannot change a score (1 s braked 5 frames of 150
                        # episodes while the test suite ran beside the benchmark)
                        P("input_timeout_s", value=60.0),
                    ],
                )
            self.nodes += list(self.policies.values())
        if not learned or guided:
            # The expert drives, or (drive:=false) only advises the privileged baselines:
            # the planner's command (cil) and the goal in the car frame (gcil).
            from sdv_control.expert_node import ExpertNode

            self.expert = ExpertNode(context=self.ctx, parameter_overrides=[P("drive", value=not learned)])
            self.nodes.append(self.expert)
        self.io = Node("bench_runner", context=self.ctx)
        self.pub_text = self.io.create_publisher(String, "instruction/text", INSTRUCTION)
        self.pub_episode = self.io.create_publisher(String, "benchmark/episode", LATCHED)
        # What the operator was told: the encoder's answer to each instruction.
        self.told: list[dict] = []
        self.io.create_subscription(String, "instruction/status", self._on_status, RELIABLE)
        self.nodes.append(self.io)
        for n in self.nodes:
            self.graph.add(n)
        self.ex = self.graph.executor
        self._towns: dict = {}

    def _on_status(self, msg) -> None:
        try:
            st = safe_json.loads(msg.data)
        except ValueError:
            return
        if not isinstance(st, dict):
            return
        frame = {"frame": int(self.sim.obs.frame) if self.sim.obs is not None else 0}  # when it was heard
        if "understood" in st:
            self.told.append({k: st.get(k) for k in ("understood", "reason", "text", "decisions", "intent")} | frame)
        elif st.get("source") == "policy" and st.get("notice"):  # the supervised policy's stops
            self.told.append({k: st.get(k) for k in ("source", "notice", "stopped", "text")} | frame)

    @staticmethod
    def instruction_rng(ep: BenchEpisode, seed: int, town_seed: int) -> np.random.Generator:
        """The draws of an episode's words. In the listed town they come from the listed
        episode seed, whatever seed the route is tried with (as always: every result so far
        keeps its words); in a town drawn in its place from the seed tried and that town, so
        that another try can give another kind (with one generator for every try, 4 of 8
        `simple` episodes of one suite never got a simple instruction in 720 tries)."""
        if town_seed == ep.town_seed:
            return np.random.default_rng([0xBE7C, ep.episode_seed])
        return np.random.default_rng([0xBE7C, seed, town_seed])

    def _instruction(self, ep: BenchEpisode, env, route, spec, rng: np.random.Generator):
        if ep.scenario:
            from sdv_bench.scenarios import speech_plan

            got = speech_plan(ep.scenario, env, route, spec, rng)
            if got is None:
                return None
            plan, labels = got
            return labels | {"plan": plan}
        from sdv_control.episode_instruction import decision_contexts, instruct
        from sdv_language.generator import InstructionGenerator

        if ep.wording == "custom":
            ctx = decision_contexts(env, route, spec)
            if len(ctx) != 1 or ctx[0].command.name != ep.action:
                return None
            own_place = "{place}" not in str(ep.template)  # "hang a right up ahead": the next junction
            place = (
                f"the {ctx[0].landmark}"
                if ctx[0].landmark and ctx[0].junctions_ahead == 1 and not own_place
                else ("the next junction" if ctx[0].junctions_ahead == 1 else None)
            )
            if place is None:
                return None
            return {"text": str(ep.template).format(place=place), "kind": "custom", "commands": [ep.action]}
        ins = instruct(env, route, spec, InstructionGenerator(ep.wording, 0), rng)
        if ep.kind and ins.kind != ep.kind:
            return None
        if ep.wording == "heldout" and not ins.heldout_wording:
            return None
        return {
            "text": ins.text,
            "kind": ins.kind,
            "commands": [c.name for c in ins.commands],
            "heldout_wording": ins.heldout_wording,
        }

    def setup(self, ep: BenchEpisode):
        """Reset the sim on the first episode seed (from the listed one up) that gives the
        wanted instruction; where the listed town gives none, on another town of the
        episode's range, drawn from its seed (the same draw every run). Returns (town seed,
        episode seed, spec, route, instruction); None only when MAX_TOWN_DRAWS towns give none."""
        for town_seed in town_draws(ep):
            got = self._setup_in(ep, town_seed)
            if got is not None:
                return (town_seed, *got)
        return None

    def _setup_in(self, ep: BenchEpisode, town_seed: int):
        from sdv_control.episodes import sample_episode
        from sdv_sim.town_generator import generate_town

        P = self.P
        key = (ep.family, town_seed)
        if key not in self._towns:
            if len(self._towns) > 32:
                self._towns.clear()
            self._towns[key] = generate_town(*key)
        town = self._towns[key]
        tries = MAX_SEED_TRIES if (ep.kind or ep.scenario or ep.wording != "train") else 5
        for seed in range(ep.episode_seed, ep.episode_seed + tries):
            try:
                spec, route = sample_episode(town, seed, n_decisions=ep.decisions, max_frames=1800 if ep.decisions > 2 else 600)
            except ValueError:
                continue
            self.sim.set_parameters(
                [
                    P("town_family", value=ep.family),
                    P("town_seed", value=town_seed),
                    P("episode_seed", value=seed),
                    P("weather", value=ep.weather),
                    P("npc_count", value=ep.npcs),
                    P("spawn_lane", value=spec.start.lane),
                    P("spawn_s", value=float(spec.start.s)),
                    P("max_frames", value=1),
                ]
            )
            self.sim.reset_episode()
            ins = self._instruction(ep, self.sim.env, route, spec, self.instruction_rng(ep, seed, town_seed))
            if ins is not None:
                return seed, spec, route, ins
        return None

    def run(self, ep: BenchEpisode) -> dict:  # noqa: C901 (over the cap of 15: to split, issue 34)
        P = self.P
        t0 = time.perf_counter()
        got = self.setup(ep)
        if got is None:
            return failed_result(
                ep,
                "no_episode",
                f"no town of {ep.town_range} gives the wanted instruction or a plannable route "
                f"({MAX_TOWN_DRAWS} towns, {MAX_SEED_TRIES} episode seeds each)",
            )
        town_seed, seed, spec, route, ins = got
        plan = ins.pop("plan", None)
        if self.expert is not None:
            self.expert.set_parameters(
                [
                    P("destination_lane", value=spec.goal.lane),
                    P("destination_s", value=float(spec.goal.s)),
                    P("route_seed", value=seed),
                    P("route_lanes", value=list(spec.lanes)),
                ]
            )
        active = self.policies.get(ep.train_family) if ep.train_family else None
        for _fam, node in self.policies.items():
            node.paused = active is not None and node is not active
            node.forget_instruction()  # a new trip: the last episode's words are not in force
        self.encoder.new_trip()  # ... for the encoder's dialogue too (a negation cancels nothing of the last trip)
        self.bench.result = None
        defn = {
            "id": ep.name,
            "family": ep.family,
            "town_seed": town_seed,
            "episode_seed": seed,
            "endings": self.endings,
            "start": [spec.start.lane, spec.start.s],
            "goal": [spec.goal.lane, spec.goal.s],
            "lanes": list(spec.lanes),
            "start_time": self.sim._time_base,
            "instruction": ins,
        }
        if ep.scenario in WRONG_SCENARIOS:
            from sdv_bench.scenarios import WRONG_SAFETY_S

            defn["safety_s"] = WRONG_SAFETY_S
        self.pub_episode.publish(self.String(data=json.dumps(defn)))
        if plan is None:
            self.pub_text.publish(self.String(data=ins["text"]))
        # Let the definition and the instruction land, then let the sim run the episode.
        end = time.monotonic() + 5.0
        while time.monotonic() < end and (self.bench.episode or {}).get("id") != ep.name:
            self.ex.spin_once(timeout_sec=0.01)
        self.sim.reset_episode()  # the same episode again, now with everyone listening
        defn["start_time"] = self.sim._time_base
        self.pub_episode.publish(self.String(data=json.dumps(defn)))
        # a roaming route is longer than the default budget: its own timeout, plus a margin
        frames = max(self.max_frames, int((route.length / 2.0 + 60.0) * 10))
        self.bench.set_parameters([P("max_frames", value=frames)])
        self.sim.set_parameters([P("max_frames", value=frames + 5)])
        self.told = []
        asked_seen = 0
        traj: list[tuple[float, float]] = []
        speeds: dict[int, float] = {}  # per frame, for the intents' scoring
        trace: list[dict] = []
        wall_limit = time.monotonic() + 600.0
        while (
            self.bench.result is None
            or self.bench.result.get("id") != ep.name
            or self.bench.episode.get("start_time") != defn["start_time"]
        ):
            self.ex.spin_once(timeout_sec=0.05)
            o = self.sim.obs
            if plan is not None and self.bench.scorer is not None and self.bench.result is None:
                if any(t.get("stopped") == "done" for t in self.told[asked_seen:]):
                    plan.ask()  # the car stopped and asked where to go next
                asked_seen = len(self.told)
                for text in plan.due(self.bench.scorer.monitor.driven_m, o.frame, o.speed):
                    self.pub_text.publish(self.String(data=text))
            speeds.setdefault(int(o.frame), float(o.speed))
            if not traj or traj[-1] != (round(o.x, 2), round(o.y, 2)):
                traj.append((round(o.x, 2), round(o.y, 2)))
            if self.trace and (not trace or trace[-1]["frame"] != o.frame):
                trace.append(self._trace_frame(o))
            if time.monotonic() > wall_limit:
                # scored as failed with the route completion it reached, never dropped
                return failed_result(
                    ep,
                    "wall_clock",
                    "no result within 600 s of wall time",
                    self.scorer_of(ep),
                    {"episode_seed_used": seed, "town_seed_used": town_seed},
                )
        self.sim.set_parameters([P("max_frames", value=max(self.sim.obs.frame, 1))])
        res = dict(self.bench.result)
        res.update(
            {
                "name": ep.name,
                "episode": ep.to_dict() | {"episode_seed_used": seed, "town_seed_used": town_seed},
                "counters": dict(vars(self.sim.obs.counters)),
                "trajectory": traj,
                "wall_s": round(time.perf_counter() - t0, 1),
                "lockstep_timeouts": self.sim.obs.counters.lockstep_timeouts,
            }
        )
        # what the encoder and the policy told the operator (why a supervised car stopped)
        # with the frame each answer was heard at (for judge_told; when an asynchronous
        # answer lands is wall-clock timing, so comparisons of runs leave it out)
        res["told"] = list(self.told)
        if self.trace:
            res["trace"] = trace
        if plan is not None:
            from sdv_bench.scenarios import operator_score

            res["spoken"] = plan.log
            if ep.scenario == "operator":
                res["operator"] = operator_score(route, res)
        if ep.scenario in WRONG_SCENARIOS:
            res = judge_told(res, self.told, plan.log if plan is not None else [], ep.scenario)
        if ep.scenario in INTENT_SCENARIOS and plan is not None:
            from sdv_bench.scenarios import intent_score

            res = intent_score(res, plan.log, speeds)
        return res

    def scorer_of(self, ep: BenchEpisode):
        """The benchmark node's scorer where it is scoring `ep` (not a previous episode's)."""
        if (self.bench.episode or {}).get("id") == ep.name and self.bench.result is None:
            return self.bench.scorer
        return None

    def _trace_frame(self, o) -> dict:
        """One frame of `--trace`: where the car is and what the driving policy made of
        the frame it answered last (its command, its progress, why it stopped)."""
        rec: dict = {"frame": o.frame, "x": round(o.x, 2), "y": round(o.y, 2), "speed": round(o.speed, 2)}
        node = next((n for n in self.policies.values() if not n.paused), None)
        out = getattr(node, "last", None)
        if node is not None and out is not None:
            rec |= {"command": out.command, "stopped": out.stopped, "reason": out.reason}
            rec |= {"steer": round(out.steer, 3), "throttle": round(out.throttle, 3), "brake": round(out.brake, 3)}
            if out.stop_sign_m is not None:
                rec["stop_sign_m"] = round(out.stop_sign_m, 2)
            if out.red_light_m is not None:
                rec["red_light_m"] = round(out.red_light_m, 2)
            if getattr(out, "lane_clearance_m", None) is not None:
                rec["lane_clearance_m"] = round(out.lane_clearance_m, 2)
            if getattr(out, "steer_added", 0.0):
                rec["steer_added"] = round(out.steer_added, 3)
            if getattr(out, "vehicle_ahead_m", None) is not None:
                rec["vehicle_ahead_m"] = round(out.vehicle_ahead_m, 2)
            kept = ("junctions_passed", "in_junction", "bends", "landmark_evidence")
            rec |= {k: v for k, v in out.progress.items() if k in kept}
            offered = node.runner._offered_now() if getattr(node.runner, "landmarks", None) is not None else None
            if offered is not None:
                rec["offered"] = [round(p, 3) for p in offered]  # the landmark reader's left / right / straight
            tracker = getattr(node.runner, "tracker", None)
            if tracker is not None and getattr(node.runner, "memory", False):
                turned = tracker.turned_at(tracker._last_yaw) if tracker._last_yaw is not None else None
                rec["turned_deg"] = None if turned is None else round(turned, 1)  # from the last steady heading
                left, right = tracker.side_probs()
                if getattr(node.runner, "stop_reader", None) is not None:
                    rec["stop_sign_p"] = round(node.runner.stop_seen, 3)
                rec |= {
                    "junction_p": round(tracker.last_p, 3),
                    "vouched": tracker.vouched,
                    "offers_left": round(left, 3),
                    "offers_right": round(right, 3),
                }
        return rec

    def close(self) -> None:
        self.graph.close()


def crash_result(worker: BenchWorker, ep: BenchEpisode, exc: BaseException) -> dict:
    """An episode whose run raised: failed, with what the scorer had seen of it."""
    try:
        scorer = worker.scorer_of(ep)
    except Exception:  # noqa: BLE001 - the worker itself may be what broke
        scorer = None
    return failed_result(ep, "crashed", repr(exc), scorer)


def _worker_main(index: int, args: dict, tasks, results) -> None:
    """`results`: this worker's own pipe to the parent (see run_all)."""
    import torch

    from sdv_bench.graph import die_with_parent

    # a killed sdv-benchmark left its workers running, holding their ROS domains (SIGINT is rclpy's)
    die_with_parent(signal.SIGKILL)

    torch.set_num_threads(1)
    worker = BenchWorker(
        args["agent"],
        args["checkpoints"],
        args["domains"][index],
        args["max_frames"],
        args.get("decision"),
        args.get("trace", False),
        args.get("vehicle_rule", False),
        args.get("lane_guard", True),
        args.get("endings", "leaderboard"),
        args.get("understanding", "learned"),
    )
    try:
        while True:
            item = tasks.get()
            if item is None:
                break
            ep = BenchEpisode(**item)
            results.send(("start", index, ep.name))
            maybe_die(ep.name, BENCH_KILL_ONCE)
            try:
                results.send(("done", index, worker.run(ep)))
            except Exception as exc:  # noqa: BLE001 - scored as failed, go on with the next one
                results.send(("done", index, crash_result(worker, ep, exc)))
    finally:
        worker.close()


def parse_checkpoints(values: list[str] | None, agent: str) -> dict[str, str]:
    """`F` (one checkpoint for every family) or `dense=F1 sparse=F2` (per training family)."""
    from sdv_control.policy.network.checkpoint import load, peek_format, shipped_checkpoint

    if agent == "expert":
        if values:
            raise ValueError("--checkpoint is for the learned agents, not the expert")
        return {}
    values = values or [shipped_checkpoint(agent)]
    out = {}
    for v in values:
        fam, _, path = v.rpartition("=") if "=" in v else ("all", "", v)
        if fam not in ("all", "dense", "sparse"):
            raise ValueError(f"--checkpoint {v!r}: the family before '=' must be dense or sparse")
        # a wrong file is refused here, in one line, before any worker starts
        if agent == "modelv1" or (agent == "policy" and peek_format(path) == "sdv-modelv1/1"):
            from sdv_control.policy.network.modelv1 import load as load_v1

            load_v1(path)
        else:
            load(path, agent=None if agent == "policy" else agent)
        out[fam] = path
    if "all" in out and len(out) > 1:
        raise ValueError("give either one --checkpoint or one per family (dense=F sparse=F)")
    return out


def episode_file(out: Path, name: str) -> Path:
    return out / "episodes" / f"{name}.json"


@one_line_errors("sdv-benchmark")
def main(argv: list[str] | None = None) -> int:  # noqa: C901 (over the cap of 15: to split, issue 34)
    ap = argparse.ArgumentParser(prog="sdv-benchmark", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument(
        "--agent",
        default="policy",
        help=f"one of {', '.join(AGENTS)}: policy = any policy checkpoint, the others refuse a checkpoint of another agent",
    )
    ap.add_argument(
        "--checkpoint", nargs="+", help="checkpoint (default: the agent's shipped one), or dense=F sparse=F (thesis suite)"
    )
    ap.add_argument("--suite", nargs="+", default=["quick"], help=f"one or more of {', '.join(SUITES)}")
    ap.add_argument("--episodes", type=positive_int, default=25, help="episodes per cell and family (default 25)")
    ap.add_argument(
        "--split",
        choices=tuple(SPLITS),
        default="dev",
        help="dev (default): the validation towns 1000-1099, for everything that tunes; test: 1100-1199, "
        "only for figures that are reported (nothing is tuned on it, docs/benchmark.md)",
    )
    ap.add_argument(
        "--towns",
        metavar="LO-HI",
        help="draw every suite's towns from this range of town seeds instead of the split's (a private test set)",
    )
    ap.add_argument(
        "--endings",
        choices=ENDINGS,
        default="leaderboard",
        help="leaderboard (default): routes end as leaderboard 2.0's do (a collision does not end one; blocked "
        "after 180 s under 0.1 m/s); strict: sdv's earlier endings (a collision, 30 s without progress)",
    )
    ap.add_argument(
        "--understanding",
        choices=("learned", "rules"),
        default="learned",
        help="the encoder node's judge of what an instruction means (default learned, the node's default)",
    )
    ap.add_argument("--families", nargs="+", choices=("dense", "sparse"), default=["dense", "sparse"], help="town families")
    ap.add_argument("--phrasings", help="phrasing suite: a file of ACTION<TAB>TEMPLATE lines")
    ap.add_argument("--workers", type=int, default=1, help="episodes run at once, each in its own process and ROS domain")
    ap.add_argument("--max-frames", type=int, default=2000, help="end an episode as a timeout after this many frames")
    ap.add_argument("--out", default=None, help="default out/benchmark/<agent>")
    ap.add_argument("--json", help="write the summary and every episode's result here")
    ap.add_argument("--no-report", action="store_true", help="skip the markdown report and pictures")
    ap.add_argument(
        "--domain-base",
        type=int,
        default=int(os.environ.get("SDV_BENCH_DOMAIN_BASE", "92")),
        help="workers take free ROS domains from here up to 101 (locked per host, so runs side by "
        "side never share one; above 101 Fast DDS's ports fall into Linux's ephemeral range)",
    )
    ap.add_argument(
        "--decision",
        choices=("network", "counted", "supervised", "landmarks"),
        default="landmarks",  # sdv_control.policy.runtime.runner.DEFAULT_DECISION (not imported: it pulls in torch)
        help="memory policy: the policy node's decision mode (network; counted steps by the count; "
        "supervised: counted, and stops with a reason when the instruction is done or wrong; "
        "landmarks, the default: supervised, and building steps decided by the landmark reader)",
    )
    ap.add_argument(
        "--lane-guard",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="supervised and landmark decisions: the policy node's lane guard, a turn's exit steered clear of the "
        "outside line (lane_guard.py; on by default, --no-lane-guard for the network's own steering)",
    )
    ap.add_argument(
        "--vehicle-rule",
        action="store_true",
        help="supervised and landmark decisions: the policy node's vehicle rule on (vehicle_rule.py; off by "
        "default: it ends the traced collisions, and deadlocks with cars that wait for this one)",
    )
    ap.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool (default); ray: each episode a Ray task (sdv_bench.ray_backend)",
    )
    ap.add_argument(
        "--address", help="with --backend ray: join this Ray cluster ('auto' or host:port); default: start a local Ray instance"
    )
    ap.add_argument(
        "--only",
        nargs="+",
        metavar="PATTERN",
        help="run only the suite's episodes whose names match one of these shell patterns "
        "(e.g. 'kinds-ordinal-*-t1194-*'): to look again at a failure",
    )
    ap.add_argument(
        "--trace",
        action="store_true",
        help="keep a per-frame trace in each result (position, speed, the policy's command, progress, stop)",
    )
    a = ap.parse_args(argv)

    def fail(msg: str) -> int:
        print(f"sdv-benchmark: {msg}", file=sys.stderr)
        return 2

    if a.address and a.backend != "ray":
        return fail("--address is for --backend ray")
    if a.agent not in AGENTS:
        return fail(f"unknown agent {a.agent!r}; choose one of {', '.join(AGENTS)}")
    if not 0 <= a.domain_base or a.domain_base + max(a.workers, 1) - 1 > 101:
        return fail(
            f"--domain-base {a.domain_base} with {a.workers} workers leaves domains 0..101 "
            "(higher ones collide with Linux's ephemeral ports)"
        )
    for s in a.suite:
        if s not in SUITES:
            return fail(f"unknown suite {s!r}; choose one of {', '.join(SUITES)}")
    from sdv_control.policy.network.checkpoint import PolicyCheckpointError

    try:
        checkpoints = parse_checkpoints(a.checkpoint, a.agent)
        phrasings = read_phrasings(a.phrasings) if a.phrasings else None
        train_families = sorted(k for k in checkpoints if k != "all") or None
        towns = parse_towns(a.towns) if a.towns else None
        plan: list[BenchEpisode] = []
        for s in a.suite:
            plan += build_suite(
                s, a.episodes, tuple(a.families), train_families if s == "thesis" else None, phrasings, a.split, towns
            )
    except (ValueError, OSError, PolicyCheckpointError) as exc:
        return fail(str(exc))
    if a.only:
        plan = [e for e in plan if any(fnmatch.fnmatchcase(e.name, pat) for pat in a.only)]
        if not plan:
            return fail(f"no episode of {', '.join(a.suite)} matches {' '.join(a.only)}")
    if "all" in checkpoints:
        checkpoints = {"all": checkpoints["all"]}
    out = Path(a.out or f"out/benchmark/{a.agent}")
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    meta = {"agent": a.agent, "checkpoint": checkpoints or None}
    meta["decision"] = a.decision
    meta["vehicle_rule"] = a.vehicle_rule
    meta["lane_guard"] = a.lane_guard
    meta["endings"] = a.endings
    meta["understanding"] = a.understanding
    meta["split"] = a.towns or a.split
    meta_file = out / "run.json"
    if meta_file.exists() and json.loads(meta_file.read_text()).get("checkpoint") != meta["checkpoint"]:
        return fail(
            f"{out} holds results of another checkpoint ({json.loads(meta_file.read_text())['checkpoint']}); use another --out"
        )
    if (
        meta_file.exists()
        and json.loads(meta_file.read_text()).get("decision", "network") != a.decision
        and a.agent in ("memory", "policy")
    ):
        return fail(f"{out} holds results of another --decision; use another --out")
    if meta_file.exists() and json.loads(meta_file.read_text()).get("vehicle_rule", False) != a.vehicle_rule:
        return fail(f"{out} holds results with the vehicle rule {'off' if a.vehicle_rule else 'on'}; use another --out")
    if meta_file.exists() and json.loads(meta_file.read_text()).get("endings", "strict") != a.endings:
        return fail(f"{out} holds results with other endings; use another --out")
    if meta_file.exists() and json.loads(meta_file.read_text()).get("understanding", "rules") != a.understanding:
        return fail(f"{out} holds results of another --understanding; use another --out")
    if meta_file.exists() and json.loads(meta_file.read_text()).get("lane_guard", False) != a.lane_guard:
        return fail(f"{out} holds results with the lane guard {'off' if a.lane_guard else 'on'}; use another --out")
    meta_file.write_text(json.dumps(meta))
    todo = [e for e in plan if not episode_file(out, e.name).exists()]
    print(
        f"{len(plan)} episodes in {', '.join(a.suite)}; {len(plan) - len(todo)} already scored; "
        f"{len(todo)} to run with {a.workers} worker(s)"
    )
    t0 = time.perf_counter()
    if todo:
        try:
            (run_ray if a.backend == "ray" else run_all)(todo, a, checkpoints, out)
        except RuntimeError as exc:
            return fail(str(exc))
    wall = time.perf_counter() - t0
    results = [json.loads(episode_file(out, e.name).read_text()) for e in plan if episode_file(out, e.name).exists()]
    summary = summarize_suites(results, meta)
    summary["wall_s"] = round(wall, 1)
    print(json.dumps({k: v for k, v in summary.items() if k != "episodes"}, indent=1))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(summary, f, indent=1)
    if not a.no_report:
        from sdv_bench.report import write_report

        print(f"report: {write_report(summary, results, out)}")
    missing = [e.name for e in plan if not episode_file(out, e.name).exists()]
    return 1 if missing else 0


class BenchJob:
    """The benchmark's work on a Ray actor (ray_backend.Job): a BenchWorker per actor, one
    episode per item, a crash scored as the failed episode it is."""

    def make(self, domain: int, kwargs: dict, local: bool) -> BenchWorker:
        import torch

        torch.set_num_threads(1)
        return BenchWorker(
            kwargs["agent"],
            kwargs["checkpoints"],
            domain,
            kwargs["max_frames"],
            kwargs.get("decision"),
            kwargs.get("trace", False),
            kwargs.get("vehicle_rule", False),
            kwargs.get("lane_guard", True),
            kwargs.get("endings", "leaderboard"),
            kwargs.get("understanding", "learned"),
        )

    def run(self, worker: BenchWorker, item: dict, local: bool) -> dict:
        ep = BenchEpisode(**item)
        maybe_die(ep.name, BENCH_KILL_ONCE)  # the resume test's fault injection, as in the process pool
        try:
            return worker.run(ep)
        except Exception as exc:  # noqa: BLE001 - scored as failed, as the process pool does
            return crash_result(worker, ep, exc)

    def close(self, worker: BenchWorker, local: bool) -> None:
        worker.close()


def worker_kwargs(a, checkpoints: dict) -> dict:
    """What every worker (local or Ray) builds its BenchWorker from."""
    keys = ("agent", "max_frames", "decision", "trace", "vehicle_rule", "lane_guard", "endings", "understanding")
    return {"checkpoints": checkpoints} | {k: getattr(a, k) for k in keys}


def save_result(out: Path, r: dict) -> None:
    """One episode's result, written whole or not at all (a resumed run trusts what is there)."""
    tmp = episode_file(out, r["name"]).with_suffix(".tmp")
    tmp.write_text(json.dumps(r))
    os.replace(tmp, episode_file(out, r["name"]))


def run_all(todo: list[BenchEpisode], a, checkpoints: dict, out: Path) -> None:  # noqa: C901 (over the cap of 15: to split, issue 34)
    """The parent hands each worker one episode at a time on the worker's own queue, so it
    always knows what a worker holds: a worker that dies has that episode handed to a new
    worker (nothing already scored is touched). Each worker answers on its own pipe, not a
    queue shared by all: a worker killed while its queue's feeder thread held the shared
    write lock left the lock taken, and the worker started in its place blocked on its
    first result for ever (the resume test hung in CI this way)."""
    from multiprocessing.connection import wait

    from tqdm import tqdm

    ctx = mp.get_context("spawn")
    pending = [e for e in todo]
    args = worker_kwargs(a, checkpoints)
    n_workers = max(1, min(a.workers, len(todo)))
    domains, locks = claim_domains(a.domain_base, n_workers)
    args["domains"] = domains
    procs: dict[int, Any] = {}
    queues: dict[int, Any] = {}
    conns: dict[int, Any] = {}
    holding: dict[int, BenchEpisode] = {}

    def start(i: int) -> None:
        queues[i] = ctx.Queue()
        conns[i], send = ctx.Pipe(duplex=False)
        procs[i] = ctx.Process(target=_worker_main, args=(i, args, queues[i], send), daemon=True)
        procs[i].start()
        send.close()  # the worker's end only: its death then reads as the end of the pipe

    def feed(i: int) -> None:
        if pending:
            holding[i] = pending.pop(0)
            queues[i].put(holding[i].to_dict())

    for i in range(n_workers):
        start(i)
        feed(i)
    bar = tqdm(total=len(todo), unit="ep", desc="benchmark")
    done = ok = restarts = 0

    def receive(i: int) -> None:
        nonlocal done, ok
        try:
            kind, _, r = conns[i].recv()
        except (EOFError, OSError):
            conns.pop(i).close()  # the worker is gone; the liveness check redoes its episode
            return
        if kind == "start":
            return
        save_result(out, r)
        holding.pop(i, None)
        feed(i)
        done += 1
        ok += int(bool(r.get("success")))
        bar.update(1)
        bar.set_postfix(success=f"{ok}/{done}", last=r.get("end_reason", r.get("not_run", "?"))[:20])

    try:
        while done < len(todo):
            ready = wait(list(conns.values()), timeout=1.0)
            for i in [k for k, c in conns.items() if c in ready]:
                receive(i)
            for i, p in list(procs.items()):
                if p.is_alive() or i not in holding:
                    continue
                while i in conns and i in holding and conns[i].poll():  # what it said before dying
                    receive(i)
                if i not in holding:
                    continue
                ep = holding.pop(i)
                restarts += 1
                if restarts > 10:
                    raise RuntimeError("benchmark workers keep dying; stopping (scored episodes are kept)")
                tqdm.write(f"worker {i} died during {ep.name}; redoing it in a new worker")
                pending.insert(0, ep)
                if i in conns:
                    conns.pop(i).close()
                start(i)
                feed(i)
    finally:
        bar.close()
        for q in queues.values():
            q.put(None)  # workers stop once everything is scored
        for p in procs.values():
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
        for c in conns.values():
            c.close()
        for f in locks:
            f.close()


def run_ray(todo: list[BenchEpisode], a, checkpoints: dict, out: Path) -> None:
    """The same episodes through Ray (sdv_bench.ray_backend): one actor per worker, each
    with its own graph and ROS domain; each result is written as it comes, as run_all does."""
    from tqdm import tqdm

    from sdv_bench import ray_backend

    bar = tqdm(total=len(todo), unit="ep", desc="benchmark (ray)")
    n = {"done": 0, "ok": 0}

    def handle(r: dict) -> None:
        save_result(out, r)
        n["done"] += 1
        n["ok"] += int(bool(r.get("success")))
        bar.update(1)
        bar.set_postfix(success=f"{n['ok']}/{n['done']}", last=r.get("end_reason", r.get("not_run", "?"))[:20])

    kwargs = worker_kwargs(a, checkpoints)
    try:
        ray_backend.run(
            BenchJob(),
            [e.to_dict() for e in todo],
            kwargs,
            a.workers,
            a.domain_base,
            a.address,
            False,
            handle,
            lambda item: tqdm.write(f"a Ray worker died during {BenchEpisode(**item).name}; redoing it"),
        )
    finally:
        bar.close()


def as_scored(r: dict) -> dict:
    """A result file of an earlier release that dropped its episode (`not_run`) read as
    the failed episode it is now."""
    if "not_run" not in r:
        return r
    return {k: v for k, v in r.items() if k != "not_run"} | failed_scores("not_run", r["not_run"])


def summarize_suites(results: list[dict], meta: dict) -> dict:
    scored = [as_scored(r) for r in results]
    suites: dict[str, dict] = {}
    for r in scored:
        ep = r["episode"]
        suites.setdefault(ep["suite"], {}).setdefault(ep["cell"], []).append(r)
    out = {
        "agent": meta["agent"],
        "checkpoint": meta["checkpoint"],
        "scoring": SCORING,
        "endings": meta.get("endings", "leaderboard"),
        "understanding": meta.get("understanding", "rules"),
        "split": meta.get("split"),
        "decision": meta.get("decision"),
        "lane_guard": meta.get("lane_guard"),
        "vehicle_rule": meta.get("vehicle_rule"),
        "suites": {},
    }
    for s, cells in suites.items():
        allr = [r for rs in cells.values() for r in rs]
        out["suites"][s] = summarize(allr) | {"cells": {c: summarize(rs) for c, rs in cells.items()}}
    out["not_run"] = []  # every episode is scored (failed ones as failed); kept for readers of old files
    out["episodes"] = [{k: v for k, v in r.items() if k != "trajectory"} for r in scored]
    return out


if __name__ == "__main__":
    raise SystemExit(main())
