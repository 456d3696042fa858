"""sdv-collect: expert demonstrations recorded as ROS 2 bags, one per episode.

Each worker process runs the real graph in lockstep (town_sim, expert and recorder as
nodes in one process, as ros2/demos composition, on its own ROS domain) and drives the
episodes handed to it; the instruction for each episode is generated from the route and
the landmarks the driver camera sees, and published on instruction/text so the bag has
it. An episode's bag appears only when the episode is complete and clean (destination
reached, no collision, no red-light or stop-sign run); rejected episodes leave a marker
so a resumed run does not redo them. Re-running the same command resumes: complete
bags are kept and skipped, half-written ones are discarded and redone.

With `--driver policy` the data is on-policy (DAgger with a safety driver): a learned
policy drives through the real segmenter and instruction encoder, the expert rides along
(`drive:=false`) and labels every frame with its clean control, and `safety_driver`
(sdv_control.intervention) hands the wheel to the expert when the car leaves the route's
lane, would not stop where the expert stops, or stands where it would go. Such an episode
is kept when the destination is reached on the planned lanes without a collision (the
learner's red-light and stop-sign runs are kept, labelled with the expert's stop), and its
episode.json says which driver drove how many frames.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sdv_base.arguments import int_range, parse_range
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_bench.fault_injection import COLLECT_KILL_ONCE, maybe_die
from sdv_data.bag_io import EPISODE_FILE, PARTIAL_DIR, bag_size
from sdv_sim.camera import CameraConfig

REJECTED_DIR = ".rejected"
KIND_SEED_TRIES = 60
STALL_S = 30.0  # wall seconds without a new frame before an episode is given up


@dataclass(frozen=True)
class EpisodePlan:
    name: str
    family: str
    town_seed: int
    episode_seed: int
    weather: str
    npcs: int
    noise: bool
    decisions: int
    behaviour: str = "normal"
    kind: str | None = None  # wanted instruction kind (--kinds): episode seeds are tried upwards


def plan_episodes(
    families: list[str],
    town_seeds: list[int],
    per_family: int,
    seed: int = 0,
    weathers: tuple[str, ...] = ("clear_noon", "cloudy_noon", "wet_noon", "clear_sunset"),
    npc_range: tuple[int, int] = (0, 10),
    noise_fraction: float = 0.2,
    two_step_fraction: float = 0.1,
    kinds: list[str] | None = None,
) -> list[EpisodePlan]:
    """The episode list: a pure function of the arguments (so a resumed run agrees).
    With `kinds`, episode k asks for an instruction of kinds[k % len(kinds)] (a
    collection aimed at the decisions a policy gets wrong: ordinals, skipped junctions,
    two steps)."""
    plans = []
    for fam in families:
        for k in range(per_family):
            fam_i = ("dense", "sparse").index(fam) if fam in ("dense", "sparse") else 9
            rng = np.random.default_rng([0xC011, seed, fam_i, k])
            ts = town_seeds[k % len(town_seeds)]
            ep = seed * 100_000 + k
            kind = kinds[k % len(kinds)] if kinds else None
            weather = weathers[int(rng.integers(len(weathers)))]
            npcs, noise = int(rng.integers(npc_range[0], npc_range[1] + 1)), bool(rng.random() < noise_fraction)
            decisions = 2 if rng.random() < two_step_fraction else 1
            if kind:
                decisions = 2 if kind == "two_step" else 1
            plans.append(EpisodePlan(f"{fam}-t{ts:04d}-e{ep:06d}", fam, ts, ep, weather, npcs, noise, decisions, kind=kind))
    return plans


class CollectionWorker:
    """The node graph of one worker, reused across its episodes."""

    def __init__(
        self,
        out_dir: str,
        domain_id: int,
        width: int = 200,
        height: int = 88,
        storage: str = "mcap",
        max_frames: int = 1200,
        driver: str = "expert",
        checkpoint: str | None = None,
        decision: str = "supervised",
    ):
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from sdv_interfaces.msg import ExpertCommand
        from std_msgs.msg import String

        from sdv_base.ros_graph import EVENTS, INSTRUCTION, ComposedGraph
        from sdv_bench.data.recorder_node import RecorderNode
        from sdv_control.expert_node import ExpertNode
        from sdv_sim import ros_io
        from sdv_sim.sim_node import TownSimNode

        self.out_dir, self.max_frames = out_dir, max_frames
        self.P, self.String, self.ros_io = Parameter, String, ros_io
        self.graph = ComposedGraph(domain_id)
        self.ctx = self.graph.context
        P = Parameter
        learners: list = []
        self.policy, self.safety = None, None
        if driver == "policy":
            from sdv_control.intervention_node import SafetyDriverNode
            from sdv_control.policy.network.checkpoint import peek_config, shipped_checkpoint
            from sdv_control.policy.runtime.policy_node import PolicyNode
            from sdv_language.encoder_node import InstructionEncoderNode
            from sdv_perception.segmenter_node import SegmenterNode

            self.checkpoint = checkpoint or shipped_checkpoint("memory")
            cfg = peek_config(self.checkpoint)
            width, height = int(cfg["width"]), int(cfg["height"])
            self.policy = PolicyNode(
                context=self.ctx,
                cli_args=["--ros-args", "-r", "vehicle/control:=policy/control"],
                parameter_overrides=[
                    P("checkpoint", value=self.checkpoint),
                    P("decision", value=decision),
                    P("input_timeout_s", value=60.0),  # a late segmentation is waited for, not braked on
                ],
            )
            self.safety = SafetyDriverNode(context=self.ctx)
            seg = SegmenterNode(
                context=self.ctx, parameter_overrides=[P("input_width", value=width), P("input_height", value=height)]
            )
            learners = [seg, InstructionEncoderNode(context=self.ctx), self.policy, self.safety]
        self.sim = TownSimNode(
            context=self.ctx,
            parameter_overrides=[
                P("camera_width", value=width),
                P("camera_height", value=height),
                P("sensor_qos", value="reliable"),
                # as the benchmark: a loaded machine waits for the frame's control rather than
                # stepping braked after 1 s, so a bag does not depend on the load
                P("lockstep_timeout_s", value=5.0),
            ],
        )
        self.expert = ExpertNode(context=self.ctx, parameter_overrides=[P("drive", value=driver == "expert")])
        self.recorder = RecorderNode(
            context=self.ctx,
            parameter_overrides=[
                P("output_dir", value=out_dir),
                P("storage", value=storage),
                P("sensor_qos", value="reliable"),
                P("use_sim_time", value=True),
            ],
        )
        self.io = Node("collector", context=self.ctx)
        self.pub_instruction = self.io.create_publisher(String, "instruction/text", INSTRUCTION)
        self.commands: dict[int, str] = {}
        self.io.create_subscription(ExpertCommand, "expert/command", self._on_command, EVENTS)
        for n in (self.sim, self.expert, self.recorder, self.io, *learners):
            self.graph.add(n)
        self.ex = self.graph.executor
        self._towns: dict = {}

    def _on_command(self, msg) -> None:
        self.commands[self.ros_io.stamp_ns(msg.header.stamp)] = msg.command

    def _place(self, plan: EpisodePlan, seed: int, spec: Any) -> None:
        """town_sim's parameters for the episode (taken at the next reset)."""
        P = self.P
        self.sim.set_parameters(
            [
                P("town_family", value=plan.family),
                P("town_seed", value=plan.town_seed),
                P("episode_seed", value=seed),
                P("weather", value=plan.weather),
                P("npc_count", value=plan.npcs),
                P("spawn_lane", value=spec.start.lane),
                P("spawn_s", value=float(spec.start.s)),
                P("max_frames", value=0),
            ]
        )

    def _seed_of_kind(self, plan: EpisodePlan, town: Any, gen: Any) -> int | None:
        """The first episode seed from the planned one up whose instruction is of the
        plan's kind, None when none is within KIND_SEED_TRIES."""
        from sdv_control.episode_instruction import instruct
        from sdv_control.episodes import sample_episode

        for seed in range(plan.episode_seed, plan.episode_seed + KIND_SEED_TRIES):
            try:
                spec, route = sample_episode(town, seed, n_decisions=plan.decisions)
            except ValueError:
                continue
            self._place(plan, seed, spec)
            self.sim.reset_episode()
            ins = instruct(self.sim.env, route, spec, gen, np.random.default_rng([0x1257, seed]))
            if ins.kind == plan.kind:
                return seed
        return None

    def _drive(self, plan: EpisodePlan) -> dict | None:
        """Spin the graph until the expert is done (or max_frames, or its error); a sim that
        stops stepping for STALL_S gives the episode up: that error's result, else None."""
        P = self.P
        # The expert starts the episode when it gets the new sim/town (latched).
        deadline = time.monotonic() + 10.0
        while (
            self.expert._episode_key is None or self.expert._episode_key[2] != self.sim._time_base
        ) and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.01)
        last_frame, last_move = -1, time.monotonic()
        while not self.expert.done and self.sim.obs.frame < self.max_frames and not self.expert.last_error:
            self.ex.spin_once(timeout_sec=0.1)
            if self.sim.obs.frame != last_frame:
                last_frame, last_move = self.sim.obs.frame, time.monotonic()
            elif time.monotonic() - last_move > STALL_S:
                # a worker whose sim stopped stepping waited forever (the cause found
                # with this message was ros_io.stamp_of, now fixed); whatever the next
                # one is, give the episode up with what the graph waited for and go on
                why = (
                    f"stalled: frame {last_frame} did not advance for {STALL_S:.0f} s "
                    f"(town_sim awaiting stamp {self.sim._awaiting}, answered {self.sim._answered}; "
                    f"expert frames pending {len(self.expert._frames)}, episode {self.expert._episode_key})"
                )
                self.sim.set_parameters([P("max_frames", value=max(self.sim.obs.frame, 1))])
                self.recorder.abort()
                return {"name": plan.name, "status": "error", "frames": 0, "why": why}
        return None

    def _meta(self, plan: EpisodePlan, seed: int, spec: Any, route: Any, ins: Any, wall: float) -> tuple[dict, bool]:
        """episode.json of the drive just done, and whether it is clean (reached, no
        collision, the lights and signs obeyed, the planned lanes driven)."""
        c = self.sim.obs.counters
        driven = list(self.expert.route.lanes) if self.expert.route is not None else []
        # a learner's light and sign runs stay in its data, labelled with the expert's stop
        obeyed = self.policy is not None or (c.red_light_runs == 0 and c.stop_sign_runs == 0)
        clean = (
            self.expert.done and c.collisions_vehicle == 0 and c.collisions_static == 0 and obeyed and driven == list(spec.lanes)
        )
        stamps = sorted(self.commands)
        meta = {
            "name": plan.name,
            "plan": asdict(plan) | {"episode_seed_used": seed},
            "town": {"family": plan.family, "seed": plan.town_seed},
            "weather": plan.weather,
            "npcs": plan.npcs,
            "noise": plan.noise,
            "behaviour": plan.behaviour,
            "camera": [self.sim.cam.width, self.sim.cam.height],
            "route": {
                "start": [spec.start.lane, spec.start.s],
                "goal": [spec.goal.lane, spec.goal.s],
                "lanes": list(spec.lanes),
                "skipped": spec.skipped,
                "junction_commands": [j.command.name for j in route.junctions],
                "waypoints": np.round(route.waypoints, 2).tolist(),
                "commands": [c_.name for c_ in route.commands],
            },
            "instruction": {
                "text": ins.text,
                "kind": ins.kind,
                "commands": [c_.name for c_ in ins.commands],
                "junction_indices": list(ins.junction_indices),
                "landmarks": list(ins.landmarks),
                "heldout_wording": ins.heldout_wording,
            },
            "low_level_commands": [self.commands[s] for s in stamps],
            "frames": self.sim.obs.frame + 1,
            "outcome": {
                "reached": self.expert.done,
                "clean": clean,
                "counters": vars(c),
                "driven_lanes": driven,
                "error": self.expert.last_error,
            },
            "wall_s": wall,
        }
        if self.policy is not None and self.safety is not None:
            meta["driver"] = {"kind": "policy", "checkpoint": str(self.checkpoint), **self.safety.rule.summary()}
        return meta, clean

    def _keep(self, plan: EpisodePlan, meta: dict, clean: bool, wall: float) -> dict:
        """A clean drive's bag sealed and kept; any other's aborted, its episode.json kept
        under REJECTED_DIR for the statistics."""
        if clean:
            path = self.recorder.finish(meta)
            return {
                "name": plan.name,
                "status": "ok",
                "frames": meta["frames"],
                "path": str(path),
                "bytes": bag_size(path),
                "wall_s": wall,
            }
        self.recorder.abort()
        rej = Path(self.out_dir) / REJECTED_DIR
        rej.mkdir(parents=True, exist_ok=True)
        with open(rej / f"{plan.name}.json", "w") as f:
            json.dump(meta, f)
        return {"name": plan.name, "status": "rejected", "frames": meta["frames"], "wall_s": wall, "why": meta["outcome"]}

    def run(self, plan: EpisodePlan) -> dict:
        """One episode: its seed (of the plan's kind, if it names one), the expert's route,
        the recorder started, the instruction said, the drive, the bag kept or rejected."""
        from sdv_control.episode_instruction import instruct
        from sdv_control.episodes import sample_episode
        from sdv_language.generator import InstructionGenerator
        from sdv_sim.town_generator import generate_town

        P = self.P
        key = (plan.family, plan.town_seed)
        if key not in self._towns:
            self._towns[key] = generate_town(*key)
        town = self._towns[key]
        gen = InstructionGenerator("train", 0)
        seed = plan.episode_seed
        if plan.kind:
            found = self._seed_of_kind(plan, town, gen)
            if found is None:
                return {
                    "name": plan.name,
                    "status": "rejected",
                    "frames": 0,
                    "wall_s": 0.0,
                    "why": f"no episode seed gives a {plan.kind} instruction within {KIND_SEED_TRIES} tries",
                }
            seed = found
        spec, route = sample_episode(town, seed, n_decisions=plan.decisions)
        self._place(plan, seed, spec)
        self.expert.set_parameters(
            [
                P("destination_lane", value=spec.goal.lane),
                P("destination_s", value=float(spec.goal.s)),
                P("noise", value=plan.noise),
                P("behaviour", value=plan.behaviour),
                P("route_seed", value=seed),
                P("route_lanes", value=list(spec.lanes)),
            ]
        )
        self.commands.clear()
        if self.policy is not None and self.safety is not None:
            self.policy.forget_instruction()  # a new trip: the last episode's words are not in force
            self.safety.reset()
        self.recorder.start(plan.name)
        t0 = time.perf_counter()
        self.sim.reset_episode()
        ins = instruct(self.sim.env, route, spec, gen, np.random.default_rng([0x1257, seed]))
        self.pub_instruction.publish(self.String(data=ins.text))
        stalled = self._drive(plan)
        if stalled is not None:
            return stalled
        # Freeze the sim (no more frames), let the last messages land, then close the bag.
        self.sim.set_parameters([P("max_frames", value=max(self.sim.obs.frame, 1))])
        self.graph.spin_for(0.15)
        wall = time.perf_counter() - t0
        meta, clean = self._meta(plan, seed, spec, route, ins, wall)
        return self._keep(plan, meta, clean, wall)

    def close(self) -> None:
        self.graph.close()


