"""sdv-train-instruction-classifier: the ModelV1-style baseline, text -> LEFT/RIGHT/STRAIGHT.

It answers one question before any driving: does the encoder separate "left" from
"right" at all (thesis Figure 4.6 found off-the-shelf sentence embeddings did not)?
Trains the GRU encoder with a linear head on generated single-decision instructions of
the training phrasing, then prints accuracy on fresh training-phrasing instructions and
on instructions worded only in held-out ways, and draws the cosine-similarity matrix of
embeddings across commands.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch
from torch import nn

from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_sim.commands import DECISIONS

from . import encoder as enc_mod
from .encoder import EncoderConfig, InstructionEncoder, batch_ids
from .text_dataset import sample_instructions
from .tokenizer import Vocabulary, normalize, tokenize

LABELS = {c: i for i, c in enumerate(DECISIONS)}
DEFAULT_CHECKPOINT = os.path.join(os.path.dirname(__file__), "checkpoints", "instruction_encoder.pt")


def _vectors(kind: str, vocab: Vocabulary, dim: int, seed: int) -> tuple[np.ndarray, float]:
    from . import word_vectors as wv

    if kind == "random":
        return wv.random_vectors(vocab, dim, seed), 0.0
    if kind == "minilm":
        return wv.minilm_vectors(vocab, seed)
    if kind.startswith("glove:"):
        return wv.load_glove(kind[6:], vocab, seed)
    raise ValueError(f"unknown word vectors {kind!r}; choose random, minilm or glove:<path>")


class Classifier(nn.Module):
    def __init__(self, encoder: InstructionEncoder):
        super().__init__()
        self.encoder = encoder
        self.head = nn.Linear(encoder.cfg.out_dim, len(DECISIONS))

    def forward(self, ids, lengths):
        return self.head(self.encoder(ids, lengths))


def _tensors(instructions, vocab):
    toks = [tokenize(normalize(i.text)) for i in instructions]
    ids, lengths = batch_ids(toks, vocab)
    y = torch.tensor([LABELS[i.commands[0]] for i in instructions])
    return ids, lengths, y


@torch.no_grad()
def accuracy(model: Classifier, instructions, vocab) -> float:
    model.eval()
    ids, lengths, y = _tensors(instructions, vocab)
    return float((model(ids, lengths).argmax(1) == y).float().mean())


def train(
    vectors: str = "random", freeze: bool = False, steps: int = 1500, batch: int = 64, seed: int = 0, lr: float = 3e-3, log=print
) -> tuple[Classifier, Vocabulary, dict]:
    torch.manual_seed(seed)
    vocab = Vocabulary.from_grammar()
    vec, coverage = _vectors(vectors, vocab, 64, seed)
    cfg = EncoderConfig(len(vocab), word_dim=vec.shape[1], vectors=vectors, freeze_vectors=freeze)
    model = Classifier(InstructionEncoder(cfg, vec))
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr)
    data = sample_instructions(steps * batch // 4, "train", seed)
    ids, lengths, y = _tensors(data, vocab)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        model.train()
        k = torch.from_numpy(rng.integers(0, len(y), batch))
        loss = nn.functional.cross_entropy(model(ids[k], lengths[k]), y[k])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 250 == 0 or step == steps:
            log(f"step {step}/{steps} loss {loss.item():.4f} ({(time.perf_counter() - t0) / step * 1e3:.1f} ms/step)")
    info = {
        "vectors": vectors,
        "freeze": freeze,
        "steps": steps,
        "batch": batch,
        "seed": seed,
        "vector_coverage": coverage,
        "train_seconds": time.perf_counter() - t0,
    }
    return model, vocab, info


def evaluate(model: Classifier, vocab: Vocabulary, n: int = 3000, seed: int = 1) -> dict:
    train_eval = sample_instructions(n, "train", seed + 1000)
    held = sample_instructions(n, "heldout", seed + 2000, heldout_only=True)
    from .grammar import HELDOUT_ACTIONS

    new_words = [a for v in HELDOUT_ACTIONS.values() for a in v]
    by_action = [i for i in held if any(a in i.text for a in new_words)]
    other = [i for i in held if not any(a in i.text for a in new_words)]
    unseen_kw = [i for i in held if any(a in i.text for a in ("carry on ahead", "go through"))]
    unk = [i for i in held if any(w not in vocab.index for w in tokenize(normalize(i.text)))]
    return {
        "train_phrasing_acc": accuracy(model, train_eval, vocab),
        "heldout_phrasing_acc": accuracy(model, held, vocab),
        "heldout_n": len(held),
        "heldout_new_synonym_acc": accuracy(model, by_action, vocab),
        "heldout_new_template_or_pair_acc": accuracy(model, other, vocab),
        "heldout_no_direction_word_acc": accuracy(model, unseen_kw, vocab) if unseen_kw else float("nan"),
        "heldout_examples": [i.text for i in held[:5]],
        "_held": held,
        "_unk": len(unk),
    }


@torch.no_grad()
def cosine_picture(model: Classifier, vocab: Vocabulary, path: str, per_command: int = 40, seed: int = 5) -> np.ndarray:
    """Cosine similarity of instruction embeddings, sorted by command; returns the 3x3
    matrix of mean similarities (rows/cols LEFT, RIGHT, STRAIGHT)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pool = sample_instructions(per_command * 6, "heldout", seed)
    chosen = []
    for c in DECISIONS:
        chosen += [i for i in pool if i.commands[0] == c][:per_command]
    model.eval()
    ids, lengths, y = _tensors(chosen, vocab)
    e = model.encoder(ids, lengths)
    e = e / e.norm(dim=1, keepdim=True)
    sim = (e @ e.T).numpy()
    y = y.numpy()
    means = np.array([[sim[np.ix_(y == a, y == b)].mean() for b in range(3)] for a in range(3)])
    fig, ax = plt.subplots(figsize=(6, 5), dpi=120)
    im = ax.imshow(sim, vmin=-1, vmax=1, cmap="RdBu_r")
    ticks = [per_command * k + per_command / 2 for k in range(3)]
    ax.set_xticks(ticks, [c.name for c in DECISIONS])
    ax.set_yticks(ticks, [c.name for c in DECISIONS])
    ax.set_title("cosine similarity of instruction embeddings\n(train + held-out phrasings, sorted by command)", fontsize=8)
    fig.colorbar(im)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return means


