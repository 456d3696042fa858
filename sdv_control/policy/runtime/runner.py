"""The policy as a function of one frame: what the `policy` node, the in-process closed
loop and the inference benchmark all call, so they cannot drift apart.

Every input is checked before the network sees it; a frame that fails a check gets a
full brake and a reason, never an exception (the node logs the reason and keeps serving).
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from sdv_sim.dynamics import VehicleParams

from sdv_control.policy.network.checkpoint import CHECKPOINT_DIR, DEFAULT_CHECKPOINT, load
from sdv_control.policy.network.inputs import from_numpy, goal_features
from sdv_control.policy.network.model import COMMAND_CLASSES, COMMAND_IDS, LIGHT_STATES, SPEED_LIMITS, agent_name
from sdv_control.policy.rules.progress import BEND_TURN_MAX_DEG, ProgressTracker
from sdv_control.policy.readers.stop_sign import DECEL as STOP_DECEL, GO_SPEED as STOP_GO_SPEED

BRAKE = (0.0, 0.0, 1.0)
BRAKE_DEADBAND = 0.1  # predicted brake below this is released (a regressor never says exactly 0)
LONGITUDINAL = ("target_speed", "direct")
CAR = VehicleParams()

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


def frame_problem(rgb, seg7, speed, want: tuple[int, int]) -> tuple[float, str | None]:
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


def finite_or_braking(out: "PolicyOutput") -> "PolicyOutput":
    """The network's answer, or braking when its control is not finite: whatever the
    inputs, the car is never sent a NaN."""
    if all(math.isfinite(v) for v in (out.steer, out.throttle, out.brake)):
        return out
    return braking("the network's control is NaN or infinite")


DECISION_MODES = ("network", "counted", "supervised", "landmarks")
# better on the whole benchmark once the reader reads the whole road (docs/policy.md, "Reading the whole road")
DEFAULT_DECISION = "landmarks"
LANDMARK_CHECKPOINT = os.path.join(CHECKPOINT_DIR, "landmark.pt")
STOP_CHECKPOINT = os.path.join(CHECKPOINT_DIR, "stop.pt")
VEHICLE_INSIDE_P = 0.5  # the in-junction head above this (or the tracker inside): the vehicle rule lets go
VEHICLE_JUNCTION_P = 0.3  # the junction or command head above this: the vehicle rule's band into the oncoming lane
BRAKE_TO_STOP_FROM = 0.8  # share of the stop rule's planned deceleration from which it brakes itself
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
    stop_sign_m: float | None = None  # distance to a stop sign the car is stopping for (stop_reader.py)
    red_light_m: float | None = None  # distance to the stop line of a red the car is stopping for (light_rule.py)
    vehicle_ahead_m: float | None = None  # to a vehicle in the car's path it keeps clear of (vehicle_rule.py)
    lane_clearance_m: float | None = None  # side to the outside line while a turn's exit is guarded (lane_guard.py)
    steer_added: float = 0.0  # steering the lane guard added on this frame
    notice: str = ""  # what the operator should be told, on the frame it is first known

    @property
    def control(self) -> tuple[float, float, float]:
        return self.steer, self.throttle, self.brake


def braking(reason: str) -> PolicyOutput:
    return PolicyOutput(*BRAKE, ok=False, reason=reason)


class PolicyRunner:
    def __init__(
        self,
        checkpoint: str = DEFAULT_CHECKPOINT,
        threads: int | None = None,
        longitudinal: str = "target_speed",
        agent: str | None = None,
        decision: str = DEFAULT_DECISION,
        landmark_checkpoint: str = LANDMARK_CHECKPOINT,
        stop_checkpoint: str = STOP_CHECKPOINT,
        light_rule: bool = True,
        vehicle_rule: bool = False,
        lane_guard: bool = True,
    ):
        """`longitudinal`: `target_speed` drives the pedals from the target-speed head
        (pedals_for), `direct` uses the control head's throttle and brake (thesis).
        `agent` (modelv2, noconditional, gcil, cil), when given, refuses a checkpoint of
        another agent. `decision` (memory policy): `network`, the command head picks the
        branch; `counted`, where the instruction's step in force is counted ("the second
        junction", "the third right"), the branch at each junction is the one the count
        says (progress.counted_decision over the junctions the network's own junction head
        has counted), and the command head decides the rest (lane following, stopping,
        steps named by a building); `supervised`, counted, and the car stops and says why
        rather than guess when the instruction is done, asks for a turn the junction does
        not offer or names a place that does not come (supervisor.py), and an instruction
        arriving inside a junction applies from its exit (the turn under way is finished);
        `landmarks` (the default), supervised, and a step named by a building is decided
        like a counted one, by the landmark reader (landmark.py, `landmark_checkpoint`),
        which reads the whole road to each junction: its direction at the junction where
        the reader has seen the named building, STRAIGHT before. In every mode but
        `network` a turn once begun is finished with the branch that began it.
        Supervised and landmark decisions also stop at stop signs: the stop-sign reader
        (stop_reader.py, `stop_checkpoint`; "" for none) and its rule cap the speed to a
        full stop short of the line, then let the car go; and, with `light_rule` and a
        policy with the lamp reader, at red lights (light_rule.py: a standstill 2 m short
        of the line until the reader reads green); and, with `vehicle_rule`, short of a
        vehicle in the car's own path (vehicle_rule.py, from the segmentation's vehicle
        pixels); and, with `lane_guard` (the default), a turn's exit is steered clear of
        the outside line (lane_guard.py, from the segmentation's lane markings and
        sidewalk)."""
        if longitudinal not in LONGITUDINAL:
            raise ValueError(f"unknown longitudinal mode {longitudinal!r}; choose one of {', '.join(LONGITUDINAL)}")
        if decision not in DECISION_MODES:
            raise ValueError(f"unknown decision mode {decision!r}; choose one of {', '.join(DECISION_MODES)}")
        self.decision = decision
        self.longitudinal = longitudinal
        if threads:
            torch.set_num_threads(threads)
        self.path = checkpoint
        self.model, self.info = load(checkpoint, agent=agent)
        self.model = self.model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        cfg = self.model.cfg
        self.agent = agent_name(cfg)
        self.conditioning = cfg.conditioning
        self.needs_guidance = cfg.conditioning in ("goal", "command")
        self.height, self.width = cfg.height, cfg.width
        self.uses_language = self.model.uses_language
        self.encoder_identity: str | None = self.info.get("encoder_identity")
        self.embed_dim = cfg.embed_dim
        self.memory = cfg.conditioning == "memory"
        self.tracker = ProgressTracker()
        self._instruction_key: object = None
        # the instruction's plan is read from its text (by the network, or by the counted decision)
        self.needs_text = self.memory and (cfg.plan_dim > 0 or self.decision != "network")
        from sdv_control.policy.rules.supervisor import InstructionSupervisor

        self.supervisor = InstructionSupervisor() if self.memory and decision in ("supervised", "landmarks") else None
        self.landmarks = None
        if self.memory and decision == "landmarks":
            from sdv_control.policy.readers.landmark import LandmarkEvidence, load as load_landmarks

            self.landmarks, extra = load_landmarks(landmark_checkpoint)
            self.landmarks.freeze()
            self.landmark_threshold = float(extra.get("threshold", 0.5))
            self.evidence = LandmarkEvidence()
            self.read_whole_road = True  # False: the reader reads only the approach (as before)
        self.stop_reader = None
        if self.supervisor is not None and stop_checkpoint:
            from sdv_control.policy.readers.stop_sign import StopSignRule, load as load_stop

            self.stop_reader = load_stop(stop_checkpoint)[0].freeze()
            self.stop_reader = self.stop_reader.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
            self.stop_rule = StopSignRule()
            self.stop_seen = 0.0  # the reader's P(stop sign ahead) on the latest frame
        self.light_rule = None
        if self.supervisor is not None and light_rule and cfg.lamp:
            from sdv_control.policy.rules.red_light import RedLightRule

            self.light_rule = RedLightRule()
        self.vehicle_rule = None
        if self.supervisor is not None and vehicle_rule:
            from sdv_control.policy.rules.vehicle_ahead import VehicleAheadRule

            self.vehicle_rule = VehicleAheadRule(self.width, self.height)
        self.lane_guard = None
        if self.supervisor is not None and lane_guard:
            from sdv_control.policy.rules.lane_guard import LaneExitGuard

            self.lane_guard = LaneExitGuard(self.width, self.height)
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

    def new_trip(self) -> None:
        """A new trip (the car was put somewhere else): nothing of the last one is carried
        over, not its progress, not an instruction it was finishing. Found by the 60-episode
        set: the progress tracker still 'inside' the previous episode's last junction made
        the supervised policy defer the new instruction and drive the old one."""
        self._begin(None)
        self.tracker.forget_heading()
        self.tracker.last_p = 0.0
        self._in_force = None
        if self.stop_reader is not None:
            self.stop_rule.reset()
        if self.light_rule is not None:
            self.light_rule.reset()
        if self.vehicle_rule is not None:
            self.vehicle_rule.reset()
        if self.lane_guard is not None:
            self.lane_guard.reset()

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

    def condition(self, embedding, guidance: dict | None) -> tuple[Any, str | None]:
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

    def _obey(self, rules: list, target: float, throttle: float, brake: float, speed: float) -> tuple[float, float, float]:
        """The target and pedals once the stop rules have had their say: `rules` holds
        (rule, speed cap) of this frame for the stop-sign, red-light and vehicle rules.
        Once a rule needs BRAKE_TO_STOP_FROM of its planned deceleration the car brakes
        with what it needs (a cap alone is followed with a lag and crossed the line at
        0.7-0.9 m/s), or with the network's own brake where that is harder; else the lowest
        cap; a rule that has just let the car go from a standstill floors the target at
        STOP_GO_SPEED while no rule caps it."""
        horizon = self.model.cfg.target_horizon * 0.1
        need = max(rule.decel_needed(speed) for rule, _ in rules)
        cap = min(c for _, c in rules)
        if need >= BRAKE_TO_STOP_FROM * STOP_DECEL and speed > 0.3:
            rule_throttle, rule_brake = pedals_for(0.0, speed, speed / min(need, 7.0))  # that deceleration, to the spot
            # never a weaker brake than the network's own (a car stopped ahead of the sign)
            return 0.0, min(rule_throttle, throttle), max(rule_brake, brake)
        if cap < target:
            return (cap, *pedals_for(cap, speed, horizon))
        if math.isinf(cap) and any(rule.going for rule, _ in rules) and target < STOP_GO_SPEED:
            return (STOP_GO_SPEED, *pedals_for(STOP_GO_SPEED, speed, horizon))
        return target, throttle, brake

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
        from sdv_language.plan import split_steps

        from sdv_control.policy.readers.landmark import parse_description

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
        more false ones at the junctions before it (docs/policy.md, "Reading the whole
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
        normalised text, instruction/normalized)."""
        notice = ""
        speed, why = frame_problem(rgb, seg7, speed, (self.height, self.width))
        if why:
            return braking(why)
        why = self.check_embedding(embedding, embedding_identity)
        if why:
            return braking(why)
        if self.memory:
            if yaw is None or not math.isfinite(float(yaw)):
                return braking(f"the memory policy needs the car's yaw, got {yaw!r}")
            key = instruction_key if instruction_key is not None else np.asarray(embedding).tobytes()
            if key != self._instruction_key:
                if self.supervisor is not None and self.tracker.at_junction and self._in_force is not None:
                    # a new instruction inside a junction (or on its threshold): the turn
                    # under way is finished with the old one, the new one applies from the
                    # junction's exit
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
                    return braking("this memory policy reads the instruction's plan: its text is needed")
                if instruction_text != self._plan_text:
                    from sdv_language.plan import instruction_plan

                    self._plan, self._plan_text = instruction_plan(instruction_text), instruction_text
        emb, why = self.condition(embedding, guidance)
        if why:
            return braking(why)
        x = from_numpy(rgb, seg7).contiguous(memory_format=torch.channels_last)
        sp = torch.tensor([speed], dtype=torch.float32)
        p = self.model(x, sp, emb, all_branches=self.memory)
        counted = None
        net_choice = int(p["command_logits"][0].argmax())
        own = torch.softmax(p["command_logits"][0], 0)  # the command head's own reading, before a counted branch
        junction_command_p = float(sum(own[COMMAND_CLASSES.index(c)] for c in ("LEFT", "RIGHT", "STRAIGHT")))
        landmark_seen = self._read_landmark(x, p) if self.memory else None
        if self.memory and self.decision != "network":
            counted = self._counted(net_choice)
        sup = None
        if self.supervisor is not None:
            sup = self.supervisor.step(self._plan, self.tracker, COMMAND_CLASSES[net_choice], counted, speed, self._offered_now())
            if sup.stop:
                counted = "STRAIGHT"  # the lane the car is in, up to its stop
            if sup.notice:
                notice = sup.notice
            counted = self._not_the_place(sup.avoid, p["command_logits"][0]) or counted
        self._driven = counted if counted is not None else COMMAND_CLASSES[net_choice]
        if counted is not None and COMMAND_CLASSES.index(counted) != net_choice:
            k = COMMAND_CLASSES.index(counted)  # that branch's outputs, from the same pass
            p = p | {name: p[f"branch_{name}"][:, k] for name in ("steer", "throttle", "brake", "target_speed")}
        steer, throttle, brake = float(p["steer"][0]), float(p["throttle"][0]), float(p["brake"][0])
        lane_clearance_m = None
        if self.lane_guard is not None:
            steer = self.lane_guard.update(seg7, steer, self._driven, self.tracker.turned_at(float(yaw or 0.0)))
            if self.lane_guard.side is not None and math.isfinite(self.lane_guard.clearance_m):
                lane_clearance_m = self.lane_guard.clearance_m
        target = float(p["target_speed"][0])
        if self.longitudinal == "target_speed":
            throttle, brake = pedals_for(target, speed, self.model.cfg.target_horizon * 0.1)
        elif brake < BRAKE_DEADBAND:
            brake = 0.0
        stop_sign_m = red_light_m = vehicle_m = None
        rules: list = []
        if self.stop_reader is not None:
            s = self.stop_reader(x)
            self.stop_seen = float(torch.sigmoid(s["present_logit"][0]))
            rules.append((self.stop_rule, self.stop_rule.update(self.stop_seen, float(s["distance"][0]) * 25.0, speed)))
            if self.stop_rule.armed:
                stop_sign_m = self.stop_rule.distance_m
        if self.light_rule is not None and "light_distance_m" in p:
            state_p = dict(zip(LIGHT_STATES, torch.softmax(p["light_state_logits"][0], 0).tolist()))
            present = float(torch.sigmoid(p["light_present_logit"][0]))
            rules.append((self.light_rule, self.light_rule.update(present, state_p, float(p["light_distance_m"][0]), speed)))
            if self.light_rule.armed:
                red_light_m = self.light_rule.distance_m
        if self.vehicle_rule is not None:
            junction_p = float(torch.sigmoid(p["junction_logit"][0]))
            inside = self.tracker.inside or junction_p > VEHICLE_INSIDE_P
            junction = max(junction_p, junction_command_p) > VEHICLE_JUNCTION_P
            rules.append((self.vehicle_rule, self.vehicle_rule.update(seg7, steer, speed, junction, inside)))
            if self.vehicle_rule.armed:
                vehicle_m = self.vehicle_rule.distance_m
        if rules:
            target, throttle, brake = self._obey(rules, target, throttle, brake, speed)
        if sup is not None and sup.stop:
            target = 0.0
            throttle, brake = pedals_for(0.0, speed, self.model.cfg.target_horizon * 0.1)
        progress = {}
        if self.memory:
            prob = {k: float(torch.sigmoid(p[k][0])) for k in ("junction_logit", "offers_left_logit", "offers_right_logit")}
            self.tracker.update(
                prob["junction_logit"],
                prob["offers_left_logit"],
                prob["offers_right_logit"],
                float(yaw if yaw is not None else 0.0),
                junction_command_p,
            )
            progress = self.tracker.summary()
            if landmark_seen is not None:
                progress["landmark_evidence"] = round(landmark_seen, 3)
        cmd = torch.softmax(p["command_logits"][0], 0).tolist()
        if counted is not None:  # the branch driven is the count's (or a stop); say so
            said = "STOP" if sup is not None and sup.stop else counted
            cmd = [1.0 if c == said else 0.0 for c in COMMAND_CLASSES]
        light = torch.softmax(p["light_state_logits"][0], 0).tolist()
        limit = torch.softmax(p["limit_value_logits"][0], 0).tolist()
        return finite_or_braking(
            PolicyOutput(
                steer,
                throttle,
                brake,
                command=COMMAND_CLASSES[int(np.argmax(cmd))],
                command_probs=dict(zip(COMMAND_CLASSES, cmd)),
                light_present=float(torch.sigmoid(p["light_present_logit"][0])),
                light_state=LIGHT_STATES[int(np.argmax(light))],
                light_probs=dict(zip(LIGHT_STATES, light)),
                light_distance_m=float(p["light_distance_m"][0]) if "light_distance_m" in p else None,
                limit_present=float(torch.sigmoid(p["limit_present_logit"][0])),
                limit_kmh=SPEED_LIMITS[int(np.argmax(limit))],
                speed=float(p["speed"][0]),
                target_speed=target,
                progress=progress,
                stopped=sup.reason if sup is not None and sup.stop else "",
                notice=notice,
                stop_sign_m=stop_sign_m,
                red_light_m=red_light_m,
                vehicle_ahead_m=vehicle_m,
                lane_clearance_m=lane_clearance_m,
                steer_added=self.lane_guard.added if self.lane_guard is not None else 0.0,
            )
        )


