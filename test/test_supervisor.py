"""The supervised memory policy stops and says why instead of guessing (supervisor.py)."""

import numpy as np

from sdv_control.policy.rules.progress import JunctionPassed as J
from sdv_control.policy.rules.progress import ProgressTracker
from sdv_control.policy.rules.supervisor import (
    DONE_AFTER_M,
    DONE_ALWAYS_M,
    EXIT_QUIET_FRAMES,
    NEAR_FRAMES,
    SEEN_FRAMES,
    InstructionSupervisor,
)
from sdv_language.plan import instruction_plan


def _tracker(passed=(), left=0.5, right=0.5, frames=5) -> ProgressTracker:
    t = ProgressTracker()
    t.passed = list(passed)
    for _ in range(frames):
        t._sides.append((left, right))
    return t


def _run(sup, plan, tracker, command, branch=None, frames=NEAR_FRAMES + 1, speed=8.0):
    out = [sup.step(plan, tracker, command, branch, speed) for _ in range(frames)]
    return out[-1], [o.notice for o in out if o.notice]


def test_a_turn_the_junction_does_not_offer_stops_the_car_before_it_with_a_reason():
    plan = instruction_plan("turn left at the next junction")
    sup = InstructionSupervisor()
    last, told = _run(sup, plan, _tracker(left=0.05, right=0.95), "LEFT", "LEFT")
    assert last.stop and last.reason == "no_such_turn" and len(told) == 1 and "no left turn" in told[0]
    assert sup.step(plan, _tracker(left=0.9), "LEFT", "LEFT").stop  # held until a new instruction
    sup.reset()
    assert not _run(sup, plan, _tracker(left=0.9, right=0.1), "LEFT", "LEFT")[0].stop  # offered: it drives


def test_nothing_is_decided_far_from_a_junction_or_inside_one():
    plan = instruction_plan("turn left at the next junction")
    sup = InstructionSupervisor()
    assert not _run(sup, plan, _tracker(left=0.0), "LANE_FOLLOW")[0].stop
    inside = _tracker(left=0.0)
    inside.inside = True
    assert not _run(sup, plan, inside, "LEFT", "LEFT")[0].stop


def test_a_car_standing_at_what_it_takes_for_the_goal_asks_where_next():
    """Done with its instruction, the car stood at the command head's STOP 30 m short of
    `done`, asked nothing and was never given its next instruction (operator suite)."""
    plan = instruction_plan("take a left from the small white house")
    sup = InstructionSupervisor()
    done = _tracker([J("LEFT", True, True)])
    for _ in range(20):  # 16 m past the junction, still moving: nothing yet
        assert not sup.step(plan, done, "STOP", None, speed=8.0).stop
    last, told = _run(sup, plan, done, "STOP", frames=2, speed=0.0)
    assert last.stop and last.reason == "done" and "where should I go" in told[0]


def test_the_command_head_is_not_believed_just_after_a_passage():
    """Leaving a bend, the command head read the instruction's LEFT for 3 frames with the
    paved corner still in view; no_such_turn stopped the car on the open road."""
    plan = instruction_plan("turn left at the next junction")
    sup = InstructionSupervisor()
    t = _tracker(left=0.03, right=1.0)
    t.since_exit = 0  # a bend just left
    for _ in range(EXIT_QUIET_FRAMES - 1):
        assert not sup.step(plan, t, "LEFT", "LEFT", 4.0).stop
        t.since_exit += 1
    t.since_exit += 1
    last, _ = _run(sup, plan, t, "LEFT", "LEFT")  # a junction further on: believed again
    assert last.stop and last.reason == "no_such_turn"


def test_a_side_seen_on_the_approach_is_not_undone_by_a_flicker_at_the_line():
    """Waiting at a red light 6 m before its left, the car had the left read at 1.0 for
    8 s; one flicker to 0.28 stopped it for good (kinds suite, ordinal t1118)."""
    plan = instruction_plan("take a left at the third junction")
    sup = InstructionSupervisor()
    passed = [J("STRAIGHT", True, True)]
    assert not _run(sup, plan, _tracker(passed, left=1.0), "LEFT", "LEFT", frames=NEAR_FRAMES + SEEN_FRAMES)[0].stop
    assert not _run(sup, plan, _tracker(passed, left=0.1), "LEFT", "LEFT", frames=6, speed=0.0)[0].stop
    # the next junction is judged afresh
    last, told = _run(sup, plan, _tracker(passed * 2, left=0.1), "LEFT", "LEFT")
    assert last.stop and last.reason == "no_such_turn"


