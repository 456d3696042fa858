"""Deciding whether an instruction is understood, before it is put in force.

The encoder embeds any string; on its own it guesses (a misspelt "right" came out as
LEFT with full confidence). This gate reads the text against what sdv can do and says
one of:

- understood: the text the encoder should embed (normalised: contractions, case,
  punctuation, fillers and politeness removed, near misspellings of vocabulary words
  corrected, a spoken correction applied) and the decisions it asks for in order
  (`LowLevelCommand` names);
- a control intent, said on its own: `stop` ("stop", "pull over", "halt"), `wait` ("wait",
  "hold on"), `resume` ("go on", "continue", "carry on", "keep going") or `cancel`
  ("cancel", "forget it", "never mind", "scratch that"): not a route, so no embedding;
  the encoder node passes it on to the policy on instruction/intent;
- not understood, with a reason the operator can act on: an unknown landmark ("I don't
  know the landmark 'church'"), a manoeuvre the car cannot do ("'u-turn' is not something
  I can do"), a negation ("tell me where to go rather than where not to"; a bare negation
  also says which way it negates, `negated`, so the node can cancel an instruction in
  force that asks for it), an ambiguity ("was that left or right?"), a sentence in another
  language ("I only understand English"), words it does not know, or no decision at all.

Pure and rule-based on the grammar's vocabulary, so the shipped encoder's weights (and
the identity the policy checks) are unchanged.
"""

from __future__ import annotations

import difflib
import functools
import re
from dataclasses import dataclass, field

import numpy as np

from .tokenizer import InstructionError, Vocabulary, normalize

CONTRACTIONS = {
    "don't": "do not",
    "dont": "do not",
    "doesn't": "does not",
    "can't": "cannot",
    "won't": "will not",
    "let's": "let us",
    "i'd": "i would",
    "you'll": "you will",
    "it's": "it is",
    "there's": "there is",
    "we're": "we are",
    "you're": "you are",
    "isn't": "is not",
    "shouldn't": "should not",
}
# Words that carry no instruction: dropped before anything else looks at the text.
FILLERS = {
    "please",
    "um",
    "umm",
    "uh",
    "uhh",
    "er",
    "erm",
    "hmm",
    "ok",
    "okay",
    "so",
    "hey",
    "kindly",
    "just",
    "now",
    "well",
    "thanks",
    "thank",
    "car",
    "could",
    "can",
    "would",
    "will",
    "you",
    "u",
    "mind",
    "like",
    "we",
    "us",
    "let",
    "i",
    "want",
    "to",
    "need",
    "should",
    "go",
    "be",
    "and",
    "there",
    "buddy",
    "pal",
    "sir",
}
# Words that join or oppose two ways: never dropped as filler-like (MiniLM puts 'or' and 'but' nearest 'and').
NEVER_FILLERS = {"or", "but", "either", "if", "unless", "instead", "only"}
# Kept although they are fillers elsewhere: words of the grammar itself.
NEGATIONS = {"not", "never", "dont", "avoid", "without", "except", "nor"}
CORRECTION_MARKERS = (
    "no wait",
    "i mean",
    "no sorry",
    "sorry",
    "actually",
    "wait",
    "rather",
    "no",
    "i meant",
    "make that",
    "correction",
)
IMPOSSIBLE = {
    ("u", "turn"): "u-turn",
    ("uturn",): "u-turn",
    ("turn", "around"): "turning around",
    ("reverse",): "reversing",
    ("back", "up"): "backing up",
    ("park",): "parking",
    ("overtake",): "overtaking",
    ("fly",): "flying",
    ("change", "lanes"): "changing lanes",
    ("change", "lane"): "changing lanes",
    ("roundabout",): "a roundabout",
    ("exit",): "taking an exit",
    ("speed", "up"): "changing speed on request",
    ("slow", "down"): "changing speed on request",
    ("stop",): "stopping at a place",
    ("pull", "over"): "pulling over at a place",
}
# Control intents: only when the whole utterance (politeness aside) is one of these.
INTENTS = {
    "stop": ("stop", "stop here", "stop the car", "stop now", "halt", "pull over", "pull over here", "brake", "emergency stop"),
    "wait": ("wait", "wait here", "hold on", "hang on", "hold", "wait a moment", "wait a second", "wait a minute", "one moment"),
    "resume": ("go on", "continue", "carry on", "keep going", "drive on", "resume", "keep driving", "move on", "you can go"),
    "cancel": (
        "cancel",
        "cancel that",
        "cancel it",
        "forget it",
        "forget that",
        "never mind",
        "nevermind",
        "scratch that",
        "cancel the instruction",
        "forget what i said",
    ),
}
POLITE = {
    "please",
    "ok",
    "okay",
    "hey",
    "now",
    "um",
    "umm",
    "uh",
    "er",
    "erm",
    "hmm",
    "thanks",
    "thank",
    "you",
    "so",
    "well",
    "just",
}
# Function words of the languages a passenger is likeliest to try instead (a feature, not the
# vocabulary judge): a sentence of words the grammar does not know, with two of these, is not English.
FOREIGN_FUNCTION_WORDS = {
    "der", "die", "das", "und", "nach", "links", "rechts", "an", "bei", "zur", "zum", "bitte", "sie", "geradeaus",
    "el", "la", "los", "las", "en", "del", "por", "izquierda", "derecha", "gira", "recto", "siga",
    "le", "les", "à", "au", "et", "gauche", "droite", "tournez", "tout", "droit", "prochain",
    "il", "alla", "sinistra", "destra", "dritto", "o", "na", "em", "esquerda", "direita",
}  # fmt: skip
ONLY_ENGLISH = "I only understand English: say where to go, e.g. 'turn left at the next junction'"

