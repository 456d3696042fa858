"""The instruction's plan (sdv_language.plan): what the memory policy reads beside the
embedding, which carries the directions but not which junction to count."""

from __future__ import annotations

import numpy as np

from sdv_language.generator import InstructionGenerator
from sdv_language.plan import PLAN_DIM, STEP_DIM, instruction_plan, split_steps
from sdv_language.text_dataset import random_context


def on(text: str) -> list[int]:
    return np.flatnonzero(instruction_plan(text)).tolist()


def test_counts_junctions_turns_and_landmarks():
    assert on("take the second right") == [1, 7]  # RIGHT, second right
    assert on("turn left at the third intersection") == [0, 5]  # LEFT, third junction
    assert on("turn left at the next junction") == [0, 3]
    assert on("go straight on this street") == [2, 3]
    assert on("from the small yellow house, take a left") == [0, 9]  # a building names the place
    two = on("take the second left, then when you reach the tall blue glassed building turn right")
    assert two == [0, 7, STEP_DIM + 1, STEP_DIM + 9, PLAN_DIM - 1]
    assert split_steps("turn left at the light and then take the first right") == [
        "turn left at the light",
        "take the first right",
    ]
    assert not instruction_plan("\x00").any() and instruction_plan("").shape == (PLAN_DIM,)


def test_plan_agrees_with_what_the_generator_meant():
    """Every generated instruction in the training wording (two steps too): the plan's
    directions, its counts and its landmark flag are the generator's labels. Held-out
    wording reaches the plan in the canonical words the learned judge renders (issue 32:
    nothing hand-written reads the held-out phrasing)."""
    for split in ("train",):
        gen = InstructionGenerator(split)
        rng = np.random.default_rng(7)
        for _ in range(600):
            first = random_context(rng)
            ctx = [first] + ([random_context(rng, first.junction_index + 1)] if rng.random() < 0.3 else [])
            ins = gen.generate(ctx, rng)
            p = instruction_plan(ins.text)
            assert p[-1] == (len(ctx) > 1), ins.text
            for k, (d, part) in enumerate(zip(ctx, ins.parts, strict=False)):
                f = p[k * STEP_DIM : (k + 1) * STEP_DIM]
                assert f[:3].argmax() == ["LEFT", "RIGHT", "STRAIGHT"].index(d.command.name), ins.text
                if f[9]:
                    assert d.landmark and d.landmark in part, ins.text
                elif f[6:9].any():
                    assert f[6 + d.side_count - 1] == 1, ins.text
                else:
                    assert f[3 + min(d.junctions_ahead, 3) - 1] == 1, ins.text


def test_counted_decision_follows_the_count_over_the_junctions_passed():
    from sdv_control.policy.rules.progress import JunctionPassed as J
    from sdv_control.policy.rules.progress import counted_decision

    def s(left, right):
        return J("STRAIGHT", bool(left), bool(right))

    second_right = instruction_plan("take the second right")
    assert counted_decision(second_right, [], False, True) == "STRAIGHT"  # the first right: not yet
    assert counted_decision(second_right, [s(0, 1)], False, True) == "RIGHT"
    assert counted_decision(second_right, [s(1, 0)], False, True) == "STRAIGHT"  # that one offered no right
    assert counted_decision(instruction_plan("turn left at the third junction"), [s(1, 0), s(0, 1)], 1, 1) == "LEFT"
    two = instruction_plan("turn left at the next junction, then take the second right")
    assert counted_decision(two, [J("LEFT", True, False)], False, True) == "STRAIGHT"
    assert counted_decision(two, [J("LEFT", True, False), s(0, 1)], False, True) == "RIGHT"
    # a building names the place: the camera decides, not the count; a done instruction too
    assert counted_decision(instruction_plan("from the small yellow house, take a left"), [], True, False) is None
    after_building = instruction_plan("turn right at the red garage, then turn left at the next junction")
    assert counted_decision(after_building, [s(0, 1), J("RIGHT", False, True)], True, False) == "LEFT"
    assert counted_decision(instruction_plan("turn left at the next junction"), [J("LEFT", 1, 0)], True, False) is None


def test_the_embedding_carries_directions_but_not_which_junction(capsys):
    """Why the plan exists (sdv_language.probe): on the shipped encoder a linear probe
    reads the direction almost perfectly and the junction barely above guessing."""
    import json

    from sdv_language.probe import main

    assert main(["--n", "600"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r["first direction"]["probe"] > 0.95
    assert r["first junction (0/1/2+)"]["probe"] < r["first junction (0/1/2+)"]["majority"] + 0.15
