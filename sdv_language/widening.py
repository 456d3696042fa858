"""The widened training language: what people add to an instruction, with held-out variants.

The generator (`generator.py`) speaks the thesis's grammar, and every bag and policy
checkpoint was made with its exact wording, so it stays as it is. This module takes one of
its instructions (the *canonical* text) and says it the ways people do, keeping the
decisions, so that an encoder can be trained to embed the widened text where the
canonical one lies (`distill.py`):

The classes (training variants, then held-out ones, which no training sees):
  * polite: "please ...", "could you ...", "..., thanks"; "would you kindly ...", "i need you to ...";
  * filler: "um", "uh", "okay", "so", "well" before it or before its place; "er", "erm", "hmm";
  * synonym: "turn to the left", "head left", "stay straight"; "make a left turn", "proceed left";
  * template: "{place} you should {action}", "{action} as you reach the {noun}";
    "{action} as soon as you get to the {noun}", "{place} i want you to {action}";
  * negation: "do not {other action} {place}, {action}", "{instruction}, not {other side}";
    "never {other action} {place}, {action}", "{instruction}, do not {other action}";
  * correction: "{other action} {place}, no, {action}", "{other instruction}, sorry, {instruction}";
    "{other action} {place}, i mean {action}", "{other instruction}, actually, {instruction}".

Negations and corrections are said of single-decision instructions only (a correction in
the middle of a two-step instruction has no one reading); polite, filler, synonym and
template also widen two-step ones. No variant uses a word of the out-of-vocabulary
evaluation (`oov_eval.py`'s unseen fillers, verbs and landmarks), so that evaluation
still measures words the system has never seen.

Pure: no torch, no rclpy.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from sdv_sim.commands import LowLevelCommand as C

from .generator import Instruction
from .grammar import ACTIONS, HELDOUT_ACTIONS, ORDINALS

CLASSES = ("canonical", "polite", "filler", "synonym", "template", "negation", "correction")
SINGLE_ONLY = ("negation", "correction")

POLITE_PREFIX = {"train": ("please", "could you", "can you"), "heldout": ("would you kindly", "i need you to")}
POLITE_SUFFIX = {"train": ("please", "thanks", "thank you"), "heldout": ("thank you kindly",)}
FILLER_WORDS = {"train": ("um", "uh", "okay", "so", "well"), "heldout": ("er", "erm", "hmm")}
WIDE_ACTIONS: dict[str, dict[C, tuple[str, ...]]] = {
    "train": {
        C.LEFT: ("turn to the left", "head left"),
        C.RIGHT: ("turn to the right", "head right"),
        C.STRAIGHT: ("stay straight", "keep straight on"),
    },
    "heldout": {
        C.LEFT: ("make a left turn", "proceed left"),
        C.RIGHT: ("make a right turn", "proceed right"),
        C.STRAIGHT: ("proceed straight", "continue straight on"),
    },
}
# {action} / {place} ("at the light") / {noun} ("light"); None where a form needs a noun.
WIDE_TEMPLATES = {
    "train": ("{place} you should {action}", "{action} as you reach the {noun}"),
    "heldout": ("{action} as soon as you get to the {noun}", "{place} i want you to {action}"),
}
NEGATION_FORMS = {
    "train": ("do not {wrong} {place}, {action}", "{step}, not {wrong_side}"),
    "heldout": ("never {wrong} {place}, {action}", "{step}, do not {wrong}"),
}
CORRECTION_FORMS = {
    "train": ("{wrong_step}, no, {action}", "{wrong_step}, sorry, {step}"),
    "heldout": ("{wrong_step}, i mean {action}", "{wrong_step}, actually, {step}"),
}
SIDE_WORD = {C.LEFT: "left", C.RIGHT: "right", C.STRAIGHT: "straight"}

_ALL_ACTIONS = sorted({a for d in (ACTIONS, HELDOUT_ACTIONS) for v in d.values() for a in v}, key=len, reverse=True)
_ACT = "|".join(re.escape(a) for a in _ALL_ACTIONS)
_ORD = "|".join(ORDINALS)
_FORMS = (
    re.compile(rf"^(?P<act>{_ACT}) (?P<place>(?:at|from|by) the (?P<noun>.+))$"),
    re.compile(rf"^(?P<place>(?:at|from|by) the (?P<noun>.+)), (?P<act>{_ACT})$"),
    re.compile(rf"^(?:when you reach|once you get to) the (?P<noun>.+), (?P<act>{_ACT})$"),
    re.compile(rf"^(?P<act>{_ACT}) when you see the (?P<noun>.+)$"),
    re.compile(rf"^(?P<act>{_ACT}) (?P<place>on this street)$"),
)
_SIDE_FORM = re.compile(rf"^(?P<verb>take|make) the (?P<ord>{_ORD}) (?P<side>left|right)$")


@dataclass(frozen=True)
class Step:
    """One decision's words, taken apart: the action phrase and the place it applies."""

    command: C
    action: str  # "turn left"; for "take the second right", the whole phrase
    place: str  # "at the light", "on this street"; "" for "take the second right"
    noun: str | None  # "light", "small red house"; None where the place has no noun
    text: str  # the canonical step

    def with_action(self, action: str, template: str | None = None) -> str:
        if not self.place:
            return action
        return (template or "{action} {place}").format(action=action, place=self.place, noun=self.noun)