def test_a_done_instruction_stops_past_any_goal_not_on_the_exit_road():
    plan = instruction_plan("turn right at the next junction")
    sup = InstructionSupervisor()
    done = _tracker([J("RIGHT", False, True)])
    # a route's goal lies at most 30 m along the exit road: no stop before it, even where
    # the command head says a junction is near (it does so at nodes without one)
    for _ in range(int(DONE_AFTER_M / 0.8) - 1):  # 8 m/s, 0.1 s a frame
        assert not sup.step(plan, done, "STRAIGHT", None, speed=8.0).stop
    last, told = _run(sup, plan, done, "STRAIGHT", frames=3)
    assert last.stop and last.reason == "done" and "where should I go" in told[0]
    # with no junction in sight it drives on, and stops once it is far past
    sup = InstructionSupervisor()
    assert not any(sup.step(plan, done, "LANE_FOLLOW", None, speed=8.0).stop for _ in range(int(DONE_ALWAYS_M / 0.8) - 2))
    assert _run(sup, plan, done, "LANE_FOLLOW", frames=4)[0].stop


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


def test_the_supervised_policy_stops_before_a_turn_the_junction_lacks_and_says_why():
    """Closed loop, the shipped memory policy through the benchmark's graph: told to turn
    right where the junction has no right, it stops before the junction without an
    infraction and tells the operator why on instruction/status."""
    from conftest import reserved_domain

    from sdv_bench.benchmark import BenchWorker
    from sdv_bench.suites import BenchEpisode
    from sdv_control.policy.network.checkpoint import shipped_checkpoint

    worker = BenchWorker("memory", {"all": shipped_checkpoint("memory")}, reserved_domain(1), decision="supervised", trace=True)
    try:
        r = worker.run(
            BenchEpisode("wrong", "impossible_turn", "dense", 1150, 2810000, "clear_sunset", 1, scenario="impossible_turn")
        )
    finally:
        worker.close()
    assert r["end_reason"] == "safe_stop", r.get("infractions")
    notices = [t for t in r["told"] if t.get("source") == "policy"]
    assert notices and notices[0]["stopped"] == "no_such_turn" and "no right turn" in notices[0]["notice"]
    # --trace: the frames in order, and on the last ones the policy says why it stands
    frames = [f["frame"] for f in r["trace"]]
    assert frames == sorted(set(frames)) and len(frames) > 100
    assert r["trace"][-1]["stopped"] == "no_such_turn" and r["trace"][-1]["speed"] < 0.1
    assert {"junctions_passed", "bends", "junction_p", "vouched"} <= set(r["trace"][-1])


def test_a_new_trip_carries_nothing_over_and_an_instruction_inside_a_junction_waits_for_its_exit(tmp_path):
    import torch
    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.runtime.runner import PolicyRunner

    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    r = PolicyRunner(str(path), agent="memory", decision="supervised")
    rgb, seg = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8)
    a, b = np.ones(128, np.float32), np.full(128, 2.0, np.float32)
    go = dict(yaw=0.0, instruction_text="turn left at the next junction")
    assert r.act(rgb, seg, 2.0, a, "enc-test", instruction_key=1, **go).ok
    r.tracker.inside = True  # inside a junction: a new instruction applies from its exit
    out = r.act(rgb, seg, 2.0, b, "enc-test", instruction_key=2, **go)
    assert "finishing this manoeuvre" in out.notice and r._instruction_key == 1
    r.new_trip()  # the next episode: nothing of the last one is in force
    out = r.act(rgb, seg, 2.0, b, "enc-test", instruction_key=3, **go)
    assert not out.notice and r._instruction_key == 3 and not r.tracker.inside
    # on the junction's threshold: the head reads the car as in it, the tracker has not
    # counted it yet; a correction spoken there waits for the exit too
    r.tracker.inside, r.tracker.last_p = False, 0.9
    out = r.act(rgb, seg, 2.0, a, "enc-test", instruction_key=4, **go)
    assert "finishing this manoeuvre" in out.notice and r._instruction_key == 3
    # a side road's mouth read for a frame and then gone: the correction is taken at once
    r.tracker.inside, r.tracker.last_p = False, 0.1
    out = r.act(rgb, seg, 2.0, a, "enc-test", instruction_key=4, **go)
    assert not out.notice and r._instruction_key == 4