class CollectJob:
    """Collection's work on a Ray actor (ray_backend.Job): a CollectionWorker per actor,
    one episode per item. An actor on another host records into a staging folder and
    sends each finished bag's files back (write_shipped_bag puts them in place)."""

    def make(self, domain: int, kwargs: dict, local: bool) -> CollectionWorker:
        import tempfile

        out = kwargs["out_dir"] if local else tempfile.mkdtemp(prefix="sdv-collect-")
        return CollectionWorker(out, domain, kwargs["width"], kwargs["height"], kwargs["storage"], kwargs["max_frames"])

    def run(self, worker: CollectionWorker, item: dict, local: bool) -> dict:
        plan = EpisodePlan(**item)
        try:
            r = worker.run(plan)
        except Exception as exc:  # noqa: BLE001
            worker.recorder.abort()
            return {"name": plan.name, "status": "error", "frames": 0, "why": repr(exc)}
        if not local:
            # ship what the run left here back to the driver, then forget it
            if r["status"] == "ok":
                bag = Path(r.pop("path"))
                r["files"] = {f.name: f.read_bytes() for f in bag.iterdir() if f.is_file()}
                shutil.rmtree(bag, ignore_errors=True)
            elif r["status"] == "rejected":
                f = Path(worker.out_dir) / REJECTED_DIR / f"{plan.name}.json"
                r["rejected_json"] = f.read_text()
                f.unlink()
        return r

    def close(self, worker: CollectionWorker, local: bool) -> None:
        worker.close()
        if not local:
            shutil.rmtree(worker.out_dir, ignore_errors=True)