@one_line_errors("sdv-train-instruction-classifier")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-train-instruction-classifier", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--vectors", default="random", help="random | minilm | glove:<path>")
    ap.add_argument("--freeze", action="store_true", help="keep the word vectors fixed")
    ap.add_argument("--steps", type=positive_int, default=1500, help="training steps")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--out", default="out/language", help="folder for the classifier and its report")
    ap.add_argument(
        "--save",
        default=None,
        help="write the checkpoint here (the grammar encoder: sdv_language/checkpoints/instruction_encoder_grammar.pt)",
    )
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        model, vocab, info = train(a.vectors, a.freeze, a.steps, seed=a.seed)
    except (ValueError, ImportError) as exc:
        print(f"sdv-train-instruction-classifier: {exc}")
        return 2
    res = evaluate(model, vocab)
    os.makedirs(a.out, exist_ok=True)
    means = cosine_picture(model, vocab, os.path.join(a.out, f"cosine_{a.vectors.split(':')[0]}.png"))
    info.update({k: v for k, v in res.items() if not k.startswith("_")})
    info["cosine_means"] = means.round(3).tolist()
    print(json.dumps(info, indent=1))
    if a.save:
        os.makedirs(os.path.dirname(a.save) or ".", exist_ok=True)
        enc_mod.save(
            a.save,
            model.encoder,
            vocab,
            {
                "head": {k: v.tolist() for k, v in model.head.state_dict().items()},
                "training": info,
                "command": "sdv-train-instruction-classifier " + " ".join(__import__("sys").argv[1:] if argv is None else argv),
            },
        )
        print(f"saved {a.save}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
