"""Node `policy`: ModelV2 on the graph, beside the expert (both answer vehicle/control).

A frame is answered once its camera image, its segmentation and its odometry (all with
the frame's stamp) are in, with a vehicle/control stamped like the frame, so the node
sits in town_sim's lockstep exactly where the expert does. The head outputs go out on
policy/prediction. A frame whose segmentation or odometry does not arrive within
`input_timeout_s` is answered with a full brake and counted; so is any frame the runner
refuses (wrong image size or encoding, NaN speed, an embedding of the wrong length or
from another encoder), with a log line. Without an instruction the car holds the brake.

ModelV1 (a `sdv-modelv1/1` checkpoint) also waits for the frame's depth image and the
simulator's ground truth (its sensor block reads the traffic-light state, privileged as in
the thesis) and embeds instruction/text with its own frozen transformer.

The privileged baselines (`cil`, `gcil`) also wait for the frame's route guidance: the
route planner's expert/command (its low-level command id, and the goal in the car frame),
published by an expert node with `drive:=false`.
"""

from __future__ import annotations

import json
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sdv_interfaces.msg import (
    ExpertCommand,
    GroundTruth,
    InstructionEmbedding,
    InstructionIntent,
    PolicyPrediction,
    VehicleControl,
)
from sensor_msgs.msg import Image
from std_msgs.msg import String

from sdv_base.node_main import WALL, choice, ranged, run_node
from sdv_base.ros_graph import INSTRUCTION, LATCHED, RELIABLE, SEGMENTATION, SENSOR
from sdv_control.intent_hold import IntentHold
from sdv_control.policy.network.checkpoint import MAIN_DRIVER, PolicyCheckpointError
from sdv_control.policy.network.modelv1 import LIGHT_INPUTS
from sdv_control.policy.runtime.config import (
    DECISION_MODES,
    DEFAULT_DECISION,
    LANDMARK_CHECKPOINT,
    STOP_CHECKPOINT,
    RunnerConfig,
)
from sdv_control.policy.runtime.frame import DEPTH, GROUND_TRUTH, GUIDANCE, TEXT, Frame
from sdv_control.policy.runtime.prediction_msg import prediction_msg
from sdv_control.policy.runtime.runner import BRAKE, PolicyOutput, braking, make_runner
from sdv_language.encoder_node import encoder_of
from sdv_sim import ros_io

CAMERA_QOS, LATCHED_TEXT, SEG_QOS = SENSOR, INSTRUCTION, SEGMENTATION
# expert/command's keys, as the privileged baselines' guidance (runner.condition) names them
GUIDE_KEYS = {"command_id": "id", "goal_forward": "goal_forward", "goal_left": "goal_left"}


class PolicyNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("policy", **kwargs)
        P = ParameterDescriptor
        self.declare_parameter(
            "checkpoint",
            MAIN_DRIVER,
            P(
                description="policy checkpoint (.pt), by default the shipped main driver, memory.pt; read at start",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "landmark_checkpoint",
            LANDMARK_CHECKPOINT,
            P(description="landmark reader checkpoint (.pt) for decision landmarks; read at start", read_only=True),
        )
        self.declare_parameter(
            "stop_checkpoint",
            STOP_CHECKPOINT,
            P(
                description="stop-sign reader checkpoint (.pt) the stop_sign rule reads from; empty: no stop_sign rule "
                "among the default rules; read at start",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "rules",
            "default",
            P(
                description="the rules of the road under supervised and landmark decisions: default (stop_sign, "
                "red_light with a lamp-reader policy, lane_guard), none, or names from stop_sign, red_light, "
                "vehicle_ahead (keeps 4 m short of a vehicle in the car's path; off by default: it deadlocks with "
                "cars that wait for this one), lane_guard; a rule another decision mode cannot run is refused; "
                "read at start",
                read_only=True,
            ),
        )
        self.declare_parameter("threads", 1, ranged("torch threads for inference", 1, 64))
        self.declare_parameter(
            "input_timeout_s",
            1.0,
            ranged("wall seconds to wait for a frame's segmentation / odometry before braking on it", 0.01, 600.0),
        )
        self.declare_parameter(
            "longitudinal",
            "target_speed",
            choice(
                "pedals from the target-speed head (target_speed) or the control head's throttle/brake (direct); read at start",
                ("target_speed", "direct"),
                read_only=True,
            ),
        )
        self.declare_parameter(
            "agent", "", P(description="refuse a checkpoint of another agent (modelv2, noconditional, gcil, cil); empty = any")
        )
        self.declare_parameter(
            "decision",
            DEFAULT_DECISION,
            choice(
                "memory policy: network (the command head picks the branch), counted (a counted step of the "
                "instruction, 'the second right', takes the branch its count says), supervised (counted, "
                "and the car stops and says why on instruction/status when the instruction is done or cannot be "
                "followed) or landmarks, the default (supervised, and a step named by a building turns where the "
                "landmark reader sees it)",
                DECISION_MODES,
                read_only=True,
            ),
        )
        g = self.get_parameter
        self.runner = make_runner(
            RunnerConfig.build(
                g("checkpoint").value,
                g("decision").value,
                g("rules").value,
                longitudinal=g("longitudinal").value,
                agent=g("agent").value or None,
                landmark_checkpoint=g("landmark_checkpoint").value,
                stop_checkpoint=g("stop_checkpoint").value,
                threads=g("threads").value,
            )
        )
        needs = self.runner.needs
        self._needs = ("rgb", "seg", "odom") + tuple(n for n in (GUIDANCE, DEPTH, GROUND_TRUTH) if n in needs)
        self.pub_control = self.create_publisher(VehicleControl, "vehicle/control", RELIABLE)
        self.pub_pred = self.create_publisher(PolicyPrediction, "policy/prediction", RELIABLE)
        # the supervised memory policy tells the operator why it stopped, beside the encoder's answers
        self.pub_status = self.create_publisher(String, "instruction/status", RELIABLE)
        self.create_subscription(Image, "camera/rgb/image_raw", self._into("rgb"), CAMERA_QOS)
        self.create_subscription(Image, "perception/segmentation", self._into("seg"), SEG_QOS)
        self.create_subscription(Odometry, "vehicle/odometry", self._into("odom"), RELIABLE)
        self.create_subscription(InstructionEmbedding, "instruction/embedding", self._on_embedding, LATCHED)
        # the passenger's stop / wait / go on / cancel (sdv_language.dialogue), and the text they apply to
        self.hold = IntentHold()
        self._normalized: str | None = None
        self.create_subscription(InstructionIntent, "instruction/intent", self._on_intent, LATCHED)
        self.create_subscription(String, "instruction/normalized", self._on_normalized, LATCHED)
        if DEPTH in needs:
            self.create_subscription(Image, "camera/depth/image_raw", self._into(DEPTH), CAMERA_QOS)
        if GROUND_TRUTH in needs:
            self.create_subscription(GroundTruth, "sim/ground_truth", self._into(GROUND_TRUTH), RELIABLE)
        if TEXT in needs:  # the runner embeds the text itself (ModelV1)
            self.create_subscription(String, "instruction/text", self._on_text, LATCHED_TEXT)
        self.instruction_text: str | None = None
        self._reads_text = bool(getattr(self.runner, "needs_text", False))  # a memory policy reading the plan
        if GUIDANCE in needs:
            self.create_subscription(ExpertCommand, "expert/command", self._into(GUIDANCE), RELIABLE)
        self.create_timer(0.05, self._expire, clock=WALL)  # wall seconds, whatever use_sim_time says
        self.embedding: np.ndarray | None = None
        self.instruction_seq = 0  # instructions received; each prediction names the one it used
        self.embedding_identity: str | None = None
        self._frames: dict[int, dict] = {}
        # stamps answered lately and the control each got: a re-offered frame is answered
        # again with it (an answer published before town_sim had matched our publisher is
        # lost, and ignoring the re-offers then held both nodes on frame 0 for good)
        self._answered: OrderedDict[int, VehicleControl] = OrderedDict()
        self.counts = {"answered": 0, "missing_inputs": 0, "refused": 0, "superseded": 0, "re_answered": 0}
        self._said: set[str] = set()
        self.last: PolicyOutput | None = None
        self.paused = False  # a runner hosting several policies answers with one at a time
        self.get_logger().info(
            f"policy ready ({self.runner.agent}, {self.runner.path}; "
            f"{self.runner.width}x{self.runner.height}, encoder {self.runner.encoder_identity})"
        )

    def _once(self, text: str) -> None:
        if text not in self._said:
            self._said.add(text)
            self.get_logger().warning(text)

    def forget_instruction(self) -> None:
        """A new trip (the benchmark's next episode): no instruction is in force until one
        is understood, so a refused first instruction leaves the car standing."""
        self.embedding = None
        self.instruction_text = None
        self.hold.new_instruction()
        self.runner.new_trip()
        self.instruction_seq += 1

    def _on_normalized(self, msg: String) -> None:
        self._normalized = msg.data
        if self._reads_text:
            self.instruction_text = msg.data

    def _on_intent(self, msg: InstructionIntent) -> None:
        what = self.hold.on_intent(msg.intent, msg.seq, msg.instruction or None, self._normalized)
        if what == "cancel":
            # a comfortable stop, held until the next instruction (forgetting the embedding
            # would brake the car at once, with the full brake)
            self.hold.hold_until_new("cancel")
            self.get_logger().info("instruction cancelled by the passenger: stopping, waiting for the next one")
        elif what:
            self.get_logger().info(f"passenger: {self.hold.held or 'go on'} ({what})")

    def _on_text(self, msg: String) -> None:
        why = self.runner.set_instruction(msg.data)
        if why:
            self.get_logger().warning(f"instruction refused: {why}; the previous one stays in force")
        else:
            self.instruction_seq += 1

    def _on_embedding(self, msg: InstructionEmbedding) -> None:
        if TEXT in self.runner.needs:
            return  # the runner embeds the text itself
        emb = np.asarray(msg.embedding, np.float32)
        ident = encoder_of(msg)
        why = self.runner.check_embedding(emb, ident)
        if why:
            self._once(f"instruction embedding refused: {why}; braking until a usable one arrives")
        self.embedding, self.embedding_identity = emb, ident  # checked again per frame: the car brakes on it
        self.instruction_seq += 1  # the newest instruction is in force from the next frame
        self.hold.new_instruction()  # a new instruction releases a stop or a wait

    def _into(self, name: str) -> Callable[[Any], None]:
        """The subscription callback that files a stamped message as part `name` of its frame."""
        return lambda msg: self._part(msg.header.stamp, name, msg)

    def _part(self, stamp: Time, name: str, msg: Any) -> None:
        if self.paused:
            return
        k = ros_io.stamp_ns(stamp)
        if k in self._answered:
            if name == "odom":  # town_sim publishes odometry last in every offer
                self.counts["re_answered"] += 1
                self.pub_control.publish(self._answered[k])
            return  # a re-offered frame already answered: the same control, not a new step
        f = self._frames.setdefault(k, {"t": time.monotonic()})
        f[name] = msg
        if all(n in f for n in self._needs):
            del self._frames[k]
            # Older frames still incomplete will never be: town_sim waits for this one's
            # answer only, and the segmenter keeps the newest camera frame. Braked for
            # after a second, each was a "no seg" warning at every benchmark episode's
            # start (the frame of the reset before the one the episode runs from).
            for old in [o for o in self._frames if o < k]:
                del self._frames[old]
                self.counts["superseded"] += 1
            self._answer(k, stamp, f)

    def _expire(self) -> None:
        limit = self.get_parameter("input_timeout_s").value
        now = time.monotonic()
        for k in [k for k, f in self._frames.items() if now - f["t"] > limit]:
            f = self._frames.pop(k)
            missing = [n for n in self._needs if n not in f]
            self.counts["missing_inputs"] += 1
            self.get_logger().warning(
                f"frame {k * 1e-9:.1f} s: no {', '.join(missing)} within {limit} s; braking "
                f"({self.counts['missing_inputs']} so far)",
                throttle_duration_sec=5.0,
            )
            stamp = next(m.header.stamp for n, m in f.items() if n != "t")
            self._publish(k, stamp, braking(f"missing {', '.join(missing)}"))

    def _fit(self, img: np.ndarray, what: str, interpolation: int) -> np.ndarray:
        """An image of another size than the policy takes, resized to it (said once): a
        town_sim started with another camera size still drives the car. Only (H, W[, C])
        arrays of a plausible size are resized; anything else is left for the runner's
        checks to refuse."""
        want = (self.runner.height, self.runner.width)
        if img.ndim not in (2, 3) or img.shape[:2] == want or min(img.shape[:2]) < 1:
            return img
        self._once(
            f"{what} is {img.shape[1]}x{img.shape[0]}, this policy takes {want[1]}x{want[0]}: resizing every frame "
            f"(set town_sim's camera_width / camera_height to {want[1]} / {want[0]} to save the work)"
        )
        return cv2.resize(np.ascontiguousarray(img), (want[1], want[0]), interpolation=interpolation)

    def _answer(self, k: int, stamp: Time, f: dict) -> None:
        speed = 0.0
        try:
            rgb = ros_io.image_array(f["rgb"])
            if f["rgb"].encoding == "bgr8":
                rgb = rgb[:, :, ::-1]
            elif f["rgb"].encoding != "rgb8":
                raise ValueError(f"camera encoding {f['rgb'].encoding!r}, expected rgb8 or bgr8")
            seg = ros_io.image_array(f["seg"])
            if f["seg"].encoding != "mono8":
                raise ValueError(f"segmentation encoding {f['seg'].encoding!r}, expected mono8")
            rgb, seg = self._fit(rgb, "camera", cv2.INTER_AREA), self._fit(seg, "segmentation", cv2.INTER_NEAREST)
            pose = ros_io.odometry_pose(f["odom"])
            speed, yaw = pose[3], pose[2]
            frame = Frame(
                np.ascontiguousarray(rgb),
                seg,
                speed,
                yaw=yaw,
                t=k * 1e-9,
                embedding=self.embedding,
                identity=self.embedding_identity,
                key=self.instruction_seq,
                text=self.instruction_text,
            )
            guide = ros_io.expert_command_fields(f[GUIDANCE]) if GUIDANCE in f else {}
            if guide:
                frame.guidance = {k: guide.get(v) for k, v in GUIDE_KEYS.items()}
            if DEPTH in f:
                frame.depth = self._fit(ros_io.image_array(f[DEPTH]), "depth", cv2.INTER_NEAREST)
            if GROUND_TRUTH in f:
                tl = ros_io.parse_ground_truth(f[GROUND_TRUTH]).get("traffic_light", {})
                frame.light_state = LIGHT_INPUTS.index(tl.get("state")) if tl.get("state") in LIGHT_INPUTS else 0
        except (ValueError, TypeError) as exc:
            out = braking(str(exc))
        else:
            out = self.runner.act_on(frame)
        self._publish(k, stamp, out, float(speed) if isinstance(speed, (int, float)) else 0.0)

    def _publish(self, k: int, stamp: Time, out: PolicyOutput, speed: float = 0.0) -> None:
        tracker = getattr(self.runner, "tracker", None)
        out = self.hold.apply(out, speed, bool(getattr(tracker, "inside", False)))
        if out.ok:
            self.counts["answered"] += 1
        elif out.reason == "no instruction yet":
            self._once("no instruction yet: holding the brake")
        elif not out.reason.startswith("missing"):
            self.counts["refused"] += 1
            self.get_logger().warning(f"frame refused: {out.reason}; braking", throttle_duration_sec=5.0)
        self.last = out
        if out.notice:
            self.get_logger().info(f"told the operator: {out.notice}")
            self.pub_status.publish(
                String(
                    data=json.dumps(
                        {"source": "policy", "notice": out.notice, "stopped": out.stopped, "text": self.instruction_text}
                    )
                )
            )
        control = ros_io.control_msg(*(out.control if out.ok else BRAKE), stamp)
        self._answered[k] = control
        while len(self._answered) > 50:
            self._answered.popitem(last=False)
        self.pub_control.publish(control)
        self.pub_pred.publish(prediction_msg(out, stamp, self.instruction_seq))


def main(args: list[str] | None = None) -> None:
    run_node(PolicyNode, "policy", (PolicyCheckpointError, ValueError), args)


if __name__ == "__main__":
    main()
