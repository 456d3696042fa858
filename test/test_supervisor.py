"""The supervised memory policy stops and says why instead of guessing (supervisor.py)."""
import numpy as np

from sdv_control.policy.progress import JunctionPassed as J
from sdv_control.policy.progress import ProgressTracker
from sdv_control.policy.supervisor import NEAR_FRAMES, SETTLE_FRAMES, InstructionSupervisor
from sdv_language.plan import instruction_plan


def _tracker(passed=(), left=0.5, right=0.5, frames=5) -> ProgressTracker:
    t = ProgressTracker()
    t.passed = list(passed)
    for _ in range(frames):
        t._sides.append((left, right))
    return t


def _run(sup, plan, tracker, command, branch=None, frames=SETTLE_FRAMES + NEAR_FRAMES):
    out = [sup.step(plan, tracker, command, branch) for _ in range(frames)]
    return out[-1], [o.notice for o in out if o.notice]


def test_a_turn_the_junction_does_not_offer_stops_the_car_before_it_with_a_reason():
    plan = instruction_plan("turn left at the next junction")
    sup = InstructionSupervisor()
    last, told = _run(sup, plan, _tracker(left=0.05, right=0.95), "LEFT", "LEFT")
    assert last.stop and last.reason == "no_such_turn" and len(told) == 1 and "no left turn" in told[0]
    assert sup.step(plan, _tracker(left=0.9), "LEFT", "LEFT").stop        # held until a new instruction
    sup.reset()
    assert not _run(sup, plan, _tracker(left=0.9, right=0.1), "LEFT", "LEFT")[0].stop   # offered: it drives


def test_nothing_is_decided_far_from_a_junction_or_inside_one():
    plan = instruction_plan("turn left at the next junction")
    sup = InstructionSupervisor()
    assert not _run(sup, plan, _tracker(left=0.0), "LANE_FOLLOW")[0].stop
    inside = _tracker(left=0.0)
    inside.inside = True
    assert not _run(sup, plan, inside, "LEFT", "LEFT")[0].stop


def test_a_done_instruction_stops_at_the_next_junction_not_on_the_exit_road():
    plan = instruction_plan("turn right at the next junction")
    sup = InstructionSupervisor()
    done = _tracker([J("RIGHT", False, True)])
    # the junction just driven: its command lingers for a few frames after the exit
    assert not any(sup.step(plan, done, "RIGHT", None).stop for _ in range(NEAR_FRAMES + 2))
    for _ in range(SETTLE_FRAMES):
        assert not sup.step(plan, done, "LANE_FOLLOW", None).stop
    last, told = _run(sup, plan, done, "STRAIGHT", frames=NEAR_FRAMES)
    assert last.stop and last.reason == "done" and "where should I go" in told[0]


def test_a_place_that_never_comes_stops_the_search():
    plan = instruction_plan("turn left at the tall grey concrete house")
    sup = InstructionSupervisor()
    assert not _run(sup, plan, _tracker([J("STRAIGHT", True, True)] * 2), "STRAIGHT")[0].stop
    last, told = _run(InstructionSupervisor(), plan, _tracker([J("STRAIGHT", True, True)] * 3), "STRAIGHT")
    assert last.stop and last.reason == "not_found" and "3 junctions" in told[0]


def test_a_second_step_is_not_done_after_the_first():
    plan = instruction_plan("turn left at the next junction, then turn right at the next junction")
    sup = InstructionSupervisor()
    assert not _run(sup, plan, _tracker([J("LEFT", True, False)], right=0.9), "RIGHT", "RIGHT")[0].stop
    assert np.asarray(plan).any()
