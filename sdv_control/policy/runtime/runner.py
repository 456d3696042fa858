"""The policy as a function of one frame: what the `policy` node, the in-process closed
loop and the inference benchmark all call, so they cannot drift apart.

Every input is checked before the network sees it; a frame that fails a check gets a
full brake and a reason, never an exception (the node logs the reason and keeps serving).
"""

from __future__ import annotations

import math
from collections import deque
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from sdv_control.policy.network.checkpoint import MAIN_DRIVER, load
from sdv_control.policy.network.inputs import from_numpy, goal_features
from sdv_control.policy.network.model import COMMAND_CLASSES, COMMAND_IDS, LIGHT_STATES, SPEED_LIMITS, agent_name
from sdv_control.policy.rules.combine import BRAKE_TO_STOP_FROM, Pedals, obey
from sdv_control.policy.rules.evidence import Evidence, Verdict
from sdv_control.policy.rules.progress import BEND_TURN_MAX_DEG, ProgressTracker
from sdv_control.policy.rules.supervisor import InstructionSupervisor, Supervision
from sdv_control.policy.runtime.config import (
    DECISION_MODES,
    DEFAULT_DECISION,
    LANDMARK_CHECKPOINT,
    RULE_MODES,
    STOP_CHECKPOINT,
    RunnerConfig,
)
from sdv_control.policy.runtime.frame import DEPTH, GROUND_TRUTH, GUIDANCE, TEXT, Frame
from sdv_control.policy.runtime.profile import StageProfile
from sdv_sim.dynamics import VehicleParams

__all__ = [
    "BRAKE_TO_STOP_FROM",
    "DECISION_MODES",
    "DEFAULT_DECISION",
    "LANDMARK_CHECKPOINT",
    "STOP_CHECKPOINT",
    "PolicyOutput",
    "PolicyRunner",
    "ModelV1Runner",
    "RunnerConfig",
    "braking",
    "make_runner",
    "pedals_for",
]

BRAKE = (0.0, 0.0, 1.0)
BRAKE_DEADBAND = 0.1  # predicted brake below this is released (a regressor never says exactly 0)
CAR = VehicleParams()
_NO_PROFILE = nullcontext()  # reusable: a frame without a profile times nothing

HELD_FROM_DEG = 5.0  # a turn branch driven this far into its turn is finished with (PolicyRunner._turn_under_way)


def pedals_for(target: float, v: float, horizon_s: float, vp: VehicleParams = CAR) -> tuple[float, float]:
    """Throttle and brake that change the speed from v to `target` over `horizon_s`, through
    the car's engine, brake and resistance figures (the expert's feedforward, without its
    route knowledge). Standing still with a target near zero holds the brake."""
    if target < 0.3 and v < 0.3:
        return 0.0, 0.6
    a_des = max(-7.0, min(2.5, (target - v) / horizon_s))
    resist = vp.rolling + vp.drag * v * v
    if a_des + resist >= 0.0:
        authority = vp.max_accel * max(0.05, 1.0 - v / vp.top_speed)
        return max(0.0, min(0.85, (a_des + resist) / authority)), 0.0
    return 0.0, max(0.0, min(1.0, -(a_des + resist) / vp.max_brake))


def frame_problem(rgb: Any, seg7: Any, speed: Any, want: tuple[int, int]) -> tuple[float, str | None]:
    """(speed as float, None) when a frame's camera, segmentation and speed can be used,
    else (nan, why not): the checks every runner makes before its network sees a frame."""
    if rgb is None or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        return math.nan, f"camera image must be (H, W, 3) uint8, got {getattr(rgb, 'shape', None)}"
    if rgb.shape[:2] != want:
        return math.nan, f"camera image is {rgb.shape[1]}x{rgb.shape[0]}, this policy takes {want[1]}x{want[0]}"
    if seg7 is None or seg7.shape != want:
        return math.nan, f"segmentation is {getattr(seg7, 'shape', None)}, expected {want}"
    try:
        speed = float(speed)
    except (TypeError, ValueError):
        return math.nan, f"speed {speed!r} is not a number"
    if not math.isfinite(speed):
        return math.nan, "speed is NaN or infinite"
    if abs(speed) > MAX_SPEED_MPS:
        # a finite but absurd odometry (3e38 m/s, found by fuzzing) made the network's
        # control NaN; no car here goes faster than this
        return math.nan, f"speed {speed:.3g} m/s is beyond +-{MAX_SPEED_MPS:g} m/s"
    return speed, None


MAX_SPEED_MPS = 100.0


def finite_or_braking(out: PolicyOutput) -> PolicyOutput:
    """The network's answer, or braking when its control is not finite: whatever the
    inputs, the car is never sent a NaN."""
    if all(math.isfinite(v) for v in (out.steer, out.throttle, out.brake)):
        return out
    return braking("the network's control is NaN or infinite")


# the evidence a building step's junction needs when the reader reads the whole road: the
# card's threshold (0.4) is for one approach; over a whole road's frames the best window
# passes it more often where the building is not there. Validation towns, policy driving
# (36 episodes): named buildings found 31 of 31 at 0.4 and at 0.7, junctions before them
# taken for the place 3 of 14 at 0.4, 1 at 0.7
WHOLE_ROAD_THRESHOLD = 0.7
JUNCTION_NEAR_P = 0.3  # the command head's probability of a junction command from which the reader's evidence counts


