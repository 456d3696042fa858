"""The stop a stop sign asks for: from the stop-sign reader's frames (readers/stop_sign.py)
and the car's speed, a standstill short of the sign's line, a wait, and going on.

A rule rather than a head: a stop sign asks for a complete stop (below 0.1 m/s within
10 m of the line, CARLA's rule, sdv_sim.infractions) and then for the car to go on, and
the one frame a Markovian policy sees at the line is the same before and after the stop.
The reader gives the distance while the sign is in view and the car's own odometry
carries it to the line after the sign has left the view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sdv_control.policy.rules.evidence import Evidence, Verdict, stop_verdict

SEE_P = 0.5  # the reader's P(stop sign ahead) from which a frame counts as seeing one
SEE_FRAMES = 3  # frames in a row before the car acts on a sign
LINE_BEFORE_SIGN_M = 2.0  # where to stand: this far short of the sign (which stands 0.5 m before the line)
TRUST_READS_FROM_M = 6.0  # nearer than this the odometry alone carries the distance: the sign
# leaves the view a few metres before the line and the reader's last reads grow (measured: a
# car 1 m from its stop read 1.6 m, and crossed the line at 0.7 m/s)
DECEL = 2.5  # m/s^2, the planned deceleration to the line
STAND_FRAMES = 8  # frames below STANDING_MPS before the car goes on (0.8 s)
SERVES_WITHIN_M = 8.0  # a stop nearer the sign than this serves it (the rule's zone is 10 m
# before the line, sdv_sim.infractions); one behind a car further back does not
STANDING_MPS = 0.05
PASSED_M = 4.0  # the line this far behind the car without a stop: the sign is given up
IGNORE_AFTER_M = 20.0  # driven after a stop before a sign is looked for again (the junction's own)
GO_M = 6.0  # after the stop, the first metres are driven at GO_SPEED at least
GO_SPEED = 2.5  # m/s: stood at the line with the sign in view, the policy's target-speed head
# asked for nothing (the frame is the same as before the stop) and the car stood for good
DT = 0.1


@dataclass
class StopSignRule:
    """The stop a stop sign asks for, from the reader's frames and the car's speed.

    Seen on `SEE_FRAMES` frames, a sign arms the rule with its distance (the reader's mean
    over the frames seeing it, refreshed while it is in view; after that the speed
    integrated each frame brings the car to it). While armed the car's speed is capped to
    what stops it `LINE_BEFORE_SIGN_M` short of the sign at `DECEL`; once it has stood for
    `STAND_FRAMES` the sign is served and the cap is off for the next `IGNORE_AFTER_M`
    (the served sign, glimpsed again from the line, is not a new one)."""

    armed: bool = False
    distance_m: float = math.inf  # to the sign, while armed
    stops: int = 0  # signs served since the trip began
    _seen: int = 0
    _standing: int = 0
    _reads: tuple = ()
    _ignore_m: float = 0.0  # metres still to drive before a sign is looked for again

    def reset(self) -> None:
        """A new trip: no sign is pending."""
        self.__init__()  # type: ignore[misc]

    def update(self, present_p: float, distance_m: float, speed: float) -> float:
        """One frame; returns the speed cap (m/s) the sign asks for, `inf` for none."""
        seeing = present_p > SEE_P
        self._seen = self._seen + 1 if seeing else 0
        if self._ignore_m > 0.0:
            self._ignore_m -= max(0.0, speed) * DT
            return math.inf
        if self.armed:
            self.distance_m -= max(0.0, speed) * DT
        if self._seen >= SEE_FRAMES:
            self._reads = (self._reads + (float(distance_m),))[-SEE_FRAMES:]
            read = sum(self._reads) / len(self._reads)
            # in view: the reader's distance; the odometry's when the reader is further
            # than the car can have come (one bad frame must not push the line away)
            if not self.armed:
                self.distance_m = read
            elif self.distance_m > TRUST_READS_FROM_M:
                self.distance_m = min(read, self.distance_m + 1.0)
            self.armed = True
        if not self.armed:
            return math.inf
        if self.distance_m < LINE_BEFORE_SIGN_M - PASSED_M:
            self.armed, self._reads = False, ()  # driven past without stopping: nothing more to do
            return math.inf
        if abs(speed) < STANDING_MPS and self.distance_m < SERVES_WITHIN_M:
            self._standing += 1
            if self._standing >= STAND_FRAMES:
                self.armed, self._standing, self._reads = False, 0, ()
                self._ignore_m, self._seen = IGNORE_AFTER_M, 0
                self.stops += 1
                return math.inf
            return 0.0  # stood: held there until served (the odometry's distance lags a little)
        else:
            self._standing = 0
        return math.sqrt(2.0 * DECEL * max(0.0, self.distance_m - LINE_BEFORE_SIGN_M))

    @property
    def going(self) -> bool:
        """Just served: the car pulls away from the line (the runner's floor on the target)."""
        return self._ignore_m > IGNORE_AFTER_M - GO_M

    def decel_needed(self, speed: float) -> float:
        """m/s^2 that stop the car from `speed` where it is to stand (0 unless armed). A
        speed cap alone is followed with a lag (the pedals close a speed error over a
        horizon), and the lag alone crossed the line at 0.7-0.9 m/s: the runner brakes
        with this once it reaches the planned deceleration."""
        if not self.armed:
            return 0.0
        room = self.distance_m - LINE_BEFORE_SIGN_M
        return speed * speed / (2.0 * room) if room > 0.05 else math.inf

    name = "stop_sign"

    def judge(self, ev: Evidence) -> Verdict:
        """One frame, from the stop-sign reader's reading in `ev` (no reading: no say)."""
        if ev.stop_sign_p is None:
            return Verdict(self.name)
        cap = self.update(ev.stop_sign_p, ev.stop_sign_m, ev.speed)
        return stop_verdict(self, cap, ev.speed, "stop sign")
