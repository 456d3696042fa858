"""sdv-distill-instruction-encoder: the encoder trained on the widened language, in the
embedding space the policies were trained in.

Every policy checkpoint was trained on the shipped encoder's embeddings, and refuses an
embedding from another encoder (`encoder.identity`). Retraining the encoder on wider
language would mean retraining every policy. Instead the widened encoder (the *student*)
is trained to put each widened instruction where the shipped encoder (the *teacher*)
puts its canonical form: "um, could you turn to the left at the light, thanks" where
"turn left at the light" lies; "do not turn left at the light, turn right" where "turn
right at the light" lies (`widening.py` says each instruction both ways).

The student starts as a copy of the teacher: the same GRU and projection, the teacher's
word vectors for its words, and MiniLM input word-piece vectors (frozen, scaled as the
teacher's are) for the words only the widened language uses. Loss: the mean squared
distance to the teacher's embedding of the canonical text, plus the cross entropy of the
teacher's LEFT/RIGHT/STRAIGHT head (frozen) against the head's decision on that
embedding. Two in eight training instructions are canonical (of the training phrasing
only: the held-out phrasing stays held out), so the student keeps the teacher's
embeddings of the thesis's wording. Pulling the weights towards the teacher's (L2-SP,
0.01 and 0.1) was tried and is not kept: it held the GRU where the new words could not
be fitted without breaking the held-out phrasing (mean cosine 0.90 and 0.92, against
0.98 without).

It is saved only if it stays in the teacher's space on instructions it was not trained
on (fresh canonical instructions of the training and the held-out phrasing, 30%
two-step): mean and 5th-percentile cosine to the teacher and agreement of the head's
decision at least FIDELITY's. The checkpoint then carries `embedding_space` = the
teacher's identity, which is what `encoder.identity` announces for it, so the shipped
policies take its embeddings.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch
from torch import nn

from sdv_base.arguments import non_negative_int, positive_float, positive_int
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_sim.commands import DECISIONS

from . import encoder as enc_mod
from .encoder import EncoderConfig, InstructionEncoder, batch_ids
from .text_dataset import sample_instructions
from .tokenizer import Vocabulary, normalize, tokenize
from .widening import CLASSES, WideInstruction, sample_widened, widened_words

LABELS = {c: i for i, c in enumerate(DECISIONS)}
# Staying in the teacher's space, per canonical phrasing: (mean cosine, 5th percentile,
# agreement of the decision). The training phrasing is what the policies were trained
# on: held tight. On the held-out phrasing the teacher's embedding is no truth either
# (it never saw those words in training), so only the decision must stay and the
# embedding stay close.
FIDELITY = {"train_phrasing": (0.99, 0.97, 0.995), "heldout_phrasing": (0.97, 0.85, 0.995)}
MSE_WEIGHT = 10.0
# Two in eight training instructions canonical: the teacher's embeddings kept.
TRAIN_CLASSES = ("canonical",) + CLASSES
GRAMMAR_CHECKPOINT = os.path.join(os.path.dirname(__file__), "checkpoints", "instruction_encoder_grammar.pt")


def student_vocab(teacher: Vocabulary) -> Vocabulary:
    """The teacher's words in their places, then the widened language's new words."""
    new = sorted(widened_words() - set(teacher.words))
    return Vocabulary(list(teacher.words) + new)


def student_from(teacher: InstructionEncoder, tvocab: Vocabulary, svocab: Vocabulary) -> InstructionEncoder:
    """A copy of the teacher with rows for the new words (MiniLM, scaled like the
    teacher's rows), its vectors frozen."""
    from .word_vectors import minilm_vectors

    cfg = EncoderConfig(**{**teacher.cfg.__dict__, "vocab_size": len(svocab), "freeze_vectors": True})
    vec = np.zeros((len(svocab), cfg.word_dim), np.float32)
    old = teacher.embed.weight.detach().numpy()
    vec[: len(tvocab)] = old
    if len(svocab) > len(tvocab):
        fresh, _ = minilm_vectors(svocab)
        common = slice(2, len(tvocab))
        scale = np.linalg.norm(old[common], axis=1).mean() / np.linalg.norm(fresh[common], axis=1).mean()
        vec[len(tvocab) :] = fresh[len(tvocab) :] * scale
    student = InstructionEncoder(cfg, vec)
    state = {k: v for k, v in teacher.state_dict().items() if not k.startswith("embed.")}
    student.load_state_dict(state, strict=False)
    return student


def _ids(texts: list[str], vocab: Vocabulary) -> tuple[torch.Tensor, torch.Tensor]:
    return batch_ids([tokenize(normalize(t)) for t in texts], vocab)


@torch.no_grad()
def embed_all(encoder: InstructionEncoder, vocab: Vocabulary, texts: list[str], chunk: int = 512) -> torch.Tensor:
    encoder.eval()
    out = [encoder(*_ids(texts[i : i + chunk], vocab)) for i in range(0, len(texts), chunk)]
    return torch.cat(out) if out else torch.zeros(0, encoder.cfg.out_dim)


def head_from(teacher_extra: dict) -> nn.Linear:
    h = teacher_extra.get("head")
    if not h:
        raise ValueError("the teacher checkpoint has no LEFT/RIGHT/STRAIGHT head")
    w = torch.tensor(h["weight"])
    head = nn.Linear(w.shape[1], w.shape[0])
    head.load_state_dict({"weight": w, "bias": torch.tensor(h["bias"])})
    head.requires_grad_(False)
    return head


def train(
    teacher_path: str,
    steps: int = 3000,
    batch: int = 64,
    seed: int = 0,
    lr: float = 1e-3,
    n_train: int = 40000,
    log=print,
) -> tuple[InstructionEncoder, Vocabulary, dict, tuple[InstructionEncoder, Vocabulary, dict]]:
    torch.manual_seed(seed)
    teacher, tvocab, textra = enc_mod.load(teacher_path)
    head = head_from(textra)
    svocab = student_vocab(tvocab)
    student = student_from(teacher, tvocab, svocab)
    data = sample_widened(n_train, "train", seed, classes=TRAIN_CLASSES)
    ids, lengths = _ids([w.text for w in data], svocab)
    target = embed_all(teacher, tvocab, [w.canonical for w in data])
    with torch.no_grad():
        y = head(target).argmax(1)  # the teacher's decision, not the label: a two-step embedding is its own
    opt = torch.optim.Adam([p for p in student.parameters() if p.requires_grad], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=lr * 0.02)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        student.train()
        k = torch.from_numpy(rng.integers(0, len(y), batch))
        e = student(ids[k], lengths[k])
        mse = nn.functional.mse_loss(e, target[k])
        ce = nn.functional.cross_entropy(head(e), y[k])
        loss = MSE_WEIGHT * mse + ce
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 250 == 0 or step == steps:
            ms = (time.perf_counter() - t0) / step * 1e3
            log(f"step {step}/{steps} mse {mse.item():.5f} ce {ce.item():.4f} ({ms:.1f} ms/step)")
    student.eval()
    info = {
        "teacher": os.path.basename(teacher_path),
        "teacher_identity": enc_mod.identity(teacher, tvocab),
        "steps": steps,
        "batch": batch,
        "lr": lr,
        "seed": seed,
        "train_instructions": n_train,
        "new_words": svocab.words[len(tvocab) :],
        "train_seconds": round(time.perf_counter() - t0, 1),
    }
    return student, svocab, info, (teacher, tvocab, textra)


@torch.no_grad()
def compare(
    student: InstructionEncoder,
    svocab: Vocabulary,
    teacher: InstructionEncoder,
    tvocab: Vocabulary,
    head: nn.Linear,
    items: list[WideInstruction],
) -> dict:
    """Per encoder: the head's decision accuracy on single-decision instructions (the
    head was trained on those only), the mean and 5th-percentile cosine of its embedding
    of the said text to the teacher's embedding of the canonical text, and the agreement
    of the head's decision with the teacher's on the canonical text (single-decision too:
    a two-step embedding lies between two directions, where a tiny move flips the head)."""
    target = embed_all(teacher, tvocab, [w.canonical for w in items])
    y = torch.tensor([LABELS[w.commands[0]] for w in items])
    single = torch.tensor([len(w.commands) == 1 for w in items])
    t_pred = head(target).argmax(1)
    out: dict = {"n": len(items), "single": int(single.sum())}
    for name, enc, voc in (("teacher", teacher, tvocab), ("student", student, svocab)):
        e = embed_all(enc, voc, [w.text for w in items])
        cos = nn.functional.cosine_similarity(e, target)
        pred = head(e).argmax(1)
        out[name] = {
            "acc": round(float((pred == y)[single].float().mean()), 4) if bool(single.any()) else float("nan"),
            "cos_mean": round(float(cos.mean()), 4),
            "cos_p5": round(float(torch.quantile(cos, 0.05)), 4),
            "agree": round(float((pred == t_pred)[single].float().mean()), 4) if bool(single.any()) else float("nan"),
        }
        gate, texts = gate_answers(items, voc)
        # what the policy receives: the embedding of the text the gate let through
        passed = [(k, t) for k, t in enumerate(texts) if t is not None]
        if passed:
            ke = torch.tensor([k for k, _ in passed])
            e = embed_all(enc, voc, [t for _, t in passed])
            cos = nn.functional.cosine_similarity(e, target[ke])
            ok = (head(e).argmax(1) == y[ke])[single[ke]]
            gate["through"] = {
                "acc": round(float(ok.float().mean()), 4) if len(ok) else float("nan"),
                "cos_mean": round(float(cos.mean()), 4),
                "cos_p5": round(float(torch.quantile(cos, 0.05)), 4),
            }
        out[name]["gate"] = gate
    return out


def gate_answers(items: list[WideInstruction], vocab: Vocabulary) -> tuple[dict, list[str | None]]:
    """The understanding gate's answers with this vocabulary, as the node gives them:
    right (understood, the decisions meant), refused (asked again), wrong (other
    decisions); and the text it passes to the encoder (None where refused)."""
    from .understanding import understand

    n = {"right": 0, "refused": 0, "wrong": 0}
    texts: list[str | None] = []
    for w in items:
        u = understand(w.text, vocab)
        n["refused" if not u.understood else "right" if u.decisions == [c.name for c in w.commands] else "wrong"] += 1
        texts.append(u.text if u.understood else None)
    return {k: round(v / max(1, len(items)), 4) for k, v in n.items()}, texts


def evaluate(student, svocab, teacher, tvocab, head, n: int = 1400, seed: int = 1) -> dict:
    """Canonical fidelity (fresh instructions of the training and the held-out phrasing)
    and, per widening class, the training and the held-out variants."""
    from .widening import WideInstruction as W

    res: dict = {"fidelity": {}, "classes": {}}
    for split in ("train", "heldout"):
        ins = sample_instructions(n, split, seed + 3000, two_step=0.3)
        items = [W(i.text, i.text, i.commands, "canonical", "canonical", i.heldout_wording) for i in ins]
        res["fidelity"][f"{split}_phrasing"] = compare(student, svocab, teacher, tvocab, head, items)
    for split in ("train", "heldout"):
        items = sample_widened(n * (len(CLASSES) - 1), split, seed + 10, classes=CLASSES[1:])
        for cls in CLASSES[1:]:
            sel = [w for w in items if w.cls == cls]
            res["classes"].setdefault(cls, {})[split] = compare(student, svocab, teacher, tvocab, head, sel)
        res.setdefault("all", {})[split] = compare(student, svocab, teacher, tvocab, head, items)
    return res


def check_fidelity(res: dict) -> str | None:
    """Why the student left the teacher's space (None when it stayed)."""
    for name, (mean, p5, agree) in FIDELITY.items():
        s = res["fidelity"][name]["student"]
        if s["cos_mean"] < mean or s["cos_p5"] < p5 or s["agree"] < agree:
            return (
                f"on canonical {name.replace('_', ' ')} the student's mean cosine to the teacher is {s['cos_mean']} "
                f"(at least {mean}), 5th percentile {s['cos_p5']} (at least {p5}), "
                f"agreement {s['agree']} (at least {agree}): not saved"
            )
    return None


@one_line_errors("sdv-distill-instruction-encoder")
def main(argv: list[str] | None = None) -> int:
    from .classifier import DEFAULT_CHECKPOINT

    ap = argparse.ArgumentParser(prog="sdv-distill-instruction-encoder", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--teacher", default=DEFAULT_CHECKPOINT, help="the encoder whose embedding space is kept")
    ap.add_argument("--steps", type=positive_int, default=3000, help="training steps")
    ap.add_argument("--instructions", type=positive_int, default=40000, help="widened training instructions generated")
    ap.add_argument("--seed", type=non_negative_int, default=0, help="random seed")
    ap.add_argument("--lr", type=positive_float, default=1e-3, help="learning rate")
    ap.add_argument("--eval", type=positive_int, default=1400, help="instructions per evaluation set")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--save", default=None, help="write the student here when it stays in the teacher's space")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        student, svocab, info, (teacher, tvocab, textra) = train(a.teacher, a.steps, seed=a.seed, lr=a.lr, n_train=a.instructions)
    except (ValueError, ImportError) as exc:  # a file that is no encoder, one without a head, no MiniLM package
        print(f"sdv-distill-instruction-encoder: {exc}")
        return 2
    res = evaluate(student, svocab, teacher, tvocab, head_from(textra), n=a.eval)
    info["figures"] = res
    print(json.dumps(info, indent=1))
    if a.json:
        os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(info, f, indent=1)
    if a.save:
        why = check_fidelity(res)
        if why:
            print(f"sdv-distill-instruction-encoder: {why}")
            return 1
        os.makedirs(os.path.dirname(a.save) or ".", exist_ok=True)
        enc_mod.save(
            a.save,
            student,
            svocab,
            {
                "head": textra["head"],
                "embedding_space": info["teacher_identity"],
                "distillation": info,
                "command": "sdv-distill-instruction-encoder " + " ".join(sys.argv[1:] if argv is None else argv),
            },
        )
        print(f"saved {a.save} (embedding space {info['teacher_identity']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