DIRECTIONS = {"left": "LEFT", "right": "RIGHT", "straight": "STRAIGHT"}  # the training wording's (issue 32)
PLACE_HEADS = {"intersection", "junction", "crossing", "light", "street", "station"}


@dataclass
class Understanding:
    understood: bool
    text: str = ""  # what the encoder embeds (when understood)
    decisions: list[str] = field(default_factory=list)
    reason: str = ""
    corrected: dict[str, str] = field(default_factory=dict)  # misspelt word -> vocabulary word
    ignored: dict[str, str] = field(default_factory=dict)  # unseen word taken as a filler -> the filler it is like
    intent: str | None = None  # stop | wait | resume | cancel: a control intent, not a route
    negated: list[str] = field(default_factory=list)  # a bare negation: the ways it says not to go
    extra: dict = field(default_factory=dict)  # the learned judge's account: heard, reading, confidence, ask
    offer: Understanding | None = None  # asked back: what a 'yes' puts in force (learned_gate)

    def status(self) -> dict:
        if self.intent:
            return {"ok": True, "understood": True, "intent": self.intent}
        if self.understood:
            return {
                "ok": True,
                "understood": True,
                "text": self.text,
                "decisions": self.decisions,
                "corrected": self.corrected,
                "ignored": self.ignored,
            }
        return {"ok": False, "understood": False, "reason": self.reason}


def _expand(raw: str) -> str:
    text = raw.lower().replace("\u2019", "'")
    for k, v in CONTRACTIONS.items():
        text = re.sub(rf"\b{re.escape(k)}\b", v, text)
    return text


def _one_edit(a: str, b: str) -> bool:
    """Whether b is a dropped, added or replaced letter away from a."""
    if abs(len(a) - len(b)) > 1 or a == b:
        return False
    if len(a) == len(b):
        return sum(x != y for x, y in zip(a, b, strict=False)) == 1
    short, long_ = (a, b) if len(a) < len(b) else (b, a)
    return any(long_[:i] + long_[i + 1 :] == short for i in range(len(long_)))


def _spell(word: str, vocab: Vocabulary) -> str | None:
    """The vocabulary word a near misspelling meant (None when none is close enough)."""
    if len(word) < 3:
        return None
    for i in range(len(word) - 1):  # one swapped pair of letters ('lfet', 'rigth')
        swapped = word[:i] + word[i + 1] + word[i] + word[i + 2 :]
        if swapped in vocab.index:
            return swapped
    if is_english_word(word):
        return None  # a real word ('steer', 'mate') is not a misspelling of another: it is unknown
    if len(word) >= 4:  # one letter dropped, doubled or mistyped ('onje', 'habg'), when only one word fits
        near = [w for w in vocab.words[2:] if len(w) >= 4 and _one_edit(word, w)]
        if len(near) == 1:
            return near[0]
        if len(near) > 1:
            return None  # 'lught': light or right? ambiguous, ask
    words = [w for w in vocab.words[2:] if abs(len(w) - len(word)) <= 2]
    cutoff = 0.75 if len(word) >= 5 else 0.8
    hit = difflib.get_close_matches(word, words, n=2, cutoff=cutoff)
    if not hit:
        return None
    # two equally close candidates of different meaning (e.g. 'lihgt' / 'right'): ambiguous
    if (
        len(hit) == 2
        and difflib.SequenceMatcher(None, word, hit[0]).ratio() == difflib.SequenceMatcher(None, word, hit[1]).ratio()
    ):
        return None
    return hit[0]