def write_shipped_bag(out: Path, r: dict) -> None:
    """A bag an actor on another host sent back: written through .partial/ and renamed
    into place, as the recorder does, so a crash here never leaves a half bag that looks
    whole."""
    if "files" in r:
        part = out / PARTIAL_DIR / r["name"]
        shutil.rmtree(part, ignore_errors=True)
        part.mkdir(parents=True)
        for name, data in r.pop("files").items():
            (part / name).write_bytes(data)
        os.rename(part, out / r["name"])
        r["path"] = str(out / r["name"])
    elif "rejected_json" in r:
        (out / REJECTED_DIR).mkdir(parents=True, exist_ok=True)
        (out / REJECTED_DIR / f"{r['name']}.json").write_text(r.pop("rejected_json"))


def _worker_main(index: int, args: dict, tasks, results) -> None:
    """`tasks`: this worker's own queue (one episode at a time, None to stop); `results`:
    its own pipe to the parent (see main)."""
    from sdv_bench.graph import die_with_parent

    # a killed parent must not leave workers holding their ROS domains (SIGINT is rclpy's)
    die_with_parent(signal.SIGKILL)
    worker = CollectionWorker(
        args["out"],
        args["domain_base"] + index,
        args["width"],
        args["height"],
        args["storage"],
        args["max_frames"],
        args.get("driver", "expert"),
        args.get("checkpoint"),
        args.get("decision", "supervised"),
    )
    try:
        while True:
            item = tasks.get()
            if item is None:
                break
            plan = EpisodePlan(**item)
            maybe_die(plan.name, COLLECT_KILL_ONCE)
            try:
                results.send(worker.run(plan))
            except OSError as exc:
                worker.recorder.abort()
                results.send({"name": plan.name, "status": "error", "frames": 0, "why": f"disk: {exc}"})
                break
            except Exception as exc:  # noqa: BLE001 - report and go on with the next episode
                worker.recorder.abort()
                results.send({"name": plan.name, "status": "error", "frames": 0, "why": repr(exc)})
    finally:
        worker.close()