def parse_step(text: str, command: C) -> Step | None:
    """The Step of a canonical step text (None for a wording it does not know)."""
    for form in _FORMS:
        if m := form.match(text):
            noun = m.groupdict().get("noun")
            place = m.groupdict().get("place") or f"at the {noun}"
            return Step(command, m.group("act"), place, noun, text)
    if m := _SIDE_FORM.match(text):
        return Step(command, text, "", None, text)
    return None


@dataclass(frozen=True)
class WideInstruction:
    text: str  # what the person says
    canonical: str  # the generator's instruction it means
    commands: tuple[C, ...]
    cls: str  # one of CLASSES
    variant: str  # the form used (its template), for per-variant figures
    heldout: bool  # said in a way training never saw


def _pick(rng: np.random.Generator, seq):
    return seq[int(rng.integers(len(seq)))]


def _wrong_action(step: Step, rng: np.random.Generator) -> tuple[str, str]:
    """(an action of another command, its side word) for negations and corrections."""
    if not step.place:  # "take the second right": only the other side reads
        other = C.LEFT if step.command == C.RIGHT else C.RIGHT
        return re.sub(r"\b(left|right)$", SIDE_WORD[other], step.action), SIDE_WORD[other]
    other = _pick(rng, [c for c in (C.LEFT, C.RIGHT, C.STRAIGHT) if c != step.command])
    return _pick(rng, ACTIONS[other]), SIDE_WORD[other]


def _steps(ins: Instruction) -> tuple[list[str], str]:
    parts = list(ins.parts) or [ins.text]
    if len(parts) == 1:
        return parts, ""
    joiner = ins.text[len(parts[0]) + 2 : len(ins.text) - len(parts[1]) - 1]
    return parts, joiner


def _join(parts: list[str], joiner: str) -> str:
    return parts[0] if len(parts) == 1 else f"{parts[0]}, {joiner} {parts[1]}"


