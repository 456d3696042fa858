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
    assert on("take the second right") == [1, 7]                         # RIGHT, second right
    assert on("turn left at the third intersection") == [0, 5]           # LEFT, third junction
    assert on("turn left at the next junction") == [0, 3]
    assert on("go straight on this street") == [2, 3]
    assert on("from the small yellow house, take a left") == [0, 9]      # a building names the place
    two = on("take the second left, then when you reach the tall blue glassed building turn right")
    assert two == [0, 7, STEP_DIM + 1, STEP_DIM + 9, PLAN_DIM - 1]
    assert split_steps("turn left at the light and then take the first right") == \
        ["turn left at the light", "take the first right"]
    assert not instruction_plan("\x00").any() and instruction_plan("").shape == (PLAN_DIM,)


def test_plan_agrees_with_what_the_generator_meant():
    """Every generated instruction (both wordings, two steps too): the plan's directions,
    its counts and its landmark flag are the generator's labels."""
    for split in ("train", "heldout"):
        gen = InstructionGenerator(split)
        rng = np.random.default_rng(7)
        for _ in range(600):
            first = random_context(rng)
            ctx = [first] + ([random_context(rng, first.junction_index + 1)] if rng.random() < 0.3 else [])
            ins = gen.generate(ctx, rng)
            p = instruction_plan(ins.text)
            assert p[-1] == (len(ctx) > 1), ins.text
            for k, (d, part) in enumerate(zip(ctx, ins.parts)):
                f = p[k * STEP_DIM:(k + 1) * STEP_DIM]
                assert f[:3].argmax() == ["LEFT", "RIGHT", "STRAIGHT"].index(d.command.name), ins.text
                if f[9]:
                    assert d.landmark and d.landmark in part, ins.text
                elif f[6:9].any():
                    assert f[6 + d.side_count - 1] == 1, ins.text
                else:
                    assert f[3 + min(d.junctions_ahead, 3) - 1] == 1, ins.text
