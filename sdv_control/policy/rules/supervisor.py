"""When the memory policy stops instead of guessing: the instruction is done, asks for a
turn the junction ahead does not offer, or names a place that has not come.

The network follows whatever it is told, and a wrong instruction is still followed: in
the benchmark's wrong suite the counted memory policy drove on for 40 s after a turn it
could not make or a landmark the town does not have, and 12 of 16 episodes ended unsafe
(off the road into a building, kerbs, lights and signs run on the way). A person driving
a taxi does not roam when the passenger's directions run out or cannot be followed: they
stop and ask. The supervisor does that from what the policy itself knows, no map:

- `done`: every step of the instruction's plan is behind the car (progress.steps_done
  over the junctions its own junction head counted) with every turn it asked for driven,
  the car is `DONE_AFTER_M` past the last junction it passed (a route's goal lies at
  most 30 m along its last junction's exit road; the margin covers the tracker seeing the
  exit late), and a further junction comes up or `DONE_ALWAYS_M` have been driven, or
  sooner (`ARRIVED_AFTER_M`) where the command head says STOP and the car stands;
- `no_such_turn`: the branch about to be driven is a left or right and the network's
  side heads say the junction ahead offers no such side; except where the step is named
  by a building and the command head chose the turn: the place of a turn offers that
  turn, so a junction without it is not the place and the car drives on (`avoid`: the
  runner takes the command head's best other branch through this junction). Stopping
  there halted 2 of 16 valid episodes of sdv-closed-loop on validation towns before the
  first junction, the named building further on;
- `not_found`: a step named by a building has not turned after `search_junctions`
  junctions (an episode's place is at most the third junction of its step);

In each case the car brakes to a stop in its lane, says why once (`notice`), and stays
until a new instruction arrives. `no_such_turn` and `not_found` act only where the
network says a junction is near (its command head on a junction command for
`NEAR_FRAMES` frames) and never inside one nor in the first `EXIT_QUIET_FRAMES` after
one; `no_such_turn` not at a junction whose side was read as there on `SEEN_FRAMES`
frames of the approach. Measured on the 8,912 frames of
bags/policy_val (unseen towns, every second frame) with the shipped memory network: the
command head is on a junction command in 93% of the frames within 15 m of a stop line
and 1.2% of the frames farther away, but in closed loop the far ones came in runs where
the road crosses a node without a junction, so `done` does not stop on that alone
before `DONE_AFTER_M`.

Pure (no torch, no rclpy): the runner feeds it one frame at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sdv_control.policy.rules.progress import EXIT_QUIET_FRAMES, JunctionPassed, ProgressTracker, plan_steps, steps_done

SIDE_ABSENT_P = 0.25  # side head mean below this over the last frames: the side is not there
SIDE_PRESENT_P = 0.5


def is_t_from_stem(offered: tuple[float, float, float]) -> bool:
    """The landmark reader's (left, right, straight) say: a T seen from its stem, both
    sides and no way on. Both sides, not one: the reader never saw a road's corner in
    training (it reads junction approaches), and at corners it says one side and no
    straight; a first rule on one side stopped cars at corners of the kinds suite."""
    left, right, straight = offered
    return straight < SIDE_ABSENT_P and min(left, right) > SIDE_PRESENT_P


NEAR_FRAMES = 3  # frames of a junction command before the supervisor acts
# frames of one approach on which the side the turn needs was read as there, after which
# that junction is not judged again: a car waiting at a red light 6 m before its turn had
# the left read at 1.0 for 8 s, then a flicker to 0.28 stopped it for good (kinds suite)
SEEN_FRAMES = 10
DONE_AFTER_M = 40.0  # metres past the junction that completed the instruction before `done` stops
DONE_ALWAYS_M = 60.0  # ... and past it, `done` stops wherever the car is
# ... or sooner, where the command head says STOP (the goal) and the car stands: in the
# operator suite a car that had done its instruction stood at what it took for the goal,
# 30 m short of `done`, asked nothing, and was never given its next instruction (blocked)
ARRIVED_AFTER_M = 10.0
ARRIVED_MPS = 0.3
SEARCH_JUNCTIONS = 3
DT = 0.1  # seconds per frame (the simulator's step)


@dataclass
class Supervision:
    stop: bool = False
    reason: str = ""  # done | no_such_turn | not_found, while stopped
    notice: str | None = None  # what to tell the operator, on the frame it is first known
    avoid: str = ""  # a building step: the turn this junction lacks, so not its place


class InstructionSupervisor:
    def __init__(self, search_junctions: int = SEARCH_JUNCTIONS):
        self.search_junctions = search_junctions
        self.reset()

    def reset(self) -> None:
        """A new instruction: nothing has been decided about it yet."""
        self.halted: str = ""
        self._near = 0
        self._odometer = 0.0
        self._exit_at: list[float] = []  # odometer at each junction's exit
        self._seen = (-1, 0)  # (junction index, near frames its turn's side was read as there)

    def step(
        self,
        plan: np.ndarray,
        tracker: ProgressTracker,
        network_command: str,
        branch: str | None,
        speed: float = 0.0,
        offered: tuple[float, float, float] | None = None,
    ) -> Supervision:
        """One frame. `network_command`: the command head's choice; `branch`: the branch the
        runner is about to drive (the counted one, or None for the command head's);
        `speed` (m/s) measures the road driven since each junction; `offered`: the
        landmark reader's probabilities that the junction ahead offers a left, a right, a
        straight on (mean over the approach's last frames): a side is missing only where
        the policy's side heads and the reader both say so (the reader alone stopped 3 cars
        of the kinds suite before turns that were there), and the car stops before a T
        seen from its stem where it would go straight."""
        if self.halted:
            return Supervision(True, self.halted)
        self._odometer += abs(speed) * DT
        while len(self._exit_at) < len(tracker.passed):
            self._exit_at.append(self._odometer)
        near = network_command in ("LEFT", "RIGHT", "STRAIGHT") and not tracker.inside
        self._near = self._near + 1 if near and tracker.since_exit >= EXIT_QUIET_FRAMES else 0
        steps = plan_steps(plan)
        got = steps_done(plan, tracker.passed)
        if not steps or got is None:
            return Supervision()  # nothing to count (a plan-less text or a straight building step)
        done, start = got
        if done >= len(steps):
            if tracker.inside or start == 0 or not _turns_made(steps, tracker.passed):
                return Supervision()
            # from the last junction passed, not the one that finished the count: where a
            # junction was seen that is not there, the turn (and the goal after it) comes later
            past = self._odometer - self._exit_at[-1]
            arrived = network_command == "STOP" and abs(speed) < ARRIVED_MPS and past >= ARRIVED_AFTER_M
            if arrived or (past >= DONE_AFTER_M and (self._near >= NEAR_FRAMES or past >= DONE_ALWAYS_M)):
                return self._halt("done", "I have done what you asked and stopped: where should I go from here?")
            return Supervision()
        if self._near < NEAR_FRAMES:
            return Supervision()
        s = steps[done]
        turn = branch or network_command
        left_p, right_p = tracker.side_probs()
        if offered is not None:  # absent only where the side heads and the reader both say so
            left_p, right_p = max(left_p, offered[0]), max(right_p, offered[1])
        side_p = left_p if turn == "LEFT" else right_p
        index = len(tracker.passed)
        if self._seen[0] != index:
            self._seen = (index, 0)
        if turn in ("LEFT", "RIGHT") and side_p > SIDE_PRESENT_P:
            self._seen = (index, self._seen[1] + 1)
        seen = self._seen[1] >= SEEN_FRAMES
        if turn in ("LEFT", "RIGHT") and side_p < SIDE_ABSENT_P and not seen:
            if s["building"] and branch is None:
                return Supervision(avoid=turn)
            return self._halt(
                "no_such_turn",
                f"the junction ahead has no {turn.lower()} turn; stopping before it: please give me another instruction",
            )
        if turn == "STRAIGHT" and offered is not None and is_t_from_stem(offered):
            return self._halt(
                "no_such_turn",
                "the junction ahead has no way straight on and you did not say where to turn; "
                "stopping before it: please give me another instruction",
            )
        if s["building"] and s["direction"] != "STRAIGHT" and len(tracker.passed) - start >= self.search_junctions:
            return self._halt(
                "not_found",
                f"I have passed {len(tracker.passed) - start} junctions without finding "
                "the place you named; stopping: please tell me again",
            )
        return Supervision()

    def _halt(self, reason: str, notice: str) -> Supervision:
        self.halted = reason
        return Supervision(True, reason, notice)


def _turns_made(steps: list[dict], passed: Sequence[JunctionPassed]) -> bool:
    """Whether every turn the plan asked for was driven: the manoeuvres of the junctions
    passed, in order, hold the plan's LEFT / RIGHT steps. A count can finish on a junction
    the network saw where there is none (a node the road only crosses), or the car can go
    straight where it was told to turn; neither is an instruction done, so the car drives
    on as `counted` would rather than stop."""
    made = iter(j.manoeuvre for j in passed)
    return all(any(m == s["direction"] for m in made) for s in steps if s["direction"] in ("LEFT", "RIGHT"))