FILLER_SIMILARITY = 0.30  # cosine to a known filler above which an unseen word is taken as one


@functools.lru_cache(maxsize=1)
def _filler_table(vocab_words: tuple[str, ...]):
    """MiniLM's input word-piece vectors of the vocabulary's words and of the known
    fillers (normalised), or None without the MiniLM package."""
    got = _minilm()
    if got is None:
        return None
    table, pieces = got
    # A filler stays one in a vocabulary that has it ('please', 'okay' in the widened one), but
    # not a word of the grammar ('and' of "and then": 'or' and 'but' would be dropped as like it).
    from .grammar import all_words

    fillers = sorted(FILLERS - all_words())
    words = [w for w in vocab_words if w in pieces and w not in fillers] + [f for f in fillers if f in pieces]
    m = np.stack([table[pieces[w]] for w in words])
    m /= np.linalg.norm(m, axis=1, keepdims=True) + 1e-9
    return words, set(fillers), m, table, pieces


def is_english_word(word: str) -> bool:
    """Whether a word is whole in MiniLM's word-piece vocabulary (30,522 pieces of common
    English); False without the MiniLM package."""
    got = _minilm()
    return got is not None and word in got[1] and len(word) >= 4


@functools.lru_cache(maxsize=1)
def _minilm():
    try:
        from .word_vectors import minilm_table

        return minilm_table()
    except (ImportError, OSError, ValueError):
        return None


def filler_like(word: str, vocab: Vocabulary) -> str | None:
    """The known filler an unseen word is like ('mate' -> 'buddy', 'cheers' -> 'thanks'),
    by MiniLM's word-piece vectors: only a whole word of MiniLM's vocabulary (so not a
    misspelling that falls apart into pieces) whose nearest word among the vocabulary
    and the fillers is a filler, with cosine at least FILLER_SIMILARITY. None otherwise,
    and always without the MiniLM package: the word then stays unknown and is refused."""
    got = _filler_table(tuple(vocab.words[2:]))
    if got is None:
        return None
    words, fillers, m, table, pieces = got
    if word not in pieces:
        return None
    v = table[pieces[word]]
    sims = m @ (v / (np.linalg.norm(v) + 1e-9))
    k = int(np.argmax(sims))
    return words[k] if words[k] in fillers and sims[k] >= FILLER_SIMILARITY else None


# Words that begin an action phrase: where a negated or corrected clause ends.
ACTION_STARTS = {"turn", "take", "make", "hang", "go", "head", "keep", "drive", "carry", "continue", "proceed", "stay"}
NOT_WHERE_NOT_TO = "I follow where to go, not where not to: tell me which way to turn"
THEN_WORDS = {"then", "after", "afterwards"}  # a second step follows: two ways are not a contradiction


def _place_phrase(tokens: list[str]) -> list[str]:
    """The place a clause names, as 'at/from/by the ...' ('when you reach the bank' ->
    'at the bank'), up to the next action phrase; [] when it names none."""
    for k in range(len(tokens) - 1):
        if tokens[k + 1] == "the" and tokens[k] in ("at", "from", "by", "reach", "see", "to"):
            end = next((i for i in range(k + 2, len(tokens)) if tokens[i] in ACTION_STARTS), len(tokens))
            head = [tokens[k]] if tokens[k] in ("at", "from", "by") else ["at"]
            return head + tokens[k + 1 : end]
    return []


def _apply_negation(tokens: list[str]) -> tuple[list[str], str | None]:
    """'do not turn left at the light turn right' -> 'turn right at the light'; 'turn
    right at the light not left' -> 'turn right at the light'. A negation with nothing
    to do instead ('do not turn left'), a negation of the same way as is asked, a
    negation other than 'not' / 'never', or what is left asking more than one way
    without a 'then', is not understood. Returns (tokens, None) or (tokens, reason)."""
    neg = [i for i, t in enumerate(tokens) if t in NEGATIONS]
    if not neg:
        return tokens, None
    i = neg[0]
    if tokens[i] not in ("not", "never") or len(neg) > 1:
        return tokens, NOT_WHERE_NOT_TO
    start = i - 1 if i and tokens[i - 1] == "do" else i
    j = next((k for k in range(i + 1, len(tokens)) if tokens[k] in DIRECTIONS), None)
    if j is None:
        return tokens, NOT_WHERE_NOT_TO
    # the negated clause ends where an action phrase or another way begins ('not left, straight')
    end = next(
        (
            k
            for k in range(j + 1, len(tokens))
            if tokens[k] in ACTION_STARTS or (tokens[k] in DIRECTIONS and DIRECTIONS[tokens[k]] != DIRECTIONS[tokens[j]])
        ),
        len(tokens),
    )
    span, rest = tokens[start:end], tokens[:start] + tokens[end:]
    wanted = decisions_in(rest)
    if not wanted:
        return tokens, NOT_WHERE_NOT_TO
    if DIRECTIONS[tokens[j]] in wanted:
        return tokens, f"you said both to go {tokens[j]} and not to: which way should I go?"
    if len(wanted) > 1 and not any(t in THEN_WORDS for t in rest):
        return tokens, "I heard more than one way there: tell me one at a time"
    if not _place_phrase(rest):
        rest = rest + _place_phrase(span)
    return rest, None