def existing(out: Path) -> set[str]:
    """Names of complete bags and rejected episodes; half-written bags are removed."""
    done: set[str] = set()
    if not out.exists():
        return done
    shutil.rmtree(out / PARTIAL_DIR, ignore_errors=True)
    for p in out.iterdir():
        if p.is_dir() and (p / EPISODE_FILE).exists():
            done.add(p.name)
    rej = out / REJECTED_DIR
    if rej.exists():
        done |= {p.stem for p in rej.glob("*.json")}
    return done


@one_line_errors("sdv-collect")
def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sdv-collect", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--out", default="bags/collection", help="folder that receives one bag per episode")
    ap.add_argument("--families", nargs="+", default=["dense", "sparse"], help="town families")
    ap.add_argument("--town-seeds", type=int_range, default="0-9", help="training towns, e.g. 0-9")
    ap.add_argument("--episodes-per-family", type=int, default=10, help="episodes planned per family")
    ap.add_argument("--seed", type=int, default=0, help="seed of the episode list")
    ap.add_argument("--workers", type=int, default=1, help="worker processes, each with its own ROS domain")
    ap.add_argument(
        "--noise-fraction", type=float, default=0.2, help="share of episodes with steering noise injected (the labels stay clean)"
    )
    ap.add_argument("--two-step-fraction", type=float, default=0.1, help="share of episodes with two instructed decisions")
    ap.add_argument(
        "--kinds",
        nargs="+",
        default=None,
        choices=("simple", "building", "skip", "ordinal", "two_step"),
        help="ask each episode for an instruction of these kinds in turn (seeds tried upwards)",
    )
    ap.add_argument("--npcs", type=int_range, default="0-10", help="NPC count range")
    ap.add_argument("--weathers", nargs="+", default=None, help="default: the training weathers")
    ap.add_argument(
        "--driver",
        choices=("expert", "policy"),
        default="expert",
        help="expert: demonstrations; policy: on-policy data (the policy drives, the expert labels and takes over)",
    )
    ap.add_argument("--checkpoint", help="with --driver policy: the policy checkpoint (default: the shipped memory policy)")
    ap.add_argument(
        "--decision",
        default="supervised",
        choices=("network", "counted", "supervised"),
        help="with --driver policy: the memory policy's decision mode",
    )
    ap.add_argument("--width", type=int, default=200, help="camera width, pixels")
    ap.add_argument("--height", type=int, default=88, help="camera height, pixels")
    ap.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"), help="bag storage format")
    ap.add_argument("--max-frames", type=int, default=1200, help="give an episode up after this many frames")
    ap.add_argument("--disk-budget-gb", type=float, default=20.0, help="stop when the output folder reaches this size")
    ap.add_argument(
        "--domain-base",
        type=int,
        default=int(os.environ.get("ROS_DOMAIN_ID", "60")),
        help="first ROS domain of the workers (default: $ROS_DOMAIN_ID, else 60)",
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
        "--shared-fs",
        action="store_true",
        help="with --backend ray: --out is on a filesystem every Ray node sees; workers write there",
    )
    return ap


