"""sdv-language-bench: how long the encoder node's work takes per instruction, on one core:
the judge (text to plan, intent or refusal: the learned understanding model by default, or
the rule gate) and, for what it accepts, the instruction's plan and its 128-d embedding;
the time per instruction from the raw text to everything the node publishes, mean / p50 /
p95 / max.

    sdv-language-bench [--instructions N] [--seed S] [--understanding learned|rules] [--json F]

The instructions: the held-out natural set (`test/data/natural_instructions.tsv`, as a
passenger says them) and N generated ones (training and held-out wording), each timed
separately after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from sdv_base.arguments import non_negative_int
from sdv_base.cli import HelpFormatter, one_line_errors


def _time_one(text: str, encoder, vocab, understander=None) -> float:
    from torch import inference_mode

    from .encoder import embed_text
    from .learned_gate import judge
    from .plan import instruction_plan
    from .understanding import understand

    t0 = time.perf_counter()
    u = judge(text, understander, vocab) if understander is not None else understand(text, vocab)
    if u.understood and not u.intent:
        with inference_mode():
            embed_text(encoder, vocab, u.text)
        instruction_plan(u.text)
    return (time.perf_counter() - t0) * 1000.0


def figures(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {
        "n": int(a.size),
        "mean_ms": round(float(a.mean()), 3),
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p95_ms": round(float(np.percentile(a, 95)), 3),
        "max_ms": round(float(a.max()), 3),
    }


@one_line_errors("sdv-language-bench")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-language-bench", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--instructions", type=non_negative_int, default=500, help="generated instructions to time (default 500)")
    ap.add_argument("--seed", type=non_negative_int, default=0, help="the generator's seed (default 0)")
    ap.add_argument("--understanding", choices=("learned", "rules"), default="learned", help="the judge timed (default learned)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from .classifier import DEFAULT_CHECKPOINT
    from .encoder import load
    from .natural_eval import read_rows
    from .text_dataset import sample_instructions

    encoder, vocab, _ = load(DEFAULT_CHECKPOINT)
    understander = None
    if a.understanding == "learned":
        from .understanding_model import load as load_understander

        understander = load_understander()
    natural = [r.text for r in read_rows()]
    half = a.instructions // 2
    generated = [
        i.text
        for i in sample_instructions(half, "train", a.seed, two_step=0.3)
        + sample_instructions(a.instructions - half, "heldout", a.seed, two_step=0.3)
    ]
    for t in natural[:20]:  # warm-up
        _time_one(t, encoder, vocab, understander)
    out: dict = {"natural": figures([_time_one(t, encoder, vocab, understander) for t in natural])}
    if generated:
        out["generated"] = figures([_time_one(t, encoder, vocab, understander) for t in generated])
    out["threads"] = 1
    out["understanding"] = a.understanding
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
