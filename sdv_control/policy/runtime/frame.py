"""One frame as every runner takes it, and what a runner says it needs: the policy node,
the in-process closed loop and the benchmark hand a runner a `Frame` and get a
PolicyOutput, whichever network is behind it (ModelV2 and its baselines, the memory
policy, ModelV1), so none of them branches on the kind of runner."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

# the inputs a runner can need beyond the camera, the segmentation and the odometry
GUIDANCE = "guide"  # the route advisor's command or goal (the privileged baselines)
DEPTH = "depth"  # the depth image (ModelV1)
GROUND_TRUTH = "gt"  # the simulator's traffic-light state (ModelV1, privileged as in the thesis)
TEXT = "text"  # the instruction's raw text, embedded by the runner itself (ModelV1)


@dataclass
class Frame:
    """rgb (H, W, 3) uint8, seg7 (H, W) 7-class ids, speed m/s, yaw rad (map frame), t s
    (the frame's stamp), and what only some runners read: `guidance` ({"command_id"} or
    {"goal_forward", "goal_left"}), `depth` (H, W) m, `light_state` (modelv1.LIGHT_INPUTS
    index); the instruction as the encoder gave it: `embedding`, the encoder's `identity`,
    a `key` that changes with each new instruction and its normalised `text`."""

    rgb: np.ndarray
    seg7: np.ndarray
    speed: float
    yaw: float | None = None
    t: float | None = None
    guidance: dict | None = None
    depth: np.ndarray | None = None
    light_state: int = 0
    embedding: np.ndarray | None = None
    identity: str | None = None
    key: object = None
    text: str | None = None


class Runner(Protocol):
    """What the node and the closed loop use of a runner."""

    agent: str
    path: str
    width: int
    height: int
    encoder_identity: str | None
    needs: frozenset[str]  # of GUIDANCE, DEPTH, GROUND_TRUTH, TEXT

    def act_on(self, frame: Frame) -> Any: ...

    def new_trip(self) -> None: ...

    def set_instruction(self, text: str) -> str | None: ...

    def check_embedding(self, embedding: np.ndarray | None, identity: str | None) -> str | None: ...
