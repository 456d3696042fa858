"""Progress through an instruction: the explicit memory of the `memory` policy.

ModelV2 is Markovian (thesis chapter 6): one frame does not say whether the junction it
was told to skip is already behind it, so "take the second right" and "..., then turn
left" are guesses. The memory policy keeps a small, explicit progress state instead of
a recurrent core, for three reasons measured or forced here:

- it is learnable from frames: the network itself says when the car is inside a junction
  and which sides the junction offers (heads trained on the route's junctions), and the
  manoeuvre made through a junction is read from the car's own yaw, so no map or route
  is needed at run time;
- it is inspectable: the policy publishes it (junctions passed, turns made, the step of
  a two-step instruction) and an operator can see why the car turns where it does;
- it trains on single frames: a recurrent core over sequences would need every frame of
  a sequence through the vision block per sample, which on 2 CPU cores costs an order
  of magnitude more training time for the same number of decisions seen.

The state is a list of the junctions passed since the instruction arrived, each with
the manoeuvre made and the sides it offered. `progress_features` turns that list into
the network's input, the same function in training (from the route) and at run time
(from `ProgressTracker`), so the two cannot drift apart.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

SIDE_LEAD_M = 15.0  # side labels cover the last metres before the stop line and the junction
AT_JUNCTION_P = 0.5  # the in-junction head's reading from which a car is at (or still in) a junction
TURN_YAW_RAD = 0.6  # yaw change through a junction that counts as a turn (about 34 degrees)
# A passage counts as a junction only where the command head's probability of a junction
# command (LEFT, RIGHT, STRAIGHT), averaged over its approach and inside, is above this;
# else it was a bend of the road (one way on), which the route does not count either.
JUNCTION_COMMAND_P = 0.5
APPROACH_FRAMES = 15  # frames before the entry that vouch for a junction
# frames after a passage's exit in which the command head is not believed: leaving a
# bend, it read the instruction's LEFT while the paved corner was still in view, and the
# supervisor's `no_such_turn` stopped the car on the open road (kinds suite); the next
# junction is tens of metres on
EXIT_QUIET_FRAMES = 10
# A bend is driven with the turn branch of the way it bends, read from the yaw turned
# since the last steady heading: from BEND_TURN_MIN_DEG (a lane's wobble stays below it)
# up to BEND_TURN_MAX_DEG, where the car is nearly square with the road it turns into
# (a town's bends join perpendicular roads, sdv_sim.town_generator). STEADY_FRAMES frames
# within STEADY_SPREAD_DEG make a heading steady.
BEND_TURN_MIN_DEG = 12.0
BEND_TURN_MAX_DEG = 82.0
STEADY_FRAMES = 10
STEADY_SPREAD_DEG = 3.0


@dataclass(frozen=True)
class JunctionPassed:
    manoeuvre: str  # LEFT | RIGHT | STRAIGHT
    offers_left: bool
    offers_right: bool


def _one_hot(k: int, n: int) -> list[float]:
    v = [0.0] * n
    v[min(max(k, 0), n - 1)] = 1.0
    return v


def progress_features(passed: list[JunctionPassed] | tuple[JunctionPassed, ...]) -> np.ndarray:
    """(17,) float32: turns made (0, 1, 2+), junctions passed (0..3+), and since the last
    turn (the start of a two-step instruction's second step): junctions passed (0..3+),
    junctions that offered a left (0..2+) and a right (0..2+)."""
    turns = [i for i, j in enumerate(passed) if j.manoeuvre != "STRAIGHT"]
    since = list(passed[turns[-1] + 1 :]) if turns else list(passed)
    f = (
        _one_hot(len(turns), 3)
        + _one_hot(len(passed), 4)
        + _one_hot(len(since), 4)
        + _one_hot(sum(j.offers_left for j in since), 3)
        + _one_hot(sum(j.offers_right for j in since), 3)
    )
    return np.asarray(f, np.float32)


def manoeuvre_of(yaw_change: float) -> str:
    """LEFT for a counter-clockwise turn (the map's yaw grows to the left)."""
    if yaw_change > TURN_YAW_RAD:
        return "LEFT"
    if yaw_change < -TURN_YAW_RAD:
        return "RIGHT"
    return "STRAIGHT"


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class ProgressTracker:
    """Counts junctions from the network's in-junction head, with hysteresis: entered
    after `enter_frames` frames above `enter_p`, left after `exit_frames` frames below
    0.5. The sides a junction offered are the mean of the side heads over the frames
    before and inside it; the manoeuvre is the yaw turned from entry to exit. (Measured
    in closed loop: a side road's mouth gave two frames at 0.65 on a straight road, the
    junctions themselves 0.9-1.0 for ten frames or more.)

    A bend of the road is not a junction: the route has no choice there and training
    counted none, but a bend's paved corner looks like a junction to the in-junction
    and side heads (0.99 and both sides at a town's corner, stage 6). Counted as the
    junction of "turn left at the next intersection", it made the supervisor's `done`
    stop the car 16-28 m before the real one (4 blocked endings of the 60-episode set).
    The command head tells them apart: trained on the expert's commands, it says
    LANE_FOLLOW up to a bend. Measured over the passages of 48 in-process episodes on
    unseen towns (stage 6, supervised, 24 per family): its junction-command probability
    averaged over the last 15 frames before the entry was 0.99 or more at all 49
    junctions and 0.00-0.29 at all 6 bends (over approach and inside together the
    margin is narrower, 0.77 against 0.43: the head returns to LANE_FOLLOW before the
    tracker's exit). A passage whose approach is below `JUNCTION_COMMAND_P` is counted
    in `bends`, not in `passed`."""

    enter_frames: int = 3
    exit_frames: int = 3
    enter_p: float = 0.75
    passed: list[JunctionPassed] = field(default_factory=list)
    inside: bool = False
    last_p: float = 0.0  # the in-junction head's reading on the latest frame
    bends: int = 0  # passages the command head did not vouch for (a bend of the road)
    since_exit: int = 1_000_000  # frames since the last passage (junction or bend) ended
    _run: int = 0
    _yaw_turned: float = 0.0
    _last_yaw: float | None = None
    _sides: deque = field(default_factory=lambda: deque(maxlen=30))  # (left, right) of the last frames
    _approach: deque = field(default_factory=lambda: deque(maxlen=APPROACH_FRAMES))  # junction-command p
    _evidence: list = field(default_factory=list)  # junction-command p of the approach to the passage under way
    _headings: deque = field(default_factory=lambda: deque(maxlen=STEADY_FRAMES))  # yaw of the last frames
    _steady_yaw: float | None = None  # the last heading held for STEADY_FRAMES outside a bend

    def reset(self) -> None:
        """A new instruction: nothing of it has been driven yet."""
        self.passed, self.inside, self._run, self.bends = [], False, 0, 0
        self._yaw_turned = 0.0
        self._sides.clear()
        self._approach.clear()
        self._evidence = []

    def update(
        self, in_junction_p: float, left_p: float, right_p: float, yaw: float, junction_command_p: float = 1.0
    ) -> JunctionPassed | None:
        """One frame; returns the junction just left, if this frame left one.
        `junction_command_p`: the command head's probability of LEFT, RIGHT or STRAIGHT on
        this frame (its own reading, before any counted branch); 1.0 where it is unknown
        counts every passage."""
        d_yaw = 0.0 if self._last_yaw is None else wrap(yaw - self._last_yaw)
        self._last_yaw = yaw
        self._headings.append(float(yaw))
        if (
            not self.in_bend
            and len(self._headings) == STEADY_FRAMES
            and max(abs(wrap(h - yaw)) for h in self._headings) < math.radians(STEADY_SPREAD_DEG)
        ):
            self._steady_yaw = float(yaw)
        self.last_p = float(in_junction_p)
        self._sides.append((left_p, right_p))
        above = in_junction_p > AT_JUNCTION_P
        self.since_exit += 1
        if not self.inside:
            self._approach.append(float(junction_command_p))
            self._run = self._run + 1 if in_junction_p > self.enter_p else 0
            if self._run >= self.enter_frames:
                self.inside, self._run, self._yaw_turned = True, 0, 0.0
                self._evidence = list(self._approach)
            return None
        self._yaw_turned += d_yaw
        self._run = self._run + 1 if not above else 0
        if self._run < self.exit_frames:
            return None
        self.inside, self._run, self.since_exit = False, 0, 0
        self._approach.clear()
        if not self.vouched:
            self.bends += 1
            self._sides.clear()
            return None
        sides = np.asarray(self._sides)
        j = JunctionPassed(manoeuvre_of(self._yaw_turned), bool(sides[:, 0].mean() > 0.5), bool(sides[:, 1].mean() > 0.5))
        self.passed.append(j)
        self._sides.clear()
        return j

    @property
    def vouched(self) -> bool:
        """Whether the passage under way (or just left) is a junction by the command head's
        account: its junction-command probability over the frames before the entry (the
        entry's own frames among them, so there are always some)."""
        return bool(self._evidence) and float(np.mean(self._evidence)) > JUNCTION_COMMAND_P

    @property
    def in_bend(self) -> bool:
        """Inside a passage the command head did not vouch for, or just out of one: the
        road bends and there is nothing to decide (the route's command there is
        LANE_FOLLOW)."""
        return not self.vouched and (self.inside or self.since_exit < EXIT_QUIET_FRAMES)

    @property
    def bend_branch(self) -> str | None:
        """LEFT or RIGHT while the car is turning through a bend, the way the road bends,
        else None. A bend is a passage the command head did not vouch for (`in_bend`), or,
        where the in-junction head never fired, any turn the car makes while the command
        head says no junction is near. Driven with LANE_FOLLOW, as the route labels a
        bend, the policy ended its turn some 20 degrees early where a building's paved
        apron lay beside the bend's exit (the in-junction head read the apron as a
        junction) and left the road at the edge line, or went wide out of a bend and
        crossed the centre line (4 of the wrong suite's 5 unsafe endings, all at a town's
        corner); the turn branches, trained on the 90-degree connectors of junctions,
        finish the turn. The direction is the car's own yaw turned since its last steady
        heading; nothing of the map is used."""
        unseen_bend = (
            not self.inside
            and bool(self._approach)
            and self._approach[-1] < JUNCTION_COMMAND_P
            and self.since_exit >= EXIT_QUIET_FRAMES
        )
        return self.turning if self.in_bend or unseen_bend else None

    def turned_at(self, yaw: float) -> float | None:
        """Degrees from the last steady heading to `yaw` (the car's yaw on this frame, before
        `update` takes it), positive to the left; None before the car has held one."""
        if self._steady_yaw is None:
            return None
        return math.degrees(wrap(float(yaw) - self._steady_yaw))

    @property
    def turned(self) -> float | None:
        """Degrees from the last steady heading to the last yaw `update` took, positive to
        the left; None before the car has held a heading."""
        return None if self._last_yaw is None else self.turned_at(self._last_yaw)

    @property
    def turning(self) -> str | None:
        """LEFT or RIGHT while the car is between BEND_TURN_MIN_DEG and BEND_TURN_MAX_DEG
        of yaw from its last steady heading, else None (also before it has held one)."""
        turned = self.turned
        if turned is None:
            return None
        if BEND_TURN_MIN_DEG < turned < BEND_TURN_MAX_DEG:
            return "LEFT"
        if -BEND_TURN_MAX_DEG < turned < -BEND_TURN_MIN_DEG:
            return "RIGHT"
        return None

    def forget_heading(self) -> None:
        """The car was put somewhere else: no heading of before is its reference."""
        self._last_yaw, self._steady_yaw = None, None
        self._headings.clear()

    @property
    def at_junction(self) -> bool:
        """Inside a junction, or on its threshold: the head already reads the car as in it
        (its label starts at the stop line) while the hysteresis has not yet counted it.
        A change of mind spoken at the stop line lands here (wrong suite, stage 5: only 1
        of 7 such corrections found the tracker inside; the others began the new turn from
        inside the junction)."""
        return self.inside or self.last_p > AT_JUNCTION_P

    def features(self) -> np.ndarray:
        return progress_features(self.passed)

    def sides_now(self, frames: int = 5) -> tuple[bool, bool]:
        """Whether the junction ahead (or being crossed) offers a left / a right: the side
        heads over the last frames."""
        if not self._sides:
            return False, False
        s = np.asarray(list(self._sides)[-frames:])
        return bool(s[:, 0].mean() > 0.5), bool(s[:, 1].mean() > 0.5)

    def side_probs(self, frames: int = 5) -> tuple[float, float]:
        """The side heads' mean probabilities over the last frames (0.5, 0.5: nothing seen)."""
        if not self._sides:
            return 0.5, 0.5
        s = np.asarray(list(self._sides)[-frames:])
        return float(s[:, 0].mean()), float(s[:, 1].mean())

    def summary(self) -> dict:
        """What the policy publishes: junctions passed since the instruction, turns made,
        and the step of a two-step instruction it is on (1 until the first turn)."""
        turns = sum(j.manoeuvre != "STRAIGHT" for j in self.passed)
        return {
            "junctions_passed": len(self.passed),
            "turns_made": turns,
            "step": min(turns, 1) + 1,
            "in_junction": self.inside,
            "manoeuvres": [j.manoeuvre for j in self.passed],
            "bends": self.bends,
        }


def plan_steps(plan: np.ndarray) -> list[dict]:
    """The steps of an instruction plan (sdv_language.plan): direction, and the junction
    count, the side count or a building naming the place."""
    from sdv_language.plan import STEP_DIM

    steps = []
    for k in range(2 if plan[-1] else 1):
        f = plan[k * STEP_DIM : (k + 1) * STEP_DIM]
        if not f[:3].any():
            break
        steps.append(
            {
                "direction": ("LEFT", "RIGHT", "STRAIGHT")[int(f[:3].argmax())],
                "junctions": int(f[3:6].argmax()) + 1 if f[3:6].any() else None,
                "sides": int(f[6:9].argmax()) + 1 if f[6:9].any() else None,
                "building": bool(f[9]),
            }
        )
    return steps


def _offers(j: JunctionPassed, direction: str) -> bool:
    return j.offers_left if direction == "LEFT" else j.offers_right if direction == "RIGHT" else True


def steps_done(plan: np.ndarray, passed: list[JunctionPassed]) -> tuple[int, int] | None:
    """(steps of the plan completed over the junctions passed, index into `passed` where
    the step in force began), or None when that cannot be told from the count ("straight
    at the red house": a straight building step's end is not in the count).

    A counted step ends at its junction, a building step with a turn at the first
    junction passed with that turn."""
    steps = plan_steps(plan)
    step, start = 0, 0
    for i, j in enumerate(passed):
        if step >= len(steps):
            break
        s = steps[step]
        since = passed[start : i + 1]
        if s["junctions"] is not None:
            done = len(since) == s["junctions"]
        elif s["sides"] is not None:
            done = _offers(j, s["direction"]) and sum(_offers(p, s["direction"]) for p in since) == s["sides"]
        elif s["direction"] != "STRAIGHT":
            done = j.manoeuvre == s["direction"]
        else:
            return None
        if done:
            step, start = step + 1, i + 1
    return step, start


def counted_decision(
    plan: np.ndarray,
    passed: list[JunctionPassed],
    offers_left: bool,
    offers_right: bool,
    building_here: bool | None = None,
) -> str | None:
    """What the plan asks for at the next junction when the step in force is counted
    ("the second junction", "the third right", "the next intersection"): its direction at
    the counted junction, STRAIGHT before it. A step named by a building is decided the
    same way when `building_here` says whether the named building stands at the junction
    ahead (the landmark reader's verdict): its direction there, STRAIGHT before. None when
    a building step has no verdict (the network decides), when a building step's end
    cannot be told, or when every step is done."""
    steps = plan_steps(plan)
    got = steps_done(plan, passed)
    if got is None or got[0] >= len(steps):
        return None
    s, since = steps[got[0]], passed[got[1] :]
    now = JunctionPassed("STRAIGHT", offers_left, offers_right)
    if s["junctions"] is not None:
        return s["direction"] if len(since) + 1 == s["junctions"] else "STRAIGHT"
    if s["sides"] is not None:
        hit = _offers(now, s["direction"]) and sum(_offers(p, s["direction"]) for p in since) + 1 == s["sides"]
        return s["direction"] if hit else "STRAIGHT"
    if s["building"] and building_here is not None:
        return s["direction"] if building_here else "STRAIGHT"
    return None