def _plans(a: argparse.Namespace) -> list[EpisodePlan]:
    """The episode list the arguments ask for; a bad argument raises ValueError (one line)."""
    from sdv_sim.town_generator import FAMILIES
    from sdv_sim.weather import PRESETS, TRAIN_WEATHERS

    if not a.disk_budget_gb > 0:
        raise ValueError(f"--disk-budget-gb must be positive, got {a.disk_budget_gb}")
    if a.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {a.workers}")
    CameraConfig(width=a.width, height=a.height)  # refused here, not inside every worker's town_sim
    if a.driver != "policy" and a.checkpoint:
        raise ValueError("--checkpoint is for --driver policy")
    if a.driver == "policy" and a.backend == "ray":
        raise ValueError("--driver policy runs on the local backend only")
    if a.backend != "ray" and (a.address or a.shared_fs):
        raise ValueError("--address and --shared-fs are for --backend ray")
    for f in a.families:
        if f not in FAMILIES:
            raise ValueError(f"unknown town family {f!r}; choose one of {', '.join(FAMILIES)}")
    weathers = tuple(a.weathers or TRAIN_WEATHERS)
    for w in weathers:
        if w not in PRESETS:
            raise ValueError(f"unknown weather {w!r}; choose one of {', '.join(PRESETS)}")
    npc = parse_range(a.npcs)
    plans = plan_episodes(
        a.families,
        parse_range(a.town_seeds),
        a.episodes_per_family,
        a.seed,
        weathers,
        (min(npc), max(npc)),
        a.noise_fraction,
        a.two_step_fraction,
        a.kinds,
    )
    return plans