def test_a_count_finished_without_the_turn_is_not_done():
    """'turn left from the next intersection' counted at a junction the network saw where
    the road only crosses a node (driven straight): not done, the car drives on."""
    plan = instruction_plan("turn left from the next intersection")
    sup = InstructionSupervisor()
    assert not any(sup.step(plan, _tracker([J("STRAIGHT", True, True)]), "LEFT", None, 8.0).stop for _ in range(120))


def test_the_landmark_readers_turns_join_the_side_heads_and_check_straight_on():
    """With the landmark reader's turns offered (decision `landmarks`), a side is missing
    (the car stops) only where the reader and the policy's side heads agree; going straight
    where the junction is a T seen from its stem; a crossroads and a corner let it through."""
    plan = instruction_plan("turn right at the small red house")
    for side_head, reader, stops in ((0.1, 0.05, True), (0.95, 0.05, False), (0.1, 0.9, False)):
        sup = InstructionSupervisor()
        step = [
            sup.step(plan, _tracker(right=side_head), "RIGHT", "RIGHT", 8.0, (0.9, reader, 0.9)) for _ in range(NEAR_FRAMES + 1)
        ]
        assert step[-1].stop is stops and (step[-1].reason == "no_such_turn") is stops
    sup = InstructionSupervisor()
    t_stem = [sup.step(plan, _tracker(), "STRAIGHT", "STRAIGHT", 8.0, (0.95, 0.9, 0.05)) for _ in range(NEAR_FRAMES + 1)]
    assert t_stem[-1].stop and any("no way straight on" in (o.notice or "") for o in t_stem)
    sup = InstructionSupervisor()
    cross = [sup.step(plan, _tracker(), "STRAIGHT", "STRAIGHT", 8.0, (0.95, 0.9, 0.9)) for _ in range(NEAR_FRAMES + 1)]
    assert not cross[-1].stop
    # a road's corner (one side, no way straight on) is not a T: the car follows the road
    sup = InstructionSupervisor()
    corner = [sup.step(plan, _tracker(), "STRAIGHT", "STRAIGHT", 8.0, (0.95, 0.05, 0.05)) for _ in range(NEAR_FRAMES + 1)]
    assert not corner[-1].stop


def test_a_building_steps_turn_missing_here_means_not_the_place_and_the_car_drives_on():
    """'make a left at the small white gallery house' where the junction ahead has no left
    and the command head chose LEFT anyway: the place of a left offers a left, so this is
    not it; no stop (before, 2 of 16 valid closed-loop episodes halted at the first
    junction), the supervisor names the turn to avoid. A counted step still stops."""
    plan = instruction_plan("at the small white gallery house, make a left")
    sup = InstructionSupervisor()
    last, told = _run(sup, plan, _tracker(left=0.05, right=0.95), "LEFT")
    assert not last.stop and last.avoid == "LEFT" and not told and not sup.halted
    assert not _run(InstructionSupervisor(), plan, _tracker(left=0.9), "LEFT")[0].avoid  # offered: no say
    counted = instruction_plan("turn left at the next junction")
    assert _run(InstructionSupervisor(), counted, _tracker(left=0.05), "LEFT", "LEFT")[0].stop


def test_the_runner_drives_through_a_junction_without_the_named_turn_on_the_command_heads_next_choice(tmp_path):
    import torch
    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import COMMAND_CLASSES, ModelV2, PolicyConfig
    from sdv_control.policy.runtime.runner import PolicyRunner

    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    r = PolicyRunner(str(path), agent="memory", decision="supervised")
    logits = torch.tensor([0.0, 3.0, 0.5, 2.0, 2.5])  # LEFT, then STOP, then STRAIGHT
    assert r._not_the_place("LEFT", logits) == "STRAIGHT"  # never the missing turn, never a stop
    assert r._not_the_place("", logits) == "STRAIGHT"  # held through the junction
    r.tracker.passed.append(object())  # passed it: the next junction is the command head's again
    assert r._not_the_place("", logits) is None
    assert r._not_the_place("RIGHT", torch.tensor([0.0, 3.0, 4.0, 2.0, 0.0])) == "LEFT"
    lane = torch.zeros(len(COMMAND_CLASSES))
    lane[0] = 5.0  # the command head back on the lane before any junction: released
    assert r._not_the_place("", lane) is None
