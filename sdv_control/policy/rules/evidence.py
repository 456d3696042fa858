"""What a rule of the road sees of one frame (`Evidence`) and what it says about it
(`Verdict`): one shape for every rule, so that a new rule is one class and one line in
the runner, not a field of the output and a branch of `act`.

A rule (the stop sign, the red light, the vehicle ahead, the lane guard) returns a speed
cap, the deceleration it needs to stop where it wants, whether it has just let the car
go from a standstill, steering (a steering rule), and what it acts on in words and
metres. combine.obey picks the pedals from the verdicts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class Verdict:
    """One rule's say on one frame. `cap_mps` inf and `decel_mps2` 0: nothing to say about
    the speed; `distance_m` is to what the rule acts on, while it acts (None otherwise)."""

    rule: str
    cap_mps: float = math.inf
    decel_mps2: float = 0.0
    going: bool = False
    steer: float | None = None  # a steering rule: the steering to drive
    steer_added: float = 0.0
    distance_m: float | None = None
    reason: str = ""

    @property
    def acting(self) -> bool:
        return self.distance_m is not None


@dataclass(frozen=True)
class Evidence:
    """What the rules may read of one frame: the segmentation, the car's speed and the
    steering the network (and any steering rule before) chose, the readers' and the
    network's readings, and where the car is in its junctions."""

    seg7: np.ndarray
    speed: float
    steer: float
    branch: str  # the branch driven this frame (LEFT, RIGHT, STRAIGHT, LANE_FOLLOW, STOP)
    turned_deg: float | None  # how far the car has turned from its last steady heading
    stop_sign_p: float | None = None  # the stop-sign reader: P(a sign ahead), its distance (m)
    stop_sign_m: float = math.inf
    light_present_p: float | None = None  # the lamp reader (policies with one)
    light_state_p: dict[str, float] | None = None
    light_m: float = math.inf
    junction_p: float = 0.0  # the in-junction head
    junction_command_p: float = 0.0  # the command head's P(a junction command)
    inside: bool = False  # the progress tracker: inside a junction


def stop_verdict(rule: Any, cap: float, speed: float, what: str) -> Verdict:
    """The verdict of a rule that stops the car short of something (`rule.armed`,
    `distance_m`, `decel_needed`, `going`, `name`): its cap, the deceleration it needs, and,
    while armed, the distance and `what` it stops for."""
    armed = bool(rule.armed)
    return Verdict(
        rule.name,
        cap,
        rule.decel_needed(speed),
        rule.going,
        distance_m=rule.distance_m if armed else None,
        reason=f"{what} {rule.distance_m:.1f} m ahead" if armed else "",
    )


class Rule(Protocol):
    """A rule of the road: `judge` once per frame (it may keep state), `reset` for a new trip."""

    name: str

    def reset(self) -> None: ...

    def judge(self, ev: Evidence) -> Verdict: ...
