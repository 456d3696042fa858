"""The structure of an instruction, read from its words: which decisions, in which order,
and at which junction each one is counted.

Why: the shipped instruction encoder was trained as a direction classifier, and a
linear probe shows its embedding carries the direction of each step (accuracy 1.00 on
the first, 0.999 on the second) but not which junction: the first step's junction index
(0 / 1 / 2+) probes at 0.63 against 0.60 for always guessing the commonest. "Take the
second right" and "take the next right" embed alike, so a policy reading only the
embedding cannot count. The memory policy reads this plan beside the embedding; its
ProgressTracker counts the junctions and sides passed, the plan says what to count.

Per step (at most two), 10 values: the direction (LEFT, RIGHT, STRAIGHT, one-hot); the
junction it is counted at when the words count junctions ("the next junction" 1, "the
third intersection" 3; one-hot 1..3); the side count when they count turns ("the second
right" 2; one-hot 1..3); and whether a building names the place (its junction is
whatever the camera shows). Then one value: a second step follows. PLAN_DIM = 21.

Pure: no rclpy, no torch.
"""

from __future__ import annotations

import re

import numpy as np

from .grammar import ORDINALS, THEN
from .tokenizer import InstructionError, normalize
from .understanding import decisions_in

STEP_DIM = 10
PLAN_DIM = 2 * STEP_DIM + 1
DIRECTIONS = ("LEFT", "RIGHT", "STRAIGHT")
# The training wording only (grammar.THEN, JUNCTION_NOUNS, "light"): the held-out phrasing
# is read by nothing hand-written, so the phrasing suite's held-out row measures what it
# says. The learned judge (learned_gate) hands this module the canonical words.
_THEN = sorted(THEN, key=len, reverse=True)
_SPLIT = re.compile(r",?\s*\b(?:" + "|".join(re.escape(t) for t in _THEN) + r")\b\s*,?\s*")
_SIDE = re.compile(r"\bthe (" + "|".join(ORDINALS) + r") (left|right)\b")
_JUNCTION = re.compile(r"\bthe (" + "|".join(ORDINALS) + r"|next) (intersection|junction)\b")
_SIMPLE = re.compile(r"\b(the (next )?(intersection|junction)|the light|this street)\b")


def split_steps(text: str) -> list[str]:
    """The steps of a normalised instruction ("a, then b" -> ["a", "b"])."""
    return [p.strip(" ,") for p in _SPLIT.split(text) if p.strip(" ,")]


def step_features(step: str) -> np.ndarray:
    f = np.zeros(STEP_DIM, np.float32)
    dirs = decisions_in(step.split())
    if dirs:
        f[DIRECTIONS.index(dirs[0])] = 1.0
    if m := _SIDE.search(step):
        f[6 + ORDINALS.index(m.group(1))] = 1.0
    elif m := _JUNCTION.search(step):
        f[3 + (0 if m.group(1) == "next" else ORDINALS.index(m.group(1)))] = 1.0
    elif _SIMPLE.search(step):
        f[3] = 1.0  # "at the light", "on this street": the next junction
    else:
        f[9] = 1.0  # a building names the place
    return f


def instruction_plan(text: str) -> np.ndarray:
    """The PLAN_DIM features of an instruction's text (normalised here, as the encoder
    node does; text that cannot be normalised gives zeros)."""
    out = np.zeros(PLAN_DIM, np.float32)
    try:
        norm = normalize(text)
    except InstructionError:
        return out
    steps = split_steps(norm)[:2]
    for k, s in enumerate(steps):
        out[k * STEP_DIM : (k + 1) * STEP_DIM] = step_features(s)
    out[-1] = float(len(steps) > 1)
    return out
