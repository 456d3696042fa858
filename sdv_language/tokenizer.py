"""Normalisation, validation and the vocabulary of instructions.

Every instruction entering sdv goes through `normalize` and `validate`, so a bad one
gets one clear reason (and the node keeps the previous instruction) instead of
silently becoming a sequence of unknown-word tokens.
"""

from __future__ import annotations

import json
import re
import unicodedata
from dataclasses import dataclass

MAX_TOKENS = 64
PAD, UNK = "<pad>", "<unk>"
_PUNCT = re.compile(r"[^\w\s]", re.UNICODE)


class InstructionError(ValueError):
    """An instruction that cannot be followed, with the reason."""


def normalize(raw: str | bytes) -> str:
    """Decode, reject control characters, lower-case, strip punctuation, squeeze spaces."""
    if isinstance(raw, (bytes, bytearray, memoryview)):
        try:
            raw = bytes(raw).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InstructionError(f"instruction is not valid UTF-8 (byte {exc.start})") from None
    bad = [c for c in raw if unicodedata.category(c) in ("Cc", "Cf") and c not in " \t\n"]
    if bad:
        raise InstructionError(f"instruction contains control character U+{ord(bad[0]):04X}")
    text = _PUNCT.sub(" ", raw.lower().replace("\t", " ").replace("\n", " "))
    text = " ".join(text.split())
    if not text:
        raise InstructionError("instruction is empty")
    return text


def tokenize(text: str) -> list[str]:
    return text.split()


@dataclass
class Vocabulary:
    words: list[str]

    def __post_init__(self) -> None:
        if self.words[:2] != [PAD, UNK]:
            raise ValueError("vocabulary must start with <pad>, <unk>")
        self.index = {w: i for i, w in enumerate(self.words)}

    def __len__(self) -> int:
        return len(self.words)

    def __eq__(self, other) -> bool:
        return isinstance(other, Vocabulary) and self.words == other.words

    @classmethod
    def from_grammar(cls) -> Vocabulary:
        from .grammar import all_words

        return cls([PAD, UNK] + sorted(all_words()))

    def encode(self, tokens: list[str]) -> list[int]:
        return [self.index.get(t, 1) for t in tokens]

    def decode(self, ids: list[int]) -> list[str]:
        return [self.words[i] for i in ids if i != 0]

    def unknown(self, tokens: list[str]) -> list[str]:
        return [t for t in tokens if t not in self.index]

    def to_json(self) -> str:
        return json.dumps(self.words)

    @classmethod
    def from_json(cls, s: str) -> Vocabulary:
        return cls(json.loads(s))


def validate(raw: str | bytes, vocab: Vocabulary) -> list[str]:
    """Tokens of a followable instruction, or InstructionError saying why not."""
    from sdv_sim.town import COLORS, SIZES, TEXTURES, TYPES

    text = normalize(raw)
    tokens = tokenize(text)
    if len(tokens) > MAX_TOKENS:
        raise InstructionError(f"instruction has {len(tokens)} tokens; at most {MAX_TOKENS} are allowed")
    if not any(t in vocab.index for t in tokens):
        raise InstructionError(f"no known word in {text!r}")
    # A building description must end in a building type the towns have.
    attrs = set(SIZES) | set(COLORS) | set(TEXTURES)
    type_words = {w for t in TYPES for w in t.split()}
    for m in re.finditer(r"\bthe ((?:\w+ )*?\w+)(?= then\b| and\b| after\b| when\b|$)", text):
        phrase = m.group(1).split()
        places = {"light", "intersection", "junction", "crossing", "street"}
        if any(w in attrs for w in phrase) and not any(w in type_words | places for w in phrase):
            described = " ".join(w for w in phrase)
            raise InstructionError(f"{described!r} names no building type; towns have {', '.join(TYPES)}")
    return tokens