@dataclass
class PolicyOutput:
    steer: float
    throttle: float
    brake: float
    ok: bool = True
    reason: str = ""
    command: str = ""
    command_probs: dict[str, float] = field(default_factory=dict)
    light_present: float = 0.0
    light_state: str = ""
    light_probs: dict[str, float] = field(default_factory=dict)
    light_distance_m: float | None = None  # the lamp reader's distance to the light (lamp policies)
    limit_present: float = 0.0
    limit_kmh: int = 0
    speed: float = 0.0
    target_speed: float = 0.0
    progress: dict = field(default_factory=dict)  # the memory policy's progress (ProgressTracker.summary)
    stopped: str = ""  # why the supervisor holds the car (supervisor.py), "" while it drives
    verdicts: tuple[Verdict, ...] = ()  # every rule's say on this frame (rules/evidence.py)
    governing: str = ""  # the rule that set the pedals (or "supervisor"); "" where the network's stand
    notice: str = ""  # what the operator should be told, on the frame it is first known

    @property
    def control(self) -> tuple[float, float, float]:
        return self.steer, self.throttle, self.brake

    def acting(self, rule: str) -> Verdict | None:
        """The verdict of `rule` on this frame while it acts on something, else None."""
        return next((v for v in self.verdicts if v.rule == rule and v.acting), None)

    def _distance(self, rule: str) -> float | None:
        v = self.acting(rule)
        return v.distance_m if v is not None else None

    @property
    def stop_sign_m(self) -> float | None:
        """To a stop sign the car is stopping for (rules/stop_sign.py)."""
        return self._distance("stop_sign")

    @property
    def red_light_m(self) -> float | None:
        """To the stop line of a red the car is stopping for (rules/red_light.py)."""
        return self._distance("red_light")

    @property
    def vehicle_ahead_m(self) -> float | None:
        """To a vehicle in the car's path it keeps clear of (rules/vehicle_ahead.py)."""
        return self._distance("vehicle_ahead")

    @property
    def lane_clearance_m(self) -> float | None:
        """Side to the outside line while a turn's exit is guarded (rules/lane_guard.py)."""
        return self._distance("lane_guard")

    @property
    def steer_added(self) -> float:
        """Steering the lane guard added on this frame."""
        return next((v.steer_added for v in self.verdicts if v.rule == "lane_guard"), 0.0)


def braking(reason: str) -> PolicyOutput:
    return PolicyOutput(*BRAKE, ok=False, reason=reason)


@dataclass
class Branch:
    """How this frame's branch was decided: the command head's own choice, the branch the
    count (or a stop, or a junction that is not the place) chose instead, if any, and the
    supervisor's say."""

    network_choice: int
    counted: str | None
    supervision: Supervision | None
    landmark_seen: float | None
    junction_command_p: float

    @property
    def driven(self) -> str:
        return self.counted if self.counted is not None else COMMAND_CLASSES[self.network_choice]

    @property
    def stop(self) -> bool:
        return self.supervision is not None and self.supervision.stop


