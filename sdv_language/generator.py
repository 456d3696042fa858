"""Instruction generation: from the decisions of a route to words, with labels.

Rules (thesis 5.2 plus what a careful human needs):
  * the place of a decision at the *next* junction may be simple (next intersection /
    next junction / the light, only where there is one; 20% of instructions) or a
    building description (80%, when a usable landmark exists);
  * a decision *after* skipped junctions is never "the next junction": it names its
    landmark building, or counts ("take the second right", "turn left at the third
    intersection");
  * two decisions become two steps joined by "then": the second is counted from the
    first decision.
Every instruction carries its labels: the commands and, for each, the index of the
junction on the route where it applies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sdv_sim.commands import LowLevelCommand as C

from .grammar import (
    HELDOUT_PLACE_NOUNS,
    HELDOUT_PREPOSITIONS,
    HELDOUT_THEN,
    JUNCTION_NOUNS,
    ORDINALS,
    SIDES,
    STRAIGHT_ON_STREET,
    Phrasing,
    is_heldout_wording,
    phrasing,
)

SIMPLE_FRACTION = 0.2


@dataclass(frozen=True)
class DecisionContext:
    """What a speaker knows about one decision of the route."""

    command: C
    junction_index: int  # index in route.junctions (the label)
    junctions_ahead: int  # 1 = the next junction from where this step starts counting
    side_count: int | None  # 1-based: how many junctions offering this turn, up to this one
    has_light: bool = False
    landmark: str | None = None  # description of a usable landmark building
    landmark_id: int | None = None


@dataclass(frozen=True)
class Instruction:
    text: str
    commands: tuple[C, ...]
    junction_indices: tuple[int, ...]
    kind: str  # simple | building | skip | ordinal | two_step
    landmarks: tuple[int, ...] = ()
    heldout_wording: bool = False
    parts: tuple[str, ...] = field(default=())


class InstructionGenerator:
    def __init__(self, split: str = "train", seed: int = 0, simple_fraction: float = SIMPLE_FRACTION):
        self.split = split
        self.seed = seed
        self.words: Phrasing = phrasing(split, seed)
        self.simple_fraction = simple_fraction

    def _pick(self, rng: np.random.Generator, seq):
        return seq[int(rng.integers(len(seq)))]

    def _action_and_template(self, rng, cmd: C, templates: tuple[str, ...]) -> tuple[str, str]:
        for _ in range(50):
            tpl = self._pick(rng, templates)
            act = self._pick(rng, self.words.actions[cmd])
            if (tpl, act) not in self.words.blocked_pairs:
                return tpl, act
        raise RuntimeError("phrasing split leaves no wording")  # pragma: no cover

    def _step(self, rng, d: DecisionContext, first: bool) -> tuple[str, str, bool]:
        """(text, kind, heldout?) for one decision; kind building/skip names d.landmark."""
        w = self.words
        counted = d.junctions_ahead > 1
        # 20% of steps name no building (thesis: "simple"); at a later junction that
        # means counting junctions, at the next one "the next junction" or "the light".
        no_building = d.landmark is None or rng.random() < self.simple_fraction
        use_simple = not counted and no_building
        if counted and no_building:
            ordinal = ORDINALS[min(d.junctions_ahead, 3) - 1]
            if d.command in SIDES and d.side_count is not None and d.side_count <= 3 and rng.random() < 0.5:
                tpl = self._pick(rng, w.ordinal_templates)
                text = tpl.format(ordinal=ORDINALS[d.side_count - 1], side=SIDES[d.command])
                return text, "ordinal", is_heldout_wording(tpl, "", self.seed)
            act = self._pick(rng, w.actions[d.command])
            text = f"{act} at the {ordinal} {self._pick(rng, JUNCTION_NOUNS)}"
            return text, "ordinal", is_heldout_wording("", act, self.seed)
        if use_simple:
            if d.command == C.STRAIGHT and first and rng.random() < 0.15:
                act = self._pick(rng, w.actions[C.STRAIGHT])
                return STRAIGHT_ON_STREET.format(action=act), "simple", is_heldout_wording("", act, self.seed)
            nouns = [n for n in w.place_nouns if d.has_light or "light" not in n]
            noun = self._pick(rng, nouns)
            kind = "simple"
        else:
            noun = d.landmark
            kind = "skip" if counted else "building"
        tpl, act = self._action_and_template(rng, d.command, w.templates)
        prep = self._pick(rng, w.prepositions)
        text = tpl.format(action=act, place=f"{prep} the {noun}", noun=noun)
        held = (
            is_heldout_wording(tpl, act, self.seed)
            or noun in HELDOUT_PLACE_NOUNS
            or ("{place}" in tpl and prep in HELDOUT_PREPOSITIONS)
        )
        return text, kind, held

    def generate(self, decisions: list[DecisionContext], rng: np.random.Generator) -> Instruction:
        if not 1 <= len(decisions) <= 2:
            raise ValueError("an instruction covers one or two decisions")
        parts, kinds, held, named = [], [], False, []
        for k, d in enumerate(decisions):
            text, kind, h = self._step(rng, d, first=(k == 0))
            parts.append(text)
            kinds.append(kind)
            held |= h
            if kind in ("building", "skip") and d.landmark_id is not None:
                named.append(d.landmark_id)
        if len(parts) == 2:
            then = self._pick(rng, self.words.then)
            held |= then in HELDOUT_THEN
            text = f"{parts[0]}, {then} {parts[1]}"
            kind = "two_step"
        else:
            text, kind = parts[0], kinds[0]
        return Instruction(
            text,
            tuple(d.command for d in decisions),
            tuple(d.junction_index for d in decisions),
            kind,
            tuple(named),
            held,
            tuple(parts),
        )
