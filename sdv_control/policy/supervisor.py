"""When the memory policy stops instead of guessing: the instruction is done, asks for a
turn the junction ahead does not offer, or names a place that has not come.

The network follows whatever it is told, and a wrong instruction is still followed: in
the benchmark's wrong suite the counted memory policy drove on for 40 s after a turn it
could not make or a landmark the town does not have, and 12 of 16 episodes ended unsafe
(off the road into a building, kerbs, lights and signs run on the way). A person driving
a taxi does not roam when the passenger's directions run out or cannot be followed: they
stop and ask. The supervisor does that from what the policy itself knows, no map:

- `done`: every step of the instruction's plan is behind the car (progress.steps_done
  over the junctions its own junction head counted) and a further junction comes up;
- `no_such_turn`: the branch about to be driven is a left or right and the network's
  side heads say the junction ahead offers no such side;
- `not_found`: a step named by a building has not turned after `search_junctions`
  junctions (an episode's place is at most the third junction of its step);

In each case the car brakes to a stop in its lane before the junction, says why once
(`notice`), and stays until a new instruction arrives. It acts only where the network
says a junction is near (its command head is on a junction command) and never inside
one, and never before a few frames of lane following since the last junction, so a
route's goal, which lies on the exit road of its last junction, is reached first.

Pure (no torch, no rclpy): the runner feeds it one frame at a time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .progress import ProgressTracker, plan_steps, steps_done

SIDE_ABSENT_P = 0.25        # side head mean below this over the last frames: the side is not there
NEAR_FRAMES = 3             # frames of a junction command before the supervisor acts
SETTLE_FRAMES = 10          # frames since the last junction's exit before `done` may stop the car
SEARCH_JUNCTIONS = 3


@dataclass
class Supervision:
    stop: bool = False
    reason: str = ""            # done | no_such_turn | not_found, while stopped
    notice: str | None = None   # what to tell the operator, on the frame it is first known


class InstructionSupervisor:
    def __init__(self, search_junctions: int = SEARCH_JUNCTIONS):
        self.search_junctions = search_junctions
        self.reset()

    def reset(self) -> None:
        """A new instruction: nothing has been decided about it yet."""
        self.halted: str = ""
        self._near = 0
        self._since_exit = 0
        self._passed_seen = 0

    def step(self, plan: np.ndarray, tracker: ProgressTracker, network_command: str, branch: str | None) -> Supervision:
        """One frame. `network_command`: the command head's choice; `branch`: the branch the
        runner is about to drive (the counted one, or None for the command head's)."""
        if self.halted:
            return Supervision(True, self.halted)
        if len(tracker.passed) != self._passed_seen:
            self._passed_seen, self._since_exit = len(tracker.passed), 0
        self._since_exit += 0 if tracker.inside else 1
        self._near = self._near + 1 if network_command in ("LEFT", "RIGHT", "STRAIGHT") and not tracker.inside else 0
        if self._near < NEAR_FRAMES:
            return Supervision()
        steps = plan_steps(plan)
        got = steps_done(plan, tracker.passed)
        if not steps or got is None:
            return Supervision()       # nothing to count (a plan-less text or a straight building step)
        done, start = got
        if done >= len(steps):
            if self._since_exit < SETTLE_FRAMES:
                return Supervision()
            return self._halt("done", "I have done what you asked; stopping before the next junction: "
                                      "where should I go from here?")
        s = steps[done]
        turn = branch or network_command
        left_p, right_p = tracker.side_probs()
        if turn in ("LEFT", "RIGHT") and (left_p if turn == "LEFT" else right_p) < SIDE_ABSENT_P:
            return self._halt("no_such_turn", f"the junction ahead has no {turn.lower()} turn; "
                                              "stopping before it: please give me another instruction")
        if s["building"] and s["direction"] != "STRAIGHT" and len(tracker.passed) - start >= self.search_junctions:
            return self._halt("not_found", f"I have passed {len(tracker.passed) - start} junctions without finding "
                                           "the place you named; stopping: please tell me again")
        return Supervision()

    def _halt(self, reason: str, notice: str) -> Supervision:
        self.halted = reason
        return Supervision(True, reason, notice)
