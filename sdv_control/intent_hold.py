"""The passenger's control intents applied to whatever the policy would do: "stop" and
"wait" bring the car to a standstill at a comfortable deceleration and hold it there
until "go on" (resume) or a new instruction; "cancel" does the same until a new
instruction ("go on" has nothing to go on with).

Pure (no rclpy, no torch): the policy node and the expert node each keep one
`IntentHold`, tell it each message on instruction/intent and each new instruction, and
pass every frame's output through `apply` (a PolicyOutput) or `apply_control` (a steer,
throttle, brake triple). A stop said inside a junction is carried out once the car is out
of the junction box, so it never stands across the crossing traffic.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from sdv_sim.dynamics import VehicleParams

COMFORT_DECEL = 2.5  # m/s^2: a firm but comfortable stop (a hard brake is 7)
STANDING_BRAKE = 0.6  # held at a standstill (as the policies hold the brake)
CAR = VehicleParams()


def stopping_pedals(speed: float, vp: VehicleParams = CAR) -> tuple[float, float]:
    """(throttle, brake) that slow the car at COMFORT_DECEL, through its brake and
    resistance figures; held braked once it is (nearly) standing."""
    v = max(0.0, float(speed))
    if v < 0.3:
        return 0.0, STANDING_BRAKE
    resist = vp.rolling + vp.drag * v * v
    return 0.0, max(0.0, min(1.0, (COMFORT_DECEL - resist) / vp.max_brake))


@dataclass
class IntentHold:
    held: str | None = None  # stop | wait
    last_seq: int = 0

    def on_intent(self, name: str, seq: int, about: str | None, instruction_text: str | None) -> str | None:
        """One instruction/intent message (its intent, its number, the instruction it was
        said about or None); returns what to do: 'hold', 'release', 'cancel' or None (an
        unknown, repeated or stale intent: one about another instruction than the one in
        force, such as a latched intent a late-started node receives)."""
        if seq <= self.last_seq:
            return None
        self.last_seq = seq
        if about is not None and instruction_text is not None and about != instruction_text:
            return None
        if name in ("stop", "wait"):
            self.held = name
            return "hold"
        if name == "resume":
            self.held = None
            return "release"
        if name == "cancel":
            self.held = None
            return "cancel"
        return None

    def hold_until_new(self, why: str = "cancel") -> None:
        """Held until the next instruction (a driver without an instruction to forget)."""
        self.held = why

    def apply_control(self, control: tuple[float, float, float], speed: float, inside_junction: bool = False):
        if self.held is None or inside_junction:
            return control
        return (control[0], *stopping_pedals(speed))

    def new_instruction(self) -> None:
        self.held = None

    def apply(self, out: Any, speed: float, inside_junction: bool = False) -> Any:
        """A policy's frame output (sdv_control.policy.runtime.runner.PolicyOutput) under the hold:
        its own steering, the pedals of a comfortable stop (held at a standstill), and why."""
        if self.held is None or not out.ok:
            return out
        if inside_junction:
            return replace(out, stopped=f"{self.held}: once out of the junction")
        throttle, brake = stopping_pedals(speed)
        return replace(out, throttle=throttle, brake=brake, target_speed=0.0, stopped=f"{self.held}: as you asked")
