"""What an instruction embedding carries: linear probes on the shipped encoder.

    python -m sdv_language.probe [--checkpoint F] [--n 3000]

Generated instructions (30% two-step) are embedded; a least-squares linear probe is fit
on one sample and scored on another for the first step's direction, its junction (0 / 1
/ 2+), and the second step's direction (0 = none), each beside the accuracy of always
guessing the commonest. (The shipped encoder: directions 1.00 / 0.999, junction 0.63
against 0.60: it does not say which junction.)
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from sdv_base.cli import HelpFormatter

from .classifier import DEFAULT_CHECKPOINT
from .encoder import embed_text, load
from .text_dataset import sample_instructions
from .tokenizer import InstructionError


def _data(enc, vocab, n: int, seed: int):
    X, labels = [], []
    for i in sample_instructions(n, "train", seed, two_step=0.3):
        try:
            X.append(embed_text(enc, vocab, i.text))
        except InstructionError:
            continue
        second = i.commands[1].name if len(i.commands) > 1 else "none"
        labels.append((i.commands[0].name, min(i.junction_indices[0], 2), second))
    return np.asarray(X, np.float64), [np.asarray(c) for c in zip(*labels, strict=False)]


def probe(xa: np.ndarray, ya: np.ndarray, xb: np.ndarray, yb: np.ndarray) -> tuple[float, float]:
    """(probe accuracy on b, majority accuracy on b)."""
    classes = np.unique(ya)
    w = np.linalg.lstsq(np.c_[xa, np.ones(len(xa))], (ya[:, None] == classes[None]).astype(float), rcond=None)[0]
    pred = classes[np.argmax(np.c_[xb, np.ones(len(xb))] @ w, 1)]
    return float(np.mean(pred == yb)), float(max(np.mean(yb == c) for c in classes))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sdv_language.probe", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT)
    ap.add_argument("--n", type=int, default=3000)
    a = ap.parse_args(argv)
    enc, vocab, _ = load(a.checkpoint)
    xa, ya = _data(enc, vocab, a.n, 1)
    xb, yb = _data(enc, vocab, a.n, 2)
    out = {}
    for name, la, lb in zip(("first direction", "first junction (0/1/2+)", "second direction"), ya, yb, strict=False):
        acc, base = probe(xa, la, xb, lb)
        out[name] = {"probe": round(acc, 3), "majority": round(base, 3)}
        print(f"{name:24s} probe {acc:.3f}  (always the commonest: {base:.3f})")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
