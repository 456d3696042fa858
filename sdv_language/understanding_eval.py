"""The learned judge on generated language it was not trained on, as the node judges (the
threshold, the rule gate as second opinion):

    python -m sdv_language.understanding_eval [--n 1000] [--checkpoint F] [--json F]

* `validation_stream_1`: the corpus's validation wording, sentences the threshold's choice
  never saw (stream 1): read right, accepted, wrong among accepted;
* `grammar_heldout`: the grammar's held-out wording (the phrasing suite's held-out row,
  never in the corpus): accepted with the decisions meant, refused, misread;
* `widened_heldout`: the widening's held-out variants (`widening.py`; their words are
  partly in the corpus, so not held out from this model): the same figures.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sdv_base.cli import HelpFormatter


def _decisions_score(texts_and_decisions, understander, vocab) -> dict:
    from .learned_gate import judge

    n = right = refused = wrong = 0
    examples = []
    for text, decisions in texts_and_decisions:
        n += 1
        u = judge(text, understander, vocab)
        if not u.understood or u.intent:
            refused += 1
        elif u.decisions == decisions:
            right += 1
        else:
            wrong += 1
            examples.append({"text": text, "meant": decisions, "got": u.extra.get("reading")})
    return {
        "n": n,
        "right": right,
        "refused": refused,
        "misread": wrong,
        "right_rate": round(right / max(n, 1), 4),
        "misread_examples": examples[:10],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m sdv_language.understanding_eval",
        description=__doc__,
        formatter_class=HelpFormatter,
    )
    ap.add_argument("--n", type=int, default=1000, help="sentences per set")
    ap.add_argument("--checkpoint", default="", help="understanding checkpoint (default: the shipped one)")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from .classifier import DEFAULT_CHECKPOINT
    from .encoder import load
    from .learned_gate import UNSURE, judge
    from .text_dataset import sample_instructions
    from .understanding_corpus import corpus
    from .understanding_model import DEFAULT_CHECKPOINT as UNDERSTANDING
    from .understanding_model import load as load_understander
    from .understanding_train import same
    from .widening import sample_widened

    understander = load_understander(a.checkpoint or UNDERSTANDING)
    vocab = load(DEFAULT_CHECKPOINT)[1]
    out: dict = {"threshold": understander.threshold}
    val = corpus(a.n, "val", 0, stream=1)
    acted = right_acted = right = 0
    for text, truth, _ in val:
        r = understander.read(text)
        ok = same(r, truth)
        right += ok
        u = judge(text, understander, vocab)
        if u.offer is None and u.reason != UNSURE:  # acted on (taken, obeyed or refused), not asked back
            acted += 1
            right_acted += ok
    out["validation_stream_1"] = {
        "n": len(val),
        "read_right": round(right / len(val), 4),
        "acted_on": round(acted / len(val), 4),
        "wrong_among_acted_on": round(1 - right_acted / max(acted, 1), 4),
    }
    grammar = sample_instructions(a.n, "heldout", 11, two_step=0.3)
    out["grammar_heldout"] = _decisions_score([(i.text, [c.name for c in i.commands]) for i in grammar], understander, vocab)
    widened = sample_widened(a.n, "heldout", 11)
    out["widened_heldout"] = _decisions_score([(w.text, [c.name for c in w.commands]) for w in widened], understander, vocab)
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