class PolicyRunner:
    def __init__(self, config: RunnerConfig | str = MAIN_DRIVER, threads: int | None = None, **kw: Any):
        """`config`: the RunnerConfig (runtime/config.py), or a checkpoint path with
        RunnerConfig.build's keywords. `decision` (memory policy): `network`, the command
        head picks the branch; `counted`, where the instruction's step in force is counted
        ("the second junction", "the third right"), the branch at each junction is the
        one the count says (progress.counted_decision over the junctions the network's own
        junction head has counted), and the command head decides the rest (lane
        following, stopping, steps named by a building); `supervised`, counted, and the
        car stops and says why rather than guess when the instruction is done, asks for a
        turn the junction does not offer or names a place that does not come
        (supervisor.py), and an instruction arriving inside a junction applies from its
        exit (the turn under way is finished); `landmarks` (the default), supervised, and
        a step named by a building is decided like a counted one, by the landmark reader
        (readers/landmark.py), which reads the whole road to each junction: its direction
        at the junction where the reader has seen the named building, STRAIGHT before. In
        every mode but `network` a turn once begun is finished with the branch that began
        it. Under supervised and landmark decisions the rules of the road (rules/) have
        their say on every frame: the stop sign, the red light (policies with the lamp
        reader), the vehicle ahead (off by default), the lane guard on a turn's exit."""
        if isinstance(config, str):
            config = RunnerConfig.build(config, threads=threads, **kw)
        elif kw or threads is not None:
            raise TypeError("PolicyRunner(config): give a RunnerConfig or a checkpoint with keywords, not both")
        self.config = config
        self.decision = config.decision
        self.longitudinal = config.longitudinal
        if config.threads:
            torch.set_num_threads(config.threads)
        self.path = config.checkpoint
        self.model, self.info = load(config.checkpoint, agent=config.agent)
        self.model = self.model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        cfg = self.model.cfg
        self.agent = agent_name(cfg)
        self.conditioning = cfg.conditioning
        self.needs_guidance = cfg.conditioning in ("goal", "command")
        self.needs = frozenset({GUIDANCE} if self.needs_guidance else ())
        self.height, self.width = cfg.height, cfg.width
        self.uses_language = self.model.uses_language
        self.encoder_identity: str | None = self.info.get("encoder_identity")
        self.embed_dim = cfg.embed_dim
        self.memory = cfg.conditioning == "memory"
        self.tracker = ProgressTracker()
        self._instruction_key: object = None
        # the instruction's plan is read from its text (by the network, or by the counted decision)
        self.needs_text = self.memory and (cfg.plan_dim > 0 or self.decision != "network")
        supervised = self.memory and self.decision in RULE_MODES
        self.supervisor = InstructionSupervisor() if supervised else None
        self.landmarks = None
        if self.memory and self.decision == "landmarks":
            from sdv_control.policy.readers.landmark import LandmarkEvidence
            from sdv_control.policy.readers.landmark import load as load_landmarks

            self.landmarks, extra = load_landmarks(config.landmark_checkpoint)
            self.landmarks.freeze()
            self.landmark_threshold = float(extra.get("threshold", 0.5))
            self.evidence = LandmarkEvidence()
            self.read_whole_road = True  # False: the reader reads only the approach (as before)
        self.rules = self._make_rules(config.rules_for(self.memory, bool(cfg.lamp)))
        self.stop_seen = 0.0  # the stop-sign reader's P(stop sign ahead) on the latest frame
        self.profile: StageProfile | None = None  # attach one to time each stage (runtime/profile.py)
        self._evidence_at = -1  # the junction index the evidence is about
        self._offered: deque[np.ndarray] = deque(maxlen=5)  # the reader's turns offered, last approach frames
        self._in_force: tuple[np.ndarray | None, str | None] | None = None  # (embedding, text) of _instruction_key
        self._deferred: object = None
        self._latched: tuple[int, str] | None = None  # (junction index, the counted branch) once inside
        self._avoided: tuple[int, str] | None = None  # (junction index, its branch) where a building step's turn is missing
        self._driven = ""  # the branch driven on the last frame
        from sdv_language.plan import PLAN_DIM

        self._plan = np.zeros(PLAN_DIM, np.float32)  # the instruction's plan, read from _plan_text
        self._plan_text: str | None = None

    def _stage(self, name: str) -> AbstractContextManager[None]:
        return self.profile.stage(name) if self.profile is not None else _NO_PROFILE

    def _make_rules(self, names: tuple[str, ...]) -> dict[str, Any]:
        """The rules by name, in the order they judge a frame: the steering rule first (the
        speed rules read the steering it leaves), then the stop sign, the red light and
        the vehicle ahead."""
        rules: dict[str, Any] = {}
        if "lane_guard" in names:
            from sdv_control.policy.rules.lane_guard import LaneExitGuard

            rules["lane_guard"] = LaneExitGuard(self.width, self.height)
        self.stop_reader = None
        if "stop_sign" in names:
            from sdv_control.policy.readers.stop_sign import load as load_stop
            from sdv_control.policy.rules.stop_sign import StopSignRule

            reader = load_stop(self.config.stop_checkpoint)[0].freeze()
            self.stop_reader = reader.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
            rules["stop_sign"] = StopSignRule()
        if "red_light" in names:
            from sdv_control.policy.rules.red_light import RedLightRule

            rules["red_light"] = RedLightRule()
        if "vehicle_ahead" in names:
            from sdv_control.policy.rules.vehicle_ahead import VehicleAheadRule

            rules["vehicle_ahead"] = VehicleAheadRule(self.width, self.height)
        return rules

    def new_trip(self) -> None:
        """A new trip (the car was put somewhere else): nothing of the last one is carried
        over, not its progress, not an instruction it was finishing. Found by the 60-episode
        set: the progress tracker still 'inside' the previous episode's last junction made
        the supervised policy defer the new instruction and drive the old one."""
        self._begin(None)
        self.tracker.forget_heading()
        self.tracker.last_p = 0.0
        self._in_force = None
        for rule in self.rules.values():
            rule.reset()

    def _begin(self, key: object) -> None:
        """Instruction `key` is in force from this frame: its progress starts from nothing."""
        self.tracker.reset()
        self._instruction_key, self._deferred, self._latched, self._avoided = key, None, None, None
        self._evidence_at = -1
        self._offered.clear()
        if self.supervisor is not None:
            self.supervisor.reset()

    def check_embedding(self, embedding: np.ndarray | None, identity: str | None) -> str | None:
        """None when the embedding may be used, else why not."""
        if not self.uses_language:
            return None
        if embedding is None:
            return "no instruction yet"
        if identity is not None and self.encoder_identity and identity != self.encoder_identity:
            return f"embedding from encoder {identity}, this policy was trained with encoder {self.encoder_identity}"
        if embedding.shape != (self.embed_dim,):
            return f"embedding of length {embedding.size}, expected {self.embed_dim}"
        if not np.all(np.isfinite(embedding)):
            return "embedding holds NaN or infinite values"
        return None

    def condition(self, embedding: np.ndarray | None, guidance: dict | None) -> tuple[Any, str | None]:
        """(the network's condition input, None) or (None, why it cannot be made)."""
        if self.conditioning == "language":
            return torch.from_numpy(np.asarray(embedding, np.float32))[None], None
        if self.memory:
            feats = self.tracker.features()
            if self.model.cfg.plan_dim:
                feats = np.concatenate([feats, self._plan])
            return (
                torch.from_numpy(np.asarray(embedding, np.float32))[None],
                torch.from_numpy(np.asarray(feats, np.float32))[None],
                None,
            ), None
        if self.conditioning == "none":
            return None, None
        if guidance is None:
            return None, "no route guidance yet"
        try:
            if self.conditioning == "command":
                cid = int(guidance["command_id"])
                idx = COMMAND_IDS.index(cid) if cid in COMMAND_IDS else 0
                return torch.tensor([idx]), None
            f, left = float(guidance["goal_forward"]), float(guidance["goal_left"])
        except (KeyError, TypeError, ValueError) as exc:
            return None, f"route guidance unusable: {exc!r}"
        if not (math.isfinite(f) and math.isfinite(left)):
            return None, "route guidance holds NaN or infinite values"
        return torch.from_numpy(goal_features(f, left))[None], None

    def _counted(self, network_choice: int) -> str | None:
        """The counted branch for the junction ahead, or None (the command head's choice
        stands): only where the network itself says a junction is near (its command is a
        turn or straight), latched once the car is inside that junction; LANE_FOLLOW
        through a bend (ProgressTracker.in_bend) and where the command head says STOP (the
        goal) while a step of the plan is still to come."""
        from sdv_control.policy.rules.progress import counted_decision

        held = self._turn_under_way()
        if held is not None:
            return held
        bend = self.tracker.bend_branch
        if self.tracker.in_bend:
            # the road's bend: not the plan's turn (the command head's flickers to the
            # instruction's LEFT inside a right bend, counted as the plan's turn, steered
            # the car off the road, kinds suite), but the way the road bends
            return bend or "LANE_FOLLOW"
        if bend is not None:
            return bend  # a bend the in-junction head did not see: no junction near, the car turns
        inside = self.tracker.inside
        if COMMAND_CLASSES[network_choice] == "STOP" and self._step_in_force() is not None:
            # the route's goal lies past the instruction's last junction, and the count says
            # it is still ahead: the command head's STOP 26 m before the third junction of
            # "drive straight at the third intersection" left a car standing (kinds suite)
            return "LANE_FOLLOW"
        if COMMAND_CLASSES[network_choice] not in ("LEFT", "RIGHT", "STRAIGHT") and not inside:
            return None
        index = len(self.tracker.passed)
        if self._latched is not None and self._latched[0] == index:
            return self._latched[1]
        left, right = self.tracker.sides_now()
        here = self._landmark_verdict()
        choice = counted_decision(self._plan, self.tracker.passed, left, right, here)
        if choice is not None and inside:
            self._latched = (index, choice)
        return choice

    def _turn_under_way(self) -> str | None:
        """The turn branch the car drove last frame while it is still turning that way
        (HELD_FROM_DEG to 82 degrees from its last steady heading), else None: a turn once begun is
        finished with the branch that began it. The sources of a branch take turns at a
        junction's threshold (the command head's junction probability hovers about 0.5,
        so frames alternate between the landmark verdict's STRAIGHT, the bend rule's turn
        and the command head's LANE_FOLLOW) and a car that had turned 40 degrees left was
        sent straight on, off the road into a sign (thesis t0011); a car pulling away
        from a red light into its left turn, never counted inside the junction, got the
        command head's LANE_FOLLOW halfway round and hit the traffic light across it
        (t0052). Held from 5 degrees, not from the bend rule's 12: in wrong `t1186` the
        landmark reader's T (a crossroads whose way on was out of view) began a right
        turn that its verdict took back 10.5 degrees in, and the car, sent straight on
        14 degrees askew, left the road at the exit; held, it finishes the turn."""
        turned = self.tracker.turned
        if self._driven not in ("LEFT", "RIGHT") or turned is None:
            return None
        into = turned if self._driven == "LEFT" else -turned
        return self._driven if HELD_FROM_DEG < into < BEND_TURN_MAX_DEG else None

    def _not_the_place(self, avoid: str, command_logits: torch.Tensor) -> str | None:
        """The branch through a junction that lacks the turn a building step asked for
        (Supervision.avoid): the command head's best choice among the others, held until
        the car has passed that junction (inside it the supervisor no longer looks, and
        the command head would swing back to the missing turn)."""
        index = len(self.tracker.passed)
        near = COMMAND_CLASSES[int(command_logits.argmax())] in ("LEFT", "RIGHT", "STRAIGHT") or self.tracker.inside
        if self._avoided is not None and self._avoided[0] == index and near:
            return self._avoided[1]
        self._avoided = None  # passed, or no junction after all (the command head back on the lane)
        if not avoid:
            return None
        probs = torch.softmax(command_logits, 0).clone()
        for c in (avoid, "STOP"):
            probs[COMMAND_CLASSES.index(c)] = -1.0
        branch = COMMAND_CLASSES[int(probs.argmax())]
        self._avoided = (index, branch)
        return branch

    def _step_in_force(self) -> tuple[int, dict] | None:
        """(index, step) of the plan's step in force, None when every step is done or the
        count cannot tell."""
        from sdv_control.policy.rules.progress import plan_steps, steps_done

        steps = plan_steps(self._plan)
        got = steps_done(self._plan, self.tracker.passed)
        if got is None or got[0] >= len(steps):
            return None
        return got[0], steps[got[0]]

    def _named_building(self) -> str | None:
        """The description the step in force names, when it is a building step."""
        from sdv_control.policy.readers.landmark import parse_description
        from sdv_language.plan import split_steps

        now = self._step_in_force()
        if now is None or not now[1]["building"] or not self._plan_text:
            return None
        words = split_steps(self._plan_text)
        return parse_description(words[now[0]]) if now[0] < len(words) else None

    def _read_landmark(self, x: torch.Tensor, p: dict) -> float | None:
        """One frame of the landmark reader outside junctions: for a step named by a
        building, on every frame of the road to the junction ahead, the evidence so far
        that the building stands at that junction (returned; None: no building step); on
        the approach (the command head near a junction command) also the turns the
        junction offers. A junction passed starts both again.

        The whole road, not only the approach: an instruction's landmark is chosen as
        seen 15 m before its junction (sdv_language.landmarks.VIEW_DISTANCE_M), and a
        building on the junction's corner leaves the 200x88 frame as the car comes
        nearer. Read from the command head's first junction frames only, the named
        building's evidence passed 0.4 at 38 of 53 named junctions (policy driving,
        validation towns); read from the previous junction on, at all but one, with no
        more false ones at the junctions before it (docs/experiments/ (the policy's logs), "Reading the whole
        road")."""
        if self.landmarks is None:
            return None
        name = self._named_building()
        index = len(self.tracker.passed)
        if index != self._evidence_at:
            self.evidence.reset()
            self._offered.clear()
            self._evidence_at = index
        if self.tracker.inside:
            return self.evidence.best if name is not None else None
        probs = torch.softmax(p["command_logits"][0], 0)
        near = float(sum(probs[COMMAND_CLASSES.index(c)] for c in ("LEFT", "RIGHT", "STRAIGHT"))) >= JUNCTION_NEAR_P
        if near or (name is not None and self.read_whole_road):
            from sdv_control.policy.readers.landmark import description_score

            out = self.landmarks(x)
            assert self.landmarks.turn_logits is not None
            if near:
                self._offered.append(torch.sigmoid(self.landmarks.turn_logits[0]).numpy())
            if name is not None:
                self.evidence.update(float(description_score(out, name)[0]))
        return self.evidence.best if name is not None else None

    def _offered_now(self) -> tuple[float, float, float] | None:
        """The reader's mean P(left, right, straight offered) over the approach's last frames."""
        if self.landmarks is None or not self._offered or self._evidence_at != len(self.tracker.passed):
            return None
        m = np.mean(np.stack(self._offered), 0)
        return float(m[0]), float(m[1]), float(m[2])

    def _landmark_verdict(self) -> bool | None:
        """Whether the building the step names stands at the junction ahead (None: no
        building step, nothing read on this approach yet, or no junction the reader
        can vouch for: the command head decides, as under supervised decisions).

        A T seen from its stem (a left and a right, no way straight on) is the place
        whatever the score: a route cannot pass through it without turning (before this
        rule, kinds-suite cars stopped in front of such a T while the score was still
        low). Where the reader sees no junction to turn at, a road's corner (one side,
        no way on) or a side the step asks for that is not there (a driveway the
        command head took for a junction), the verdict is None: forcing STRAIGHT at a
        corner, or the step's side where there is none, drove cars of the 60-episode
        set off the road."""
        if self.landmarks is None or self._evidence_at != len(self.tracker.passed) or self._named_building() is None:
            return None
        if not self.evidence.frames:  # nothing read on this approach yet
            return None
        from sdv_control.policy.rules.supervisor import SIDE_ABSENT_P, SIDE_PRESENT_P, is_t_from_stem

        offered = self._offered_now()
        if offered is not None and is_t_from_stem(offered):
            return True
        if offered is not None and offered[2] < SIDE_ABSENT_P and max(offered[:2]) > SIDE_PRESENT_P:
            return None  # a corner: follow the road
        threshold = max(self.landmark_threshold, WHOLE_ROAD_THRESHOLD) if self.read_whole_road else self.landmark_threshold
        here = self.evidence.best >= threshold
        side = self._step_side()
        if here and offered is not None and side is not None and offered[side] < SIDE_PRESENT_P:
            return None  # the named side is not there to take: not a junction of the route
        return here

    def _step_side(self) -> int | None:
        """0 (LEFT) or 1 (RIGHT) for the turn the building step in force asks for."""
        now = self._step_in_force()
        return None if now is None else {"LEFT": 0, "RIGHT": 1}.get(now[1]["direction"])

    def set_instruction(self, text: str) -> str | None:
        """Why not: this runner takes the instruction encoder's embedding (Frame.embedding),
        not the text (frame.TEXT is not among its needs)."""
        return "this policy takes the instruction encoder's embedding, not the text"

    def act_on(self, frame: Frame) -> PolicyOutput:
        """The runners' common entry (frame.py): this frame's output."""
        return self.act(
            frame.rgb,
            frame.seg7,
            frame.speed,
            frame.embedding,
            frame.identity,
            guidance=frame.guidance,
            yaw=frame.yaw,
            instruction_key=frame.key,
            instruction_text=frame.text,
        )

    @torch.inference_mode()
    def act(
        self,
        rgb: np.ndarray,
        seg7: np.ndarray,
        speed: float,
        embedding: np.ndarray | None = None,
        embedding_identity: str | None = None,
        guidance: dict | None = None,
        yaw: float | None = None,
        instruction_key: object = None,
        instruction_text: str | None = None,
    ) -> PolicyOutput:
        """rgb (H, W, 3) uint8, seg7 (H, W) 7-class ids, speed m/s, embedding (128,) for
        ModelV2; `guidance` for the privileged baselines: {"command_id"} (cil, a
        LowLevelCommand id) or {"goal_forward", "goal_left"} (gcil, metres in the car frame).
        The memory policy also needs the car's yaw (rad, map frame) and a key that changes
        with each new instruction (the node's instruction count; without one, the
        embedding itself): a new key starts its progress from nothing. A memory policy that
        reads the instruction's plan also needs the instruction's text (the encoder's
        normalised text, instruction/normalized).

        Top to bottom: check the frame; the instruction in force; the network; the branch;
        the branch's outputs and pedals; the rules; the progress; the output."""
        with self._stage("checks"):
            speed, why = frame_problem(rgb, seg7, speed, (self.height, self.width))
            why = why or self.check_embedding(embedding, embedding_identity)
            notice = ""
            if not why and self.memory:
                if yaw is None or not math.isfinite(float(yaw)):
                    why = f"the memory policy needs the car's yaw, got {yaw!r}"
                else:
                    embedding, instruction_text, notice, why = self._instruction_in_force(
                        embedding, instruction_key, instruction_text
                    )
            if not why:
                emb, why = self.condition(embedding, guidance)
        if why:
            return braking(why)
        with self._stage("network"):
            x = from_numpy(rgb, seg7).contiguous(memory_format=torch.channels_last)
            p = self.model(x, torch.tensor([speed], dtype=torch.float32), emb, all_branches=self.memory)
        branch = self._decide_branch(x, p, speed)
        if branch.supervision is not None and branch.supervision.notice:
            notice = branch.supervision.notice
        self._driven = branch.driven
        if branch.counted is not None and COMMAND_CLASSES.index(branch.counted) != branch.network_choice:
            k = COMMAND_CLASSES.index(branch.counted)  # that branch's outputs, from the same pass
            p = p | {name: p[f"branch_{name}"][:, k] for name in ("steer", "throttle", "brake", "target_speed")}
        steer, throttle, brake = float(p["steer"][0]), float(p["throttle"][0]), float(p["brake"][0])
        target = float(p["target_speed"][0])
        horizon = self.model.cfg.target_horizon * 0.1
        if self.longitudinal == "target_speed":
            throttle, brake = pedals_for(target, speed, horizon)
        elif brake < BRAKE_DEADBAND:
            brake = 0.0
        steer, verdicts = self._judge(x, p, seg7, speed, steer, yaw, branch)
        speed_verdicts = [v for v in verdicts if v.rule != "lane_guard"]
        pedals = obey(speed_verdicts, target, throttle, brake, speed, horizon, pedals_for)
        if branch.stop:
            pedals = Pedals(0.0, *pedals_for(0.0, speed, horizon), "supervisor")
        with self._stage("tracker"):
            progress = self._track(p, yaw, branch) if self.memory else {}
        with self._stage("output"):
            return finite_or_braking(self._output(p, steer, pedals, branch, verdicts, progress, notice))

    def _instruction_in_force(
        self, embedding: np.ndarray | None, instruction_key: object, instruction_text: str | None
    ) -> tuple[np.ndarray | None, str | None, str, str | None]:
        """(embedding, text, notice, why not) of the instruction the memory policy drives
        on this frame: a new one starts its progress from nothing, except inside a
        junction under supervised decisions, where the turn under way is finished with
        the old one and the new one applies from the junction's exit."""
        notice = ""
        key = instruction_key if instruction_key is not None else np.asarray(embedding).tobytes()
        if key != self._instruction_key:
            if self.supervisor is not None and self.tracker.at_junction and self._in_force is not None:
                if self._deferred != key:
                    self._deferred = key
                    notice = "inside a junction: finishing this manoeuvre; your new instruction applies from its exit"
                embedding, instruction_text = self._in_force
            else:
                self._begin(key)
        if key == self._instruction_key:
            self._in_force = (embedding, instruction_text)
        if self.needs_text:
            if not instruction_text:
                return embedding, instruction_text, notice, "this memory policy reads the instruction's plan: its text is needed"
            if instruction_text != self._plan_text:
                from sdv_language.plan import instruction_plan

                self._plan, self._plan_text = instruction_plan(instruction_text), instruction_text
        return embedding, instruction_text, notice, None

    def _decide_branch(self, x: torch.Tensor, p: dict, speed: float) -> Branch:
        """The branch this frame drives: the command head's, or the count's (counted and
        later modes), a stop (the supervisor's), or the best other one where a building
        step's junction lacks its turn."""
        net_choice = int(p["command_logits"][0].argmax())
        own = torch.softmax(p["command_logits"][0], 0)  # the command head's own reading, before a counted branch
        junction_command_p = float(sum(own[COMMAND_CLASSES.index(c)] for c in ("LEFT", "RIGHT", "STRAIGHT")))
        with self._stage("landmark_reader"):
            landmark_seen = self._read_landmark(x, p) if self.memory else None
        with self._stage("branch"):
            return self._branch_after(p, speed, net_choice, junction_command_p, landmark_seen)

    def _branch_after(
        self, p: dict, speed: float, net_choice: int, junction_command_p: float, landmark_seen: float | None
    ) -> Branch:
        """The count, the supervisor and a junction that is not the place, after the readers."""
        counted = self._counted(net_choice) if self.memory and self.decision != "network" else None
        sup = None
        if self.supervisor is not None:
            sup = self.supervisor.step(self._plan, self.tracker, COMMAND_CLASSES[net_choice], counted, speed, self._offered_now())
            if sup.stop:
                counted = "STRAIGHT"  # the lane the car is in, up to its stop
            counted = self._not_the_place(sup.avoid, p["command_logits"][0]) or counted
        return Branch(net_choice, counted, sup, landmark_seen, junction_command_p)

    def _judge(
        self, x: torch.Tensor, p: dict, seg7: np.ndarray, speed: float, steer: float, yaw: float | None, branch: Branch
    ) -> tuple[float, list[Verdict]]:
        """Every rule's verdict on this frame, and the steering once the steering rule has
        had its say (the speed rules read that steering)."""
        verdicts: list[Verdict] = []
        guard = self.rules.get("lane_guard")
        turned = self.tracker.turned_at(float(yaw or 0.0)) if guard is not None else None
        ev = Evidence(seg7, speed, steer, self._driven, turned)
        if guard is not None:
            with self._stage("rule lane_guard"):
                v = guard.judge(ev)
            verdicts.append(v)
            steer = v.steer if v.steer is not None else steer
        readings: dict[str, Any] = {"steer": steer}
        if self.stop_reader is not None:
            with self._stage("stop_reader"):
                s = self.stop_reader(x)
            self.stop_seen = float(torch.sigmoid(s["present_logit"][0]))
            readings |= {"stop_sign_p": self.stop_seen, "stop_sign_m": float(s["distance"][0]) * 25.0}
        if "light_distance_m" in p:
            readings |= {
                "light_present_p": float(torch.sigmoid(p["light_present_logit"][0])),
                "light_state_p": dict(zip(LIGHT_STATES, torch.softmax(p["light_state_logits"][0], 0).tolist(), strict=False)),
                "light_m": float(p["light_distance_m"][0]),
            }
        if "vehicle_ahead" in self.rules:
            readings |= {
                "junction_p": float(torch.sigmoid(p["junction_logit"][0])),
                "junction_command_p": branch.junction_command_p,
                "inside": self.tracker.inside,
            }
        ev = replace(ev, **readings)
        for name in ("stop_sign", "red_light", "vehicle_ahead"):
            if name in self.rules:
                with self._stage(f"rule {name}"):
                    verdicts.append(self.rules[name].judge(ev))
        return steer, verdicts

    def _track(self, p: dict, yaw: float | None, branch: Branch) -> dict:
        """The progress tracker's update from this frame's heads, and its summary."""
        prob = {k: float(torch.sigmoid(p[k][0])) for k in ("junction_logit", "offers_left_logit", "offers_right_logit")}
        self.tracker.update(
            prob["junction_logit"],
            prob["offers_left_logit"],
            prob["offers_right_logit"],
            float(yaw if yaw is not None else 0.0),
            branch.junction_command_p,
        )
        progress = self.tracker.summary()
        if branch.landmark_seen is not None:
            progress["landmark_evidence"] = round(branch.landmark_seen, 3)
        return progress

    def _output(
        self, p: dict, steer: float, pedals: Pedals, branch: Branch, verdicts: list[Verdict], progress: dict, notice: str
    ) -> PolicyOutput:
        cmd = torch.softmax(p["command_logits"][0], 0).tolist()
        if branch.counted is not None:  # the branch driven is the count's (or a stop); say so
            said = "STOP" if branch.stop else branch.counted
            cmd = [1.0 if c == said else 0.0 for c in COMMAND_CLASSES]
        light = torch.softmax(p["light_state_logits"][0], 0).tolist()
        limit = torch.softmax(p["limit_value_logits"][0], 0).tolist()
        return PolicyOutput(
            steer,
            pedals.throttle,
            pedals.brake,
            command=COMMAND_CLASSES[int(np.argmax(cmd))],
            command_probs=dict(zip(COMMAND_CLASSES, cmd, strict=False)),
            light_present=float(torch.sigmoid(p["light_present_logit"][0])),
            light_state=LIGHT_STATES[int(np.argmax(light))],
            light_probs=dict(zip(LIGHT_STATES, light, strict=False)),
            light_distance_m=float(p["light_distance_m"][0]) if "light_distance_m" in p else None,
            limit_present=float(torch.sigmoid(p["limit_present_logit"][0])),
            limit_kmh=SPEED_LIMITS[int(np.argmax(limit))],
            speed=float(p["speed"][0]),
            target_speed=pedals.target,
            progress=progress,
            stopped=branch.supervision.reason if branch.supervision is not None and branch.stop else "",
            notice=notice,
            verdicts=tuple(verdicts),
            governing=pedals.governing,
        )