class ModelV1Runner:
    """ModelV1 as a function of one frame: camera, segmentation, depth, speed, the
    simulator's traffic-light state (privileged, as the thesis's CARLA measurements) and
    the instruction text, which its own frozen transformer embeds. The acceleration
    input is the change of speed since the previous frame, as in training."""

    needs_guidance = False
    needs_sim_inputs = True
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

    def check_embedding(self, embedding, identity) -> str | None:
        return None if self.sentence is not None else "no instruction yet"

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


def make_runner(
    checkpoint: str = DEFAULT_CHECKPOINT,
    threads: int | None = None,
    longitudinal: str = "target_speed",
    agent: str | None = None,
    decision: str = DEFAULT_DECISION,
    landmark_checkpoint: str = LANDMARK_CHECKPOINT,
    stop_checkpoint: str = STOP_CHECKPOINT,
    light_rule: bool = True,
    vehicle_rule: bool = False,
    lane_guard: bool = True,
):
    """The runner a checkpoint needs: ModelV1Runner for ModelV1, PolicyRunner otherwise."""
    from sdv_control.policy.network.checkpoint import peek_format

    if peek_format(checkpoint) == "sdv-modelv1/1":
        return ModelV1Runner(checkpoint, threads, agent=agent)
    return PolicyRunner(
        checkpoint,
        threads,
        longitudinal,
        agent,
        decision,
        landmark_checkpoint,
        stop_checkpoint,
        light_rule,
        vehicle_rule,
        lane_guard,
    )