class _LocalPool:
    """The process pool: each worker has its own task queue and answers on its own pipe, as
    sdv-benchmark's do (a worker killed inside a put or get on a queue shared by all left
    that queue's lock taken for ever, and every other worker blocked on it). A worker that
    dies has its episode reported as an error (redone on resume) and is replaced, up to 10
    times; the disk budget is checked during episodes too."""

    def __init__(self, a: argparse.Namespace, todo: list[EpisodePlan], out: Path):
        self.a, self.todo, self.out = a, todo, out
        self.ctx = mp.get_context("spawn")
        self.pending = [asdict(p) for p in todo]
        self.args = {
            "out": str(out),
            "domain_base": a.domain_base,
            "width": a.width,
            "height": a.height,
            "storage": a.storage,
            "max_frames": a.max_frames,
            "driver": a.driver,
            "checkpoint": a.checkpoint,
            "decision": a.decision,
        }
        self.procs: dict[int, Any] = {}
        self.queues: dict[int, Any] = {}
        self.conns: dict[int, Any] = {}
        self.holding: dict[int, dict] = {}
        self.stopped: set[int] = set()  # workers that stopped on a disk error
        self.restarts = 0
        self.counts = {"frames": 0, "ok": 0, "rejected": 0, "errors": 0, "ok_frames": 0, "bytes": 0}

    def start(self, i: int) -> None:
        self.queues[i] = self.ctx.Queue()
        self.conns[i], send = self.ctx.Pipe(duplex=False)
        self.procs[i] = self.ctx.Process(target=_worker_main, args=(i, self.args, self.queues[i], send), daemon=True)
        self.procs[i].start()
        send.close()

    def feed(self, i: int) -> None:
        if self.pending and i not in self.stopped:
            self.holding[i] = self.pending.pop(0)
            self.queues[i].put(self.holding[i])
        else:
            self.queues[i].put(None)

    def died(self, i: int) -> dict:
        """The episode a dead worker held, reported as an error; a new worker takes its place."""
        plan = self.holding.pop(i)
        self.restarts += 1
        if i in self.conns:
            self.conns.pop(i).close()
        if self.restarts <= 10:
            self.start(i)
            self.feed(i)
        return {"name": plan["name"], "status": "error", "frames": 0, "why": "the worker died; redone on resume"}

    def receive(self, i: int) -> dict | None:
        try:
            r = self.conns[i].recv()
        except (EOFError, OSError):
            self.conns.pop(i).close()  # the worker is gone: the liveness check
            return None
        self.holding.pop(i, None)
        if str(r.get("why", "")).startswith("disk:"):
            self.stopped.add(i)  # that worker has stopped
        else:
            self.feed(i)
        return r

    def results(self, ready: list) -> list[dict]:
        """What the ready workers said, and an error for each that died holding an episode."""
        got = [r for i in [k for k, c in self.conns.items() if c in ready] if (r := self.receive(i)) is not None]
        for i, p in list(self.procs.items()):
            if not p.is_alive() and i in self.holding:
                while i in self.conns and i in self.holding and self.conns[i].poll():  # what it said before dying
                    if (r := self.receive(i)) is not None:
                        got.append(r)
                if i in self.holding:
                    got.append(self.died(i))
        return got

    def count(self, r: dict, bar: Any, t0: float) -> None:
        from tqdm import tqdm

        c = self.counts
        c["frames"] += r["frames"]
        if r["status"] == "ok":
            c["ok"] += 1
            c["bytes"] += r["bytes"]
            c["ok_frames"] += r["frames"]
        elif r["status"] == "rejected":
            c["rejected"] += 1
        else:
            c["errors"] += 1
            tqdm.write(f"episode {r['name']} failed: {r['why']}")
        bar.update(1)
        el = time.perf_counter() - t0
        bar.set_postfix(fps=f"{c['frames'] / el:.0f}", ok=c["ok"], rejected=c["rejected"], MB=f"{c['bytes'] / 1e6:.0f}")

    def run(self) -> dict:
        """Every episode of the list, or until the disk budget, a Ctrl-C or every worker
        gone: the summary sdv-collect prints."""
        from multiprocessing.connection import wait

        from tqdm import tqdm

        a, out = self.a, self.out
        for i in range(a.workers):
            self.start(i)
            self.feed(i)
        t0 = time.perf_counter()
        budget = a.disk_budget_gb * 1e9
        bar = tqdm(total=len(self.todo), unit="ep", desc="collect")
        finished = 0
        stop_reason = None
        last_size_check = time.monotonic()
        try:
            while finished < len(self.todo) and not stop_reason:
                got = self.results(wait(list(self.conns.values()), timeout=1.0))
                if not got:
                    if not any(p.is_alive() for p in self.procs.values()):
                        if any(i in self.holding for i in self.procs):
                            continue  # one died holding an episode after the check: the next pass replaces it
                        stop_reason = "all workers exited"
                        break
                    # The budget holds during an episode too: a long one is stopped (its
                    # half-written bag is redone on resume) rather than overrunning the disk.
                    if time.monotonic() - last_size_check > 5.0:
                        last_size_check = time.monotonic()
                        if bag_size(out) > budget:
                            stop_reason = f"disk budget of {a.disk_budget_gb} GB reached"
                            break
                    continue
                for r in got:
                    finished += 1
                    self.count(r, bar, t0)
                if bag_size(out) > budget:
                    stop_reason = f"disk budget of {a.disk_budget_gb} GB reached"
                    break
        except KeyboardInterrupt:
            stop_reason = "interrupted"
        finally:
            bar.close()
            for proc in self.procs.values():
                if stop_reason:
                    proc.terminate()
                proc.join(timeout=10)
                if proc.is_alive():
                    proc.terminate()
            for c in self.conns.values():
                c.close()
        el = time.perf_counter() - t0
        c = self.counts
        return {
            "episodes_ok": c["ok"],
            "rejected": c["rejected"],
            "errors": c["errors"],
            "frames": c["frames"],
            "wall_s": round(el, 1),
            "frames_per_s": round(c["frames"] / el, 1) if el else 0.0,
            "bytes_per_frame": round(c["bytes"] / c["ok_frames"]) if c["ok_frames"] else None,
            "bag_bytes": c["bytes"],
            "workers": a.workers,
            "stopped": stop_reason,
        }


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        plans = _plans(a)
    except ValueError as exc:
        print(f"sdv-collect: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    done = existing(out)
    todo = [p for p in plans if p.name not in done]
    print(
        f"{len(plans)} episodes planned, {len(plans) - len(todo)} already done, {len(todo)} to collect "
        f"with {a.workers} worker(s) into {out}"
    )
    if not todo:
        return 0
    if bag_size(out) > a.disk_budget_gb * 1e9:
        print(json.dumps({"episodes_ok": 0, "stopped": f"disk budget of {a.disk_budget_gb} GB reached before starting"}))
        return 0
    if a.backend == "ray":
        return _collect_ray(a, todo, out)
    summary = _LocalPool(a, todo, out).run()
    print(json.dumps(summary))
    stop_reason = summary["stopped"]
    return 0 if not stop_reason or stop_reason.startswith("disk") else 1


def _collect_ray(a, todo: list, out: Path) -> int:
    """The same collection through Ray (sdv_bench.ray_backend): one actor per worker,
    each with its own graph and ROS domain; the summary line is the process pool's."""
    from tqdm import tqdm

    from sdv_bench import ray_backend

    counts = {"ok": 0, "rejected": 0, "errors": 0, "frames": 0, "ok_frames": 0, "bytes": 0}
    t0 = time.perf_counter()
    budget = a.disk_budget_gb * 1e9

    class Budget(Exception):
        pass

    def handle(r: dict) -> None:
        write_shipped_bag(out, r)
        counts["frames"] += r["frames"]
        if r["status"] == "ok":
            counts["ok"] += 1
            counts["ok_frames"] += r["frames"]
            counts["bytes"] += r.get("bytes") or bag_size(Path(r["path"]))
        elif r["status"] == "rejected":
            counts["rejected"] += 1
        else:
            counts["errors"] += 1
            tqdm.write(f"episode {r['name']} failed: {r['why']}")
        bar.update(1)
        el = time.perf_counter() - t0
        bar.set_postfix(fps=f"{counts['frames'] / el:.0f}", ok=counts["ok"], rejected=counts["rejected"])
        if bag_size(out) > budget:
            raise Budget(f"disk budget of {a.disk_budget_gb} GB reached")

    kwargs = {
        "out_dir": str(out.resolve()),
        "width": a.width,
        "height": a.height,
        "storage": a.storage,
        "max_frames": a.max_frames,
    }
    try:
        ray_backend.start(a.address, a.workers)
    except RuntimeError as exc:
        print(f"sdv-collect: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=len(todo), unit="ep", desc="collect (ray)")
    stop_reason, where = None, []
    try:
        where = ray_backend.run(
            CollectJob(),
            [asdict(p) for p in todo],
            kwargs,
            a.workers,
            a.domain_base,
            a.address,
            a.shared_fs,
            handle,
            lambda item: tqdm.write(f"a Ray worker died during {item['name']}; redoing it"),
        )
    except Budget as exc:
        stop_reason = str(exc)
    except KeyboardInterrupt:
        stop_reason = "interrupted"
    except RuntimeError as exc:
        stop_reason = str(exc)
    finally:
        bar.close()
    el = time.perf_counter() - t0
    summary = {
        "episodes_ok": counts["ok"],
        "rejected": counts["rejected"],
        "errors": counts["errors"],
        "frames": counts["frames"],
        "wall_s": round(el, 1),
        "frames_per_s": round(counts["frames"] / el, 1) if el else 0.0,
        "bytes_per_frame": round(counts["bytes"] / counts["ok_frames"]) if counts["ok_frames"] else None,
        "bag_bytes": counts["bytes"],
        "workers": a.workers,
        "backend": "ray",
        "ray_workers": where,
        "stopped": stop_reason,
    }
    print(json.dumps(summary))
    return 0 if not stop_reason or stop_reason.startswith("disk") else 1


if __name__ == "__main__":
    raise SystemExit(main())