def _apply_correction(tokens: list[str]) -> tuple[list[str], str | None]:
    """'turn left no right' -> 'turn right'; 'turn left sorry turn right at the bank' ->
    'turn right at the bank'; 'turn left at the bank no keep going straight' -> 'keep
    going straight at the bank' (the place carried over). Returns (tokens, None) or
    (tokens, reason)."""
    text = " ".join(tokens)
    for marker in CORRECTION_MARKERS:
        m = re.search(rf"(?:^| )({re.escape(marker)})(?: |$)", text)
        if not m:
            continue
        before, after = text[: m.start(1)].split(), text[m.end(1) :].split()
        if not before:
            continue  # "no, ..." at the start is not a correction of anything
        dirs_after = [t for t in after if t in DIRECTIONS]
        if not after or not dirs_after:
            return tokens, "I heard a correction but not what it corrects to: which way should I go?"
        if len(after) <= 2 and len(dirs_after) == 1 and not any(t in ACTION_STARTS for t in after):  # "no, right"
            idx = [i for i, t in enumerate(before) if t in DIRECTIONS]
            if not idx:
                return tokens, "I heard a correction but not what it corrects: which way should I go?"
            before[idx[-1]] = dirs_after[0]
            return before, None
        if not _place_phrase(after) and not any(t in THEN_WORDS for t in after):
            after = after + _place_phrase(before)
        return after, None
    return tokens, None


@functools.lru_cache(maxsize=8)
def _gate_words(words: tuple[str, ...]) -> Vocabulary:
    from . import widening
    from .grammar import heldout_only_words

    held = heldout_only_words() - widening.training_words()
    return Vocabulary([w for w in words if w not in held])


def gate_vocabulary(vocab: Vocabulary) -> Vocabulary:
    """The words the gate judges with: the encoder's vocabulary less the words only the
    grammar's held-out wording uses (grammar.heldout_only_words; those the widened training
    variants also use, as 'to' in 'turn to the left', stay)."""
    return _gate_words(tuple(vocab.words))