class ModelV1Runner:
    """ModelV1 as a function of one frame: camera, segmentation, depth, speed, the
    simulator's traffic-light state (privileged, as the thesis's CARLA measurements) and
    the instruction text, which its own frozen transformer embeds. The acceleration
    input is the change of speed since the previous frame, as in training."""

    needs_guidance = False
    needs = frozenset({DEPTH, GROUND_TRUTH, TEXT})
    uses_language = True
    conditioning = agent = "modelv1"
    encoder_identity = None  # it embeds the text itself

    def __init__(self, checkpoint: str, threads: int | None = None, longitudinal: str = "direct", agent: str | None = None):
        from sdv_control.policy.network.checkpoint import PolicyCheckpointError
        from sdv_control.policy.network.modelv1 import load

        if agent and agent != "modelv1":
            raise PolicyCheckpointError(f"{checkpoint} is a modelv1 checkpoint, not {agent}")
        if threads:
            torch.set_num_threads(threads)
        self.path = checkpoint
        self.model, self.nlp, self.info = load(checkpoint)
        self.height, self.width = self.model.cfg.height, self.model.cfg.width
        self.longitudinal = "direct"  # ModelV1 has no target-speed head
        self.sentence: torch.Tensor | None = None
        self.text = ""
        self._prev: tuple[float, float] | None = None

    def set_instruction(self, text: str) -> str | None:
        """None when the text is now in force, else why not (the previous one stays)."""
        if not isinstance(text, str) or not text.strip():
            return "empty instruction"
        if len(text) > 400:
            return "instruction longer than 400 characters"
        self.sentence = torch.from_numpy(self.nlp.embed([text]))
        self.text, self._prev = text, None
        return None

    def check_embedding(self, embedding: np.ndarray | None, identity: str | None) -> str | None:
        return None if self.sentence is not None else "no instruction yet"

    def new_trip(self) -> None:
        """A new trip: no instruction is in force until one is given."""
        self.sentence, self.text, self._prev = None, "", None

    def act_on(self, frame: Frame) -> PolicyOutput:
        """The runners' common entry (frame.py): ModelV1 reads the depth, the light state
        and the stamp; its instruction comes through set_instruction."""
        return self.act(np.ascontiguousarray(frame.rgb), frame.seg7, frame.speed, frame.depth, frame.light_state, frame.t)

    @torch.inference_mode()
    def act(
        self,
        rgb: np.ndarray,
        seg7: np.ndarray,
        speed: float,
        depth: np.ndarray | None = None,
        light_state: int = 0,
        t: float | None = None,
    ) -> PolicyOutput:
        from sdv_control.policy.network.modelv1 import image5, sensors

        want = (self.height, self.width)
        speed, why = frame_problem(rgb, seg7, speed, want)
        if why:
            return braking(why)
        if depth is None or depth.shape != want:
            return braking(f"depth is {getattr(depth, 'shape', None)}, expected {want}")
        if self.sentence is None:
            return braking("no instruction yet")
        accel = 0.0
        if t is not None and self._prev is not None and 0.0 < t - self._prev[0] < 0.5:
            accel = (speed - self._prev[1]) / (t - self._prev[0])
        if t is not None:
            self._prev = (t, speed)
        rgb_t = torch.from_numpy(np.array(rgb, np.uint8)).permute(2, 0, 1)[None]
        x = image5(
            rgb_t, torch.from_numpy(np.asarray(seg7).astype(np.int64))[None], torch.from_numpy(np.array(depth, np.float32))[None]
        )
        s = sensors(torch.tensor([speed]), torch.tensor([accel], dtype=torch.float32), torch.tensor([int(light_state)]))
        p = self.model(x, s, self.sentence)
        brake = float(p["brake"][0])
        return finite_or_braking(
            PolicyOutput(float(p["steer"][0]), float(p["throttle"][0]), 0.0 if brake < BRAKE_DEADBAND else brake, speed=speed)
        )


def make_runner(config: RunnerConfig | str = MAIN_DRIVER, threads: int | None = None, **kw: Any) -> PolicyRunner | ModelV1Runner:
    """The runner a checkpoint needs: ModelV1Runner for ModelV1, PolicyRunner otherwise.
    `config` as PolicyRunner's (a RunnerConfig, or a checkpoint with its keywords)."""
    from sdv_control.policy.network.checkpoint import peek_format

    if isinstance(config, str):
        config = RunnerConfig.build(config, threads=threads, **kw)
    if peek_format(config.checkpoint) == "sdv-modelv1/1":
        config.rules_for(memory=False, lamp=False)  # ModelV1 has no rules: asking for one is refused
        return ModelV1Runner(config.checkpoint, config.threads, agent=config.agent)
    return PolicyRunner(config)