def widen(ins: Instruction, cls: str, split: str, rng: np.random.Generator) -> WideInstruction | None:
    """`ins` said the `cls` way with `split`'s variants; None where the class does not
    apply to it (a negation of a two-step instruction, a template without a noun)."""
    if cls not in CLASSES:
        raise ValueError(f"unknown widening class {cls!r}; choose from {', '.join(CLASSES)}")
    if split not in ("train", "heldout"):
        raise ValueError(f"unknown split {split!r}; choose train or heldout")
    parts, joiner = _steps(ins)
    held = split == "heldout"

    def out(text: str, variant: str) -> WideInstruction:
        return WideInstruction(text, ins.text, ins.commands, cls, variant, held)

    if cls == "canonical":
        return WideInstruction(ins.text, ins.text, ins.commands, cls, "canonical", ins.heldout_wording)
    if cls == "polite":
        # a prefix only before an action: "please from the light, ..." is not said
        if rng.random() < 0.5 and re.match(rf"^(?:{_ACT}|take the|make the)\b", ins.text):
            p = _pick(rng, POLITE_PREFIX[split])
            return out(f"{p} {ins.text}", f"{p} ...")
        s = _pick(rng, POLITE_SUFFIX[split])
        return out(f"{ins.text}, {s}", f"..., {s}")
    if cls == "filler":
        f = _pick(rng, FILLER_WORDS[split])
        words = ins.text.split(" ")
        # between two words a filler comes before the place ("turn left, um, at the light")
        cuts = [i for i, w in enumerate(words) if i and w in ("at", "from", "by", "when", "once") and words[i - 1][-1] != ","]
        if rng.random() < 0.5 or not cuts:
            return out(f"{f}, {ins.text}", f"{f}, ...")
        k = _pick(rng, cuts)
        return out(" ".join(words[: k - 1] + [f"{words[k - 1]}, {f},"] + words[k:]), f"..., {f}, ...")
    k = int(rng.integers(len(parts)))
    step = parse_step(parts[k], ins.commands[k])
    if step is None:
        return None
    if cls in ("synonym", "template"):
        if not step.place:
            return None
        if cls == "synonym":
            act = _pick(rng, WIDE_ACTIONS[split][step.command])
            parts[k] = parts[k].replace(step.action, act, 1)
            return out(_join(parts, joiner), act)
        tpl = _pick(rng, [t for t in WIDE_TEMPLATES[split] if step.noun is not None or "{noun}" not in t])
        parts[k] = step.with_action(step.action, tpl)
        return out(_join(parts, joiner), tpl)
    if len(parts) > 1:
        return None  # SINGLE_ONLY
    wrong, wrong_side = _wrong_action(step, rng)
    wrong_step = step.text.replace(step.action, wrong, 1)
    forms = NEGATION_FORMS if cls == "negation" else CORRECTION_FORMS
    form = _pick(rng, forms[split])
    place = f" {step.place}" if step.place else ""
    text = form.format(
        wrong=wrong, wrong_side=wrong_side, action=step.action, step=step.text, wrong_step=wrong_step, place=place.strip()
    )
    text = re.sub(r" +,", ",", re.sub(r"\s+", " ", text)).strip()
    return out(text, form)


def sample_widened(
    n: int, split: str, seed: int, classes: tuple[str, ...] = CLASSES, two_step: float = 0.3
) -> list[WideInstruction]:
    """n widened instructions, the classes in turn, from generated training-phrasing
    instructions (random decisions and landmarks; `text_dataset`)."""
    from .text_dataset import sample_instructions

    rng = np.random.default_rng([0x31DE, seed, 1 if split == "train" else 2])
    base = sample_instructions(n * 3, "train", seed + (0 if split == "train" else 7919), two_step=two_step)
    out: list[WideInstruction] = []
    i = 0
    while len(out) < n:
        ins = base[i % len(base)]
        cls = classes[len(out) % len(classes)]
        i += 1
        if cls in SINGLE_ONLY and len(ins.commands) > 1:
            continue
        w = widen(ins, cls, split, rng)
        if w is not None:
            out.append(w)
    return out


def widened_words() -> set[str]:
    """Every word the widening can say (both splits), for the widened vocabulary."""
    text: list[str] = []
    for d in (POLITE_PREFIX, POLITE_SUFFIX, FILLER_WORDS, WIDE_TEMPLATES, NEGATION_FORMS, CORRECTION_FORMS):
        for v in d.values():
            text += v
    for split in WIDE_ACTIONS.values():
        for v in split.values():
            text += v
    words = set()
    for t in text:
        for w in re.sub(r"\{\w+\}", " ", t).replace(",", " ").replace(".", " ").split():
            words.add(w)
    return words


def training_words() -> set[str]:
    """Every word the training variants add (the held-out variants' words are not here)."""
    text = [*POLITE_PREFIX["train"], *POLITE_SUFFIX["train"], *FILLER_WORDS["train"], *WIDE_TEMPLATES["train"]]
    text += [a for v in WIDE_ACTIONS["train"].values() for a in v]
    text += [*NEGATION_FORMS["train"], *CORRECTION_FORMS["train"]]
    return {w for t in text for w in t.replace(",", " ").split() if not w.startswith("{")}
