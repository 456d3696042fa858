"""Held-out evaluation of the language side with words it has never seen.

Until now every held-out test was inside the grammar: the held-out wording uses other
templates and synonyms, but only words of the vocabulary. A person is not so kind. This
evaluation takes generated instructions of the training wording (their decisions are
known; since issue 32 the rule gate does not know the held-out wording's words) and
changes them the ways people do, each change with the answer a careful driver would give:

| set | what changes | wanted answer |
|---|---|---|
| `heldout` | nothing (the in-grammar reference) | understood, same decisions |
| `misspelt` | a vocabulary word of 4+ letters gets one edit (drop, double, swap, replace) | understood, same decisions |
| `filler` | a word never seen ("mate", "basically", ...) put in | understood, same decisions, or refused |
| `verb` | the turn verb replaced by one never seen ("veer left", "bear right") | understood, same decisions, or refused |
| `landmark` | the building named becomes a kind the towns do not have ("the church") | refused, naming the landmark |
| `impossible` | a manoeuvre the car cannot do or a negation is said instead | refused |

Each answer is scored `right` (what was wanted), `refused` (not understood, with a reason:
safe, the car keeps doing what it was doing, the operator is asked again) or `wrong`
(understood, but with other decisions than the person meant: the failure that matters).

    python -m sdv_language.oov_eval [--n 500] [--seed 0] [--checkpoint ENCODER] [--json F]

The gate reads the vocabulary of the encoder the node loads (the shipped one by default).
Pure but for reading that checkpoint: no rclpy.
"""

from __future__ import annotations

import argparse
import json
import string
import sys

import numpy as np

from sdv_base.cli import HelpFormatter

from .text_dataset import sample_instructions
from .tokenizer import Vocabulary
from .understanding import FILLERS, understand

UNSEEN_FILLERS = ("mate", "basically", "honestly", "cheers", "alright", "friend", "quickly", "literally", "boss", "dude")
UNSEEN_VERBS = ("veer", "bear", "swing", "steer", "swerve", "curve")
UNSEEN_LANDMARKS = ("church", "school", "hospital", "bakery", "fountain", "stadium", "library", "mosque")
IMPOSSIBLE = (
    "make a u-turn at the next junction",
    "don't turn left at the light",
    "reverse into the next street",
    "park at the small red house",
    "never take the second right",
    "turn around at the junction",
)
VERBS = ("turn", "take", "make", "hang", "go", "head", "keep", "drive", "carry", "continue")
SETS = ("heldout", "misspelt", "filler", "verb", "landmark", "impossible")


def _misspell(word: str, rng: np.random.Generator) -> str:
    k = int(rng.integers(1, len(word) - 1))
    kind = int(rng.integers(4))
    if kind == 0:
        return word[:k] + word[k + 1 :]  # a letter dropped
    if kind == 1:
        return word[:k] + word[k] + word[k:]  # a letter doubled
    if kind == 2:
        return word[: k - 1] + word[k] + word[k - 1] + word[k + 1 :]  # two swapped
    letters = [c for c in string.ascii_lowercase if c != word[k]]
    return word[:k] + letters[int(rng.integers(len(letters)))] + word[k + 1 :]  # one replaced


def variant(text: str, which: str, rng: np.random.Generator, vocab: Vocabulary) -> str | None:
    """The instruction changed as `which` says, or None when this one cannot carry it."""
    words = text.split()
    if which == "heldout":
        return text
    if which == "misspelt":
        cands = [i for i, w in enumerate(words) if len(w) >= 4 and w.isalpha() and w in vocab.index and w not in FILLERS]
        if not cands:
            return None
        i = cands[int(rng.integers(len(cands)))]
        bad = _misspell(words[i], rng)
        if bad in vocab.index:
            return None  # the edit made another vocabulary word: not a misspelling
        return " ".join(words[:i] + [bad] + words[i + 1 :])
    if which == "filler":
        i = int(rng.integers(len(words) + 1))
        return " ".join(words[:i] + [UNSEEN_FILLERS[int(rng.integers(len(UNSEEN_FILLERS)))]] + words[i:])
    if which == "verb":
        cands = [i for i, w in enumerate(words) if w in VERBS]
        if not cands:
            return None
        i = cands[0]
        return " ".join(words[:i] + [UNSEEN_VERBS[int(rng.integers(len(UNSEEN_VERBS)))]] + words[i + 1 :])
    if which == "landmark":
        from sdv_sim.town import TYPES

        heads = sorted({t.split()[-1] for t in TYPES}, key=len, reverse=True)
        for i, w in enumerate(words):
            if w in heads and i > 0 and words[i - 1] not in ("gas",):
                return " ".join(words[:i] + [UNSEEN_LANDMARKS[int(rng.integers(len(UNSEEN_LANDMARKS)))]] + words[i + 1 :])
        return None
    if which == "impossible":
        return IMPOSSIBLE[int(rng.integers(len(IMPOSSIBLE)))]
    raise ValueError(f"unknown set {which!r}; choose one of {', '.join(SETS)}")


def score(which: str, decisions: list[str], u) -> str:
    """right | refused | wrong, for the answer `u` to a variant whose decisions are `decisions`."""
    if which in ("landmark", "impossible"):
        return "right" if not u.understood else "wrong"
    if not u.understood:
        return "refused"
    return "right" if u.decisions == decisions else "wrong"


def evaluate(n: int = 500, seed: int = 0, vocab: Vocabulary | None = None) -> dict:
    vocab = vocab or Vocabulary.from_grammar()
    rng = np.random.default_rng([0x00F, seed])
    base = sample_instructions(n * 3, "train", seed, two_step=0.3)
    out: dict = {}
    for which in SETS:
        counts = {"right": 0, "refused": 0, "wrong": 0}
        examples: dict[str, list] = {"refused": [], "wrong": []}
        tried = 0
        for ins in base:
            if tried >= n:
                break
            text = variant(ins.text, which, rng, vocab)
            if text is None:
                continue
            tried += 1
            want = [c.name for c in ins.commands]
            u = understand(text, vocab)
            got = score(which, want, u)
            counts[got] += 1
            if got in examples and len(examples[got]) < 3:
                examples[got].append({"text": text, "wanted": want, "got": u.decisions if u.understood else u.reason})
        out[which] = {
            "n": tried,
            **counts,
            **{f"{k}_rate": round(v / tried, 4) if tried else None for k, v in counts.items()},
            "examples": examples,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sdv_language.oov_eval", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--n", type=int, default=500, help="instructions per set")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--checkpoint", default=None, help="the encoder whose vocabulary the gate reads (default: the shipped one)")
    a = ap.parse_args(argv)
    if a.checkpoint is None:
        from .classifier import DEFAULT_CHECKPOINT

        a.checkpoint = DEFAULT_CHECKPOINT
    if a.n < 1:
        ap.error("--n must be at least 1")
    from .encoder import load

    res = evaluate(a.n, a.seed, load(a.checkpoint)[1])
    print("| set | instructions | right | refused (safe) | wrong (understood, other decisions) |")
    print("|---|---|---|---|---|")
    for which, r in res.items():
        print(f"| {which} | {r['n']} | {r['right_rate']:.3f} | {r['refused_rate']:.3f} | {r['wrong_rate']:.3f} |")
    for which, r in res.items():
        for kind in ("wrong", "refused"):
            for e in r["examples"][kind][:2]:
                print(f"  {which} {kind}: {e['text']!r} -> {e['got']} (wanted {e['wanted']})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
