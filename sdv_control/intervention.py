"""A safety driver for on-policy data (DAgger with expert interventions, as HG-DAgger).

Behaviour cloning trains on the expert's states only, so a learned driver that drifts
half a metre after a turn is somewhere it has never been shown and keeps drifting
(closed-loop failures here: 8 of 10 collisions were a slow drift over the edge line into
a building, after a turn). DAgger lets the learner drive and records the expert's clean
labels on the states the learner itself visits. Letting it drive unchecked would end most
episodes off the road, where the expert's route is no longer driveable and the memory
policy's progress labels (re-planned from the route) no longer hold, so the expert takes
the wheel, as a safety driver does, when the car leaves the route's lane, when the learner
would drive on where the expert stops hard (a red light, a stop sign, a car ahead, a
junction to yield at), or when the learner sits still where the expert would go; it
hands back once things have been calm for `hold_frames`. Every frame keeps the expert's
label; which of the two drove is recorded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# the expert slows for these; a learner that does not is about to run a light or hit something
STOP_REASONS = ("red_light", "yellow_light", "stop_sign", "yield", "lead_vehicle", "destination")


@dataclass(frozen=True)
class Controls:
    steer: float
    throttle: float
    brake: float


@dataclass
class Intervention:
    """Per frame: who drives. `decide` is fed the learner's control, the expert's clean
    control and what the expert knows about the car against its route."""

    max_lateral_m: float = 0.9  # the car's side touches the edge line at about 0.85 m
    max_heading_rad: float = 0.5
    overspeed_mps: float = 1.5  # the expert wants to be this much slower, for a STOP_REASON
    stall_frames: int = 30  # 3 s standing while the expert would drive
    hold_frames: int = 15  # the expert keeps the wheel 1.5 s after the trigger cleared
    expert_driving: bool = False
    reason: str = ""
    _calm: int = 0
    _stalled: int = 0
    frames: dict[str, int] = field(default_factory=lambda: {"learner": 0, "expert": 0})
    takeovers: dict[str, int] = field(default_factory=dict)

    def reset(self) -> None:
        self.expert_driving, self.reason, self._calm, self._stalled = False, "", 0, 0
        self.frames = {"learner": 0, "expert": 0}
        self.takeovers = {}

    def trigger(
        self,
        learner: Controls,
        expert: Controls,
        speed: float,
        lateral_m: float,
        heading_error: float,
        reason: str,
        target: float,
    ) -> str:
        """Why the expert must drive this frame ('' when the learner may)."""
        if abs(lateral_m) > self.max_lateral_m:
            return "off_lane"
        if abs(heading_error) > self.max_heading_rad:
            return "heading"
        if reason in STOP_REASONS and target < speed - self.overspeed_mps and learner.throttle > learner.brake:
            return "would_not_stop"
        going = expert.throttle > 0.3 and expert.brake < 0.1
        self._stalled = self._stalled + 1 if speed < 0.3 and learner.throttle < 0.1 and going else 0
        if self._stalled >= self.stall_frames:
            return "stalled"
        return ""

    def decide(
        self,
        learner: Controls,
        expert: Controls,
        speed: float,
        lateral_m: float,
        heading_error: float,
        reason: str,
        target: float,
    ) -> Controls:
        why = self.trigger(learner, expert, speed, lateral_m, heading_error, reason, target)
        if why:
            if not self.expert_driving:
                self.takeovers[why] = self.takeovers.get(why, 0) + 1
            self.expert_driving, self.reason, self._calm = True, why, 0
        elif self.expert_driving:
            # hand back only once the car is near the lane centre and going the route's way
            # and not while the expert stands for a light, a sign or a car ahead
            holding = reason in STOP_REASONS and target < 0.5
            calm = abs(lateral_m) < 0.3 and abs(heading_error) < 0.1 and not holding
            self._calm = self._calm + 1 if calm else 0
            if self._calm >= self.hold_frames:
                self.expert_driving, self.reason, self._stalled = False, "", 0
        who = "expert" if self.expert_driving else "learner"
        self.frames[who] += 1
        return expert if self.expert_driving else learner

    def summary(self) -> dict:
        n = sum(self.frames.values())
        return {
            "frames": dict(self.frames),
            "expert_fraction": round(self.frames["expert"] / n, 4) if n else 0.0,
            "takeovers": dict(self.takeovers),
        }
