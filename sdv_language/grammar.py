"""The instruction grammar (thesis Tables 4.2, 4.3, 5.2, 5.3) and its phrasing split.

An instruction names a place and an action. Places: {at|from} the {next intersection |
next junction | light | <building description>}; actions: three synonyms per command.
Templates put them in either order ("take a left at the next intersection", "at the
light, make a right"), add the forms of Tables 4.3 / 5.3 ("when you reach the next
junction, turn left", "head straight on this street"), and, beyond the thesis, ordinals
("take the second right") and two steps ("..., then turn right at the next junction").

The phrasing split reserves wording for evaluation only, so a benchmark can measure
instructions phrased in ways the model never saw:
  * HELDOUT_ACTIONS / HELDOUT_PLACE_NOUNS / HELDOUT_TEMPLATES: synonyms and templates
    that never occur in training (explicit lists below);
  * a seeded 15% of the (template, action synonym) pairs that do occur in training is
    also held out: unseen combinations of seen words (`split_pairs(seed)`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from sdv_sim.commands import LowLevelCommand as C

ACTIONS: dict[C, tuple[str, ...]] = {
    C.LEFT: ("take a left", "turn left", "make a left"),
    C.RIGHT: ("take a right", "turn right", "make a right"),
    C.STRAIGHT: ("keep going straight", "drive straight", "head straight"),
}
HELDOUT_ACTIONS: dict[C, tuple[str, ...]] = {
    C.LEFT: ("hang a left", "go left"),
    C.RIGHT: ("hang a right", "go right"),
    C.STRAIGHT: ("continue straight", "go straight ahead", "carry on ahead", "go through"),
}
PREPOSITIONS = ("at", "from")
HELDOUT_PREPOSITIONS = ("by",)
SIMPLE_PLACE_NOUNS = ("next intersection", "next junction", "light")
HELDOUT_PLACE_NOUNS = ("next crossing", "traffic light")

# {action} / {place} / {noun} slots. `place` is "<preposition> the <noun>".
TEMPLATES: tuple[str, ...] = (
    "{action} {place}",
    "{place}, {action}",
    "when you reach the {noun}, {action}",
)
HELDOUT_TEMPLATES: tuple[str, ...] = (
    "once you get to the {noun}, {action}",
    "{action} when you see the {noun}",
)
STRAIGHT_ON_STREET = "{action} on this street"  # Table 5.3, simple STRAIGHT only
ORDINALS = ("first", "second", "third")
ORDINAL_TEMPLATES: tuple[str, ...] = ("take the {ordinal} {side}",)
HELDOUT_ORDINAL_TEMPLATES: tuple[str, ...] = ("make the {ordinal} {side}",)
SIDES = {C.LEFT: "left", C.RIGHT: "right"}
JUNCTION_NOUNS = ("intersection", "junction")
THEN = ("then", "and then", "after that")
HELDOUT_THEN = ("afterwards",)

HELDOUT_PAIR_FRACTION = 0.15


@dataclass(frozen=True)
class Phrasing:
    """The wording available to one split."""

    actions: dict[C, tuple[str, ...]]
    prepositions: tuple[str, ...]
    place_nouns: tuple[str, ...]
    templates: tuple[str, ...]
    ordinal_templates: tuple[str, ...]
    then: tuple[str, ...]
    blocked_pairs: frozenset[tuple[str, str]]  # (template, action) pairs not to produce


def _pair_hash(seed: int, template: str, action: str) -> float:
    h = hashlib.sha256(f"{seed}|{template}|{action}".encode()).digest()
    return int.from_bytes(h[:8], "big") / 2**64


def split_pairs(seed: int) -> frozenset[tuple[str, str]]:
    """The seeded set of (template, action) pairs of training wording held out."""
    out = set()
    for tpl in TEMPLATES:
        for syns in ACTIONS.values():
            for act in syns:
                if _pair_hash(seed, tpl, act) < HELDOUT_PAIR_FRACTION:
                    out.add((tpl, act))
    return frozenset(out)


def phrasing(split: str, seed: int = 0) -> Phrasing:
    """'train': the thesis wording minus the held-out pairs. 'heldout': only wording a
    model trained on 'train' never saw (held-out synonyms, templates, and pairs)."""
    held = split_pairs(seed)
    if split == "train":
        return Phrasing(ACTIONS, PREPOSITIONS, SIMPLE_PLACE_NOUNS, TEMPLATES, ORDINAL_TEMPLATES, THEN, held)
    if split == "heldout":
        return Phrasing(
            {c: ACTIONS[c] + HELDOUT_ACTIONS[c] for c in ACTIONS},
            PREPOSITIONS + HELDOUT_PREPOSITIONS,
            SIMPLE_PLACE_NOUNS + HELDOUT_PLACE_NOUNS,
            TEMPLATES + HELDOUT_TEMPLATES,
            ORDINAL_TEMPLATES + HELDOUT_ORDINAL_TEMPLATES,
            THEN + HELDOUT_THEN,
            frozenset(),
        )
    raise ValueError(f"unknown phrasing split {split!r}; choose train or heldout")


def is_heldout_wording(template: str, action: str, seed: int = 0) -> bool:
    """True when this (template, action) wording never occurs in training."""
    all_held_actions = {a for v in HELDOUT_ACTIONS.values() for a in v}
    return (
        template in HELDOUT_TEMPLATES
        or template in HELDOUT_ORDINAL_TEMPLATES
        or action in all_held_actions
        or (template, action) in split_pairs(seed)
    )


def _words(text: tuple[str, ...] | list[str]) -> set[str]:
    words = set()
    for t in text:
        for w in t.replace(",", " ").split():
            if not w.startswith("{"):
                words.add(w)
    return words


def training_words() -> set[str]:
    """Every word of the training wording."""
    from sdv_sim.town import COLORS, SIZES, TEXTURES, TYPES

    text: list[str] = [a for v in ACTIONS.values() for a in v]
    text += PREPOSITIONS + SIMPLE_PLACE_NOUNS + TEMPLATES + (STRAIGHT_ON_STREET,) + ORDINAL_TEMPLATES
    text += ORDINALS + tuple(SIDES.values()) + JUNCTION_NOUNS + THEN
    text += SIZES + COLORS + TEXTURES + TYPES + ("the", "at", "a", "turn", "gas", "station")
    return _words(text)


def heldout_only_words() -> set[str]:
    """The words only the held-out wording uses ('hang', 'crossing', 'afterwards'): the
    encoder's vocabulary has them (it embeds what the phrasing suite says), the rule gate
    does not judge with them (understanding.gate_vocabulary), so that suite's held-out row
    measures wording nothing hand-written was told about."""
    text: list[str] = [a for v in HELDOUT_ACTIONS.values() for a in v]
    text += HELDOUT_PREPOSITIONS + HELDOUT_PLACE_NOUNS + HELDOUT_TEMPLATES + HELDOUT_ORDINAL_TEMPLATES + HELDOUT_THEN
    return _words(text) - training_words()


def all_words() -> set[str]:
    """Every word the grammar can produce (both splits), for the vocabulary."""
    return training_words() | heldout_only_words()
