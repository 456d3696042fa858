"""The stop a red light asks for, from the lamp reader's frames and the car's speed.

Why a rule beside the network: the memory policy reads the lamp reader's cue and its
target speed falls at red, but it falls to about 1 m/s, not to a standstill, and the car
creeps over the line (stage 6, operator suite: 1.05 m/s at the line, then 1.2-1.4 m/s
through the red; 3-6 red-light runs a suite, and in the operator and wrong suites each was
an episode lost). The same shape as the stop signs' (stop_reader.py): a target that must
reach zero and hold there is what the target-speed head, trained to regress speeds, does
worst. The lamp reader already says whether the governing light is within 25 m, its state
and how far its stop line is; this rule turns a red (or a yellow the car can still stop
for) into a stop 2 m short of the line, holds it while the light stays red, and lets go
when the reader reads green, or reads no light any more. It does not push the car away
at green (the stop-sign rule does): the network reads the green itself and pulled away
within a second in every stop looked at, and a floor on its target speed would also
override its yielding to an oncoming car on a left turn.

Pure Python (no torch, no rclpy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sdv_control.policy.rules.evidence import Evidence, Verdict, stop_verdict

SEE_P = 0.5  # P(present) x P(red) (or a yellow the car can stop for) from which a frame is a red
SEE_FRAMES = 3  # frames in a row before the car acts on a red
GO_FRAMES = 2  # frames of green (P(present) x P(green) > SEE_P) that release the stop
LOST_FRAMES = 5  # frames without a light read that release it (passed, or never there)
STAND_BEFORE_LINE_M = 2.0  # where the car's front stands: this far short of the stop line. The
# expert stands 1 m short; the lamp reader's distance errs by 1.3 m on average (its card) and
# long rather than short (a car at 8 m/s read 16.7 m for 12.3 and stood 0.6 m past the line)
TRUST_READS_FROM_M = 4.0  # nearer than this the odometry alone carries the distance to the line
DECEL = 2.5  # m/s^2, the planned deceleration to the stop
YELLOW_DECEL = 4.0  # a yellow is stopped for only if this stops the car before the line (the expert's rule)
MAX_DECEL = 5.0  # a red first seen where more than this is needed is driven through (stopping inside is worse)
STANDING_MPS = 0.05
DT = 0.1


@dataclass
class RedLightRule:
    """Armed after `SEE_FRAMES` red frames with the line's distance (the reader's mean over
    them, refreshed while it is further than `TRUST_READS_FROM_M`; nearer, the car's own
    speed integrated each frame), it caps the speed to what stops the car
    `STAND_BEFORE_LINE_M` short of the line at `DECEL`, and holds the car there until
    `GO_FRAMES` green frames or `LOST_FRAMES` frames without a light. The distance is the
    shortest of the reader's last reads, and later reads may only bring the line nearer:
    the reader errs long."""

    armed: bool = False
    distance_m: float = math.inf  # to the stop line, while armed
    stops: int = 0  # reds stood at since the trip began
    _seen: int = 0
    _green: int = 0
    _lost: int = 0
    _stood: bool = False
    _reads: tuple = ()

    def reset(self) -> None:
        """A new trip: no red is pending."""
        self.__init__()  # type: ignore[misc]

    def update(self, present_p: float, state_p: dict[str, float], distance_m: float, speed: float) -> float:
        """One frame: the reader's P(light present), its state probabilities
        (red / yellow / green) and the line's distance; returns the speed cap (m/s) the
        light asks for, `inf` for none."""
        speed = max(0.0, speed)
        red = present_p * state_p.get("red", 0.0)
        yellow = present_p * state_p.get("yellow", 0.0)
        green = present_p * state_p.get("green", 0.0)
        can_stop = speed * speed / (2.0 * YELLOW_DECEL) < max(0.0, distance_m - STAND_BEFORE_LINE_M)
        stopping = red > SEE_P or (yellow > SEE_P and (can_stop or self.armed))
        self._seen = self._seen + 1 if stopping else 0
        self._green = self._green + 1 if green > SEE_P else 0
        self._lost = self._lost + 1 if present_p < SEE_P else 0
        # the last reads of a red, each brought forward by what the car has driven since
        self._reads = tuple(r - speed * DT for r in self._reads[-(SEE_FRAMES - 1) :]) if stopping else ()
        if stopping:
            self._reads += (float(distance_m),)
        if self.armed:
            self.distance_m -= speed * DT
            if self._green >= GO_FRAMES or self._lost >= LOST_FRAMES:
                self.stops += int(self._stood)
                self.armed, self._stood, self._reads = False, False, ()
                return math.inf
        if self._seen >= SEE_FRAMES:
            read = min(self._reads)
            if not self.armed:
                room = read - STAND_BEFORE_LINE_M
                if room <= 0.05 or speed * speed / (2.0 * room) > MAX_DECEL:
                    return math.inf  # too late to stop before the line: through it, not inside it
                self.distance_m, self.armed = read, True
            elif self.distance_m > TRUST_READS_FROM_M:
                self.distance_m = min(read, self.distance_m)
        if not self.armed:
            return math.inf
        if speed < STANDING_MPS:
            self._stood = True
        return math.sqrt(2.0 * DECEL * max(0.0, self.distance_m - STAND_BEFORE_LINE_M))

    @property
    def going(self) -> bool:
        """Never: at green the network's own target pulls the car away (module docstring)."""
        return False

    def decel_needed(self, speed: float) -> float:
        """m/s^2 that stop the car from `speed` where it is to stand (0 unless armed); the
        runner brakes with it once it reaches the planned deceleration (a cap alone is
        followed with a lag, stop_sign.StopSignRule.decel_needed)."""
        if not self.armed:
            return 0.0
        room = self.distance_m - STAND_BEFORE_LINE_M
        return speed * speed / (2.0 * room) if room > 0.05 else math.inf

    name = "red_light"

    def judge(self, ev: Evidence) -> Verdict:
        """One frame, from the lamp reader's reading in `ev` (a policy without one: no say)."""
        if ev.light_present_p is None or ev.light_state_p is None:
            return Verdict(self.name)
        cap = self.update(ev.light_present_p, ev.light_state_p, ev.light_m, ev.speed)
        return stop_verdict(self, cap, ev.speed, "red light, line")
