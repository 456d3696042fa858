"""Instructions without a simulator: random decision contexts with landmark descriptions
drawn from the building vocabulary, for training and evaluating the text side alone."""

from __future__ import annotations

import numpy as np

from sdv_sim.commands import DECISIONS
from sdv_sim.town import Building
from sdv_sim.town_generator import FAMILIES, building_spec

from .generator import DecisionContext, Instruction, InstructionGenerator


def random_description(rng: np.random.Generator) -> str:
    types = list(FAMILIES["dense"].type_weights)
    btype = types[int(rng.integers(len(types)))]
    size, color, texture, *_ = building_spec(btype, rng)
    return Building(0, size, color, texture, btype, (0, 0, 1, 1), 1.0, (1, 0), 0).description


def random_context(rng: np.random.Generator, junction_index: int = 0, allow_skip: bool = True) -> DecisionContext:
    cmd = DECISIONS[int(rng.integers(3))]
    ahead = int(rng.choice([1, 2, 3], p=[0.6, 0.3, 0.1])) if allow_skip else 1
    side = int(rng.integers(1, ahead + 1)) if cmd in DECISIONS[:2] else None
    landmark = random_description(rng) if rng.random() < 0.85 else None
    return DecisionContext(
        cmd, junction_index + ahead - 1, ahead, side, bool(rng.random() < 0.6), landmark, 0 if landmark else None
    )


def sample_instructions(
    n: int, split: str, seed: int, two_step: float = 0.0, heldout_only: bool = False, split_seed: int = 0
) -> list[Instruction]:
    """n instructions; with heldout_only, only those whose wording training never saw."""
    gen = InstructionGenerator(split, split_seed)
    rng = np.random.default_rng([0x7E47, seed, 1 if split == "train" else 2])
    out: list = []
    while len(out) < n:
        first = random_context(rng)
        ctx = [first]
        if rng.random() < two_step:
            ctx.append(random_context(rng, first.junction_index + 1))
        ins = gen.generate(ctx, rng)
        if heldout_only and not ins.heldout_wording:
            continue
        out.append(ins)
    return out