def understand(raw: str | bytes, vocab: Vocabulary) -> Understanding:  # noqa: C901 (over the cap of 15: to split, issue 34)
    """Read one instruction. Never raises: bad input is an Understanding with a reason."""
    vocab = gate_vocabulary(vocab)
    try:
        if isinstance(raw, (bytes, bytearray, memoryview)):
            try:
                raw = bytes(raw).decode("utf-8")
            except UnicodeDecodeError:
                normalize(raw)  # raises with the byte's position
        text = normalize(_expand(str(raw)).replace("-", " "))
    except InstructionError as exc:
        return Understanding(False, reason=str(exc))
    tokens = text.split()
    intent = intent_of(tokens)
    if intent:
        return Understanding(True, intent=intent)
    if _foreign(tokens, vocab):
        return Understanding(False, reason=ONLY_ENGLISH)
    # manoeuvres the car cannot do
    for pattern, name in IMPOSSIBLE.items():
        n = len(pattern)
        if any(tuple(tokens[i : i + n]) == pattern for i in range(len(tokens) - n + 1)):
            now = " (say just 'stop' and I stop now)" if pattern in (("stop",), ("pull", "over")) else ""
            return Understanding(
                False,
                reason=f"'{name}' is not something I can do: I can turn left or right or go straight at a junction{now}",
            )
    # near misspellings of vocabulary words (before fillers, so 'rigth' is not dropped)
    corrected = {}
    for i, t in enumerate(tokens):
        if t not in vocab.index and t not in FILLERS and t not in NEGATIONS and not any(t == m for m in CORRECTION_MARKERS):
            fix = _spell(t, vocab)
            if fix:
                corrected[t] = fix
                tokens[i] = fix
    tokens, why = _apply_negation(tokens)
    if why:
        return Understanding(False, reason=why, negated=_negated(tokens) if why == NOT_WHERE_NOT_TO else [])
    tokens, why = _apply_correction(tokens)
    if why:
        return Understanding(False, reason=why)
    # words never seen that are like a filler ('mate', 'cheers'): dropped, and said so
    ignored = {
        t: f
        for t in tokens
        if t not in vocab.index and t not in FILLERS and t not in NEVER_FILLERS and (f := filler_like(t, vocab))
    }
    tokens = [t for t in tokens if t not in ignored]
    tokens = [t for t in tokens if t not in FILLERS or (t in vocab.index and _grammar_use(t, tokens))]
    joined = " ".join(tokens)
    if re.search(r"\b(left or right|right or left)\b", joined):
        return Understanding(False, reason="was that left or right?")
    # unknown landmarks: 'the <words>' with a word outside the vocabulary
    for m in re.finditer(
        r"\bthe ((?:\w+ )*?\w+)(?= then\b| and\b| after\b| when\b| afterwards\b|$| turn\b| take\b"
        r"| make\b| keep\b| head\b| drive\b| hang\b| go\b| carry\b| continue\b)",
        joined,
    ):
        phrase = m.group(1).split()
        unknown = [w for w in phrase if w not in vocab.index]
        if unknown:
            from sdv_sim.town import TYPES

            return Understanding(
                False,
                reason=f"I don't know the landmark '{' '.join(phrase)}' (the towns have "
                f"{', '.join(TYPES)}, junctions and lights)",
            )
    unknown = [t for t in tokens if t not in vocab.index]
    if unknown:
        return Understanding(
            False, reason=f"I don't know the word{'s' if len(unknown) > 1 else ''} {', '.join(repr(u) for u in unknown)}"
        )
    decisions = decisions_in(tokens)
    if not decisions:
        return Understanding(False, reason="I don't hear a direction in that: left, right or straight?")
    if len(tokens) > 64:
        return Understanding(False, reason=f"instruction has {len(tokens)} words; at most 64")
    return Understanding(True, joined, decisions, corrected=corrected, ignored=ignored)


def intent_of(tokens: list[str]) -> str | None:
    """The control intent an utterance is, said on its own ('please stop', 'ok, go on now');
    None for anything else ('stop at the church' is a place, not an intent)."""
    core = [t for t in tokens if t not in POLITE]
    while core and core[-1] in ("the", "car"):  # 'stop the car' is in the table; 'hold on the car' is not
        if " ".join(core) in {p for v in INTENTS.values() for p in v}:
            break
        core = core[:-1]
    phrase = " ".join(core)
    return next((name for name, phrases in INTENTS.items() if phrase in phrases), None)


def _negated(tokens: list[str]) -> list[str]:
    """The ways a bare negation says not to go ('do not turn left' -> ['LEFT'])."""
    neg = [i for i, t in enumerate(tokens) if t in NEGATIONS]
    if not neg:
        return []
    return decisions_in(tokens[neg[0] + 1 :])


def _foreign(tokens: list[str], vocab: Vocabulary) -> bool:
    """A sentence in another language: letters outside English's, or two or more of the
    commonest function words of other languages among words the grammar does not know."""
    unknown = [t for t in tokens if t not in vocab.index]
    if not tokens or len(unknown) < max(2, len(tokens) // 2):
        return False
    if any(not t.isascii() for t in unknown):
        return True
    return sum(t in FOREIGN_FUNCTION_WORDS for t in unknown) >= 2


GRAMMAR_USES = {
    "go": r"\bgo (left|right|straight|through)\b",
    "to": r"\bget to\b",
    "you": r"\b(when|once) you\b|\byou (reach|see|get)\b",
    "and": r"\band then\b",
}


def _grammar_use(word: str, tokens: list[str]) -> bool:
    """Whether a filler-looking vocabulary word is part of a grammar phrase here ('go
    left', 'get to the', 'when you reach', 'and then')."""
    pattern = GRAMMAR_USES.get(word)
    return pattern is not None and re.search(pattern, " ".join(tokens)) is not None


def decisions_in(tokens: list[str]) -> list[str]:
    """The directions asked for, in order. 'straight ahead' and 'carry on ahead' are one
    decision; 'the second right' is RIGHT (which junction is the policy's business)."""
    out, prev = [], None
    for i, t in enumerate(tokens):
        d = DIRECTIONS.get(t)
        if d is None:
            prev = None
            continue
        if t == "through" and (i == 0 or tokens[i - 1] != "go"):
            continue
        if d == "STRAIGHT" and prev == "STRAIGHT":
            continue
        out.append(d)
        prev = d
    return out
