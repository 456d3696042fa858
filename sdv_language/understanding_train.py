"""Train the learned understanding model on the generated corpus (`understanding_corpus.py`),
choose its confidence threshold on the validation split, and write the checkpoint with its
card.

    sdv-train-understanding [--train 40000] [--val 4000] [--budget-min 40] [--out F] [--state F]

On two cores the frozen layers' token states are computed once per run (a few minutes) and
only the top layers and heads are trained. The run is resumable: every `--save-every`
steps the weights, the optimiser and the step go to `--state`, and a run started again with
the same arguments goes on from there. The threshold is the lowest confidence at which the
validation split's accepted readings are wrong at most `--max-wrong` of the time.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sdv_base.arguments import non_negative_int, positive_float, positive_int
from sdv_base.cli import HelpFormatter, one_line_errors

from .reading import ACTIONS, ATTRIBUTES, COUNTS, KINDS, MAX_STEPS, PLACES, Reading
from .understanding_corpus import corpus
from .understanding_model import DEFAULT_CHECKPOINT, SLOTS, UnderstandingModel, decode, save

IGNORE = -100


def targets(r: Reading) -> dict[str, list]:
    """The class index of every head for one reading (IGNORE where a head says nothing)."""
    t: dict[str, list] = {"kind": [KINDS.index(r.kind)]}
    for name in SLOTS:
        t[name] = [IGNORE] * MAX_STEPS
    if r.kind == "negation":
        t["action"][0] = ACTIONS.index(r.negated[0])
    if r.kind != "instruction":
        return t
    for i in range(MAX_STEPS):
        if i >= len(r.steps):
            t["action"][i] = 0  # NONE: no further step
            break
        s = r.steps[i]
        t["action"][i] = ACTIONS.index(s.action)
        t["place"][i] = PLACES.index(s.place)
        if s.place in ("junction", "side"):
            t["count"][i] = COUNTS.index(s.count)
        if s.place == "landmark" and s.landmark is not None:
            for name, vocab in ATTRIBUTES.items():
                t[name][i] = vocab.index(getattr(s.landmark, name))
    return t


def _batches(n: int, size: int, rng: np.random.Generator):
    order = rng.permutation(n)
    for k in range(0, n, size):
        yield order[k : k + size]


def _pad(states: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    T = max(s.shape[0] for s in states)
    x = torch.zeros(len(states), T, states[0].shape[1])
    mask = torch.zeros(len(states), T)
    for i, s in enumerate(states):
        x[i, : s.shape[0]] = s.float()
        mask[i, : s.shape[0]] = 1.0
    return x, mask


@torch.no_grad()
def bottom_states(model: UnderstandingModel, tok, texts: list[str], log_every: int = 5000) -> list[torch.Tensor]:
    """Each text's frozen token states (fp16, unpadded), computed in length-sorted batches."""
    order = sorted(range(len(texts)), key=lambda i: len(texts[i]))
    out: list[torch.Tensor | None] = [None] * len(texts)
    t0 = time.monotonic()
    for k in range(0, len(order), 128):
        idx = order[k : k + 128]
        ids, mask = tok.batch([texts[i] for i in idx])
        x = model.bottom(ids, mask)
        for j, i in enumerate(idx):
            out[i] = x[j, : int(mask[j].sum())].half()
        if (k // 128) % max(log_every // 128, 1) == 0:
            print(f"  token states {k + len(idx)}/{len(texts)} ({time.monotonic() - t0:.0f} s)", flush=True)
    return [o for o in out if o is not None]


def loss_of(out: dict[str, torch.Tensor], tg: dict[str, torch.Tensor]) -> torch.Tensor:
    ce = nn.functional.cross_entropy
    total = ce(out["kind"], tg["kind"][:, 0])
    for name in SLOTS:
        y = tg[name].reshape(-1)
        if (y != IGNORE).any():
            total = total + ce(out[name].reshape(-1, out[name].shape[-1]), y, ignore_index=IGNORE)
    return total


def _stack(ts: list[dict[str, list]]) -> dict[str, torch.Tensor]:
    return {k: torch.tensor([t[k] for t in ts]) for k in ts[0]}


@torch.no_grad()
def read_states(model: UnderstandingModel, states: list[torch.Tensor]) -> list[Reading]:
    model.eval()
    out = []
    for k in range(0, len(states), 256):
        x, mask = _pad(states[k : k + 256])
        logits = model.top(x, mask)
        out += [decode({n: v[i] for n, v in logits.items()}) for i in range(x.shape[0])]
    model.train()
    return out


def same(a: Reading, b: Reading) -> bool:
    return a.kind == b.kind and a.steps == b.steps and a.negated == b.negated


def choose_threshold(readings: list[Reading], truth: list[Reading], max_wrong: float) -> tuple[float, dict]:
    """The lowest confidence threshold whose accepted readings are wrong at most max_wrong of the time."""
    pairs = sorted(((r.confidence, same(r, t)) for r, t in zip(readings, truth, strict=True)), reverse=True)
    best, wrong, accepted = 1.0, 0, 0
    for conf, ok in pairs:
        accepted += 1
        wrong += int(not ok)
        if wrong / accepted <= max_wrong:
            best = conf
    acc = [ok for c, ok in pairs if c >= best]
    return best, {
        "threshold": round(best, 4),
        "accepted": round(len(acc) / len(pairs), 4),
        "wrong_among_accepted": round(1 - sum(acc) / max(len(acc), 1), 4),
        "right_overall": round(sum(ok for _, ok in pairs) / len(pairs), 4),
    }


@one_line_errors("sdv-train-understanding")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-train-understanding", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--train", type=positive_int, default=40000, help="generated training sentences")
    ap.add_argument("--val", type=positive_int, default=4000, help="generated validation sentences (the threshold's)")
    ap.add_argument("--seed", type=non_negative_int, default=0, help="random seed (corpus and initialisation)")
    ap.add_argument("--budget-min", type=positive_float, default=40.0, help="training time budget (minutes)")
    ap.add_argument("--epochs", type=positive_int, default=8, help="passes over the corpus at most")
    ap.add_argument("--batch", type=positive_int, default=64, help="sentences per step")
    ap.add_argument("--lr", type=positive_float, default=2e-4, help="learning rate")
    ap.add_argument(
        "--max-wrong", type=positive_float, default=0.002, help="wrong share allowed among accepted validation readings"
    )
    ap.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    ap.add_argument("--out", default=str(DEFAULT_CHECKPOINT), help="the checkpoint written (default: the shipped one)")
    ap.add_argument("--state", default="out/understanding/state.pt", help="resumable training state")
    ap.add_argument("--save-every", type=positive_int, default=200, help="steps between resumable saves")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    from .minilm import load_pretrained

    t_start = time.monotonic()
    enc, tok = load_pretrained()
    model = UnderstandingModel()
    model.encoder.load_state_dict(enc.state_dict())
    train = corpus(a.train, "train", a.seed)
    val = corpus(a.val, "val", a.seed)
    print(
        f"corpus: {len(train)} training, {len(val)} validation sentences ({sum(h for *_, h in val)} with held-out wording)",
        flush=True,
    )
    xs = bottom_states(model, tok, [t for t, _, _ in train])
    vs = bottom_states(model, tok, [t for t, _, _ in val])
    tg = [targets(r) for _, r, _ in train]
    for p in model.encoder.parameters():
        p.requires_grad_(False)
    for layer in model.encoder.layers[-2:]:
        for p in layer.parameters():
            p.requires_grad_(True)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=0.01)
    steps_per_epoch = math.ceil(len(xs) / a.batch)
    total = steps_per_epoch * a.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / 200) * 0.5 * (1 + math.cos(math.pi * min(s / total, 1.0)))
    )
    step, log = 0, []
    state = Path(a.state)
    if state.exists():
        ck = torch.load(state, map_location="cpu", weights_only=False)
        if ck.get("args") == {k: v for k, v in vars(a).items() if k not in ("budget_min", "threads", "state", "out")}:
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["opt"])
            sched.load_state_dict(ck["sched"])
            step, log = ck["step"], ck["log"]
            print(f"resumed at step {step}/{total}", flush=True)
        else:
            print(f"{state} is another run's state (other arguments): starting afresh", flush=True)
    model.train()
    deadline = time.monotonic() + a.budget_min * 60
    t0, running = time.monotonic(), []
    while step < total and time.monotonic() < deadline:
        rng = np.random.default_rng([a.seed, step // steps_per_epoch])
        batches = list(_batches(len(xs), a.batch, rng))
        for b in batches[step % steps_per_epoch :]:
            x, mask = _pad([xs[i] for i in b])
            loss = loss_of(model.top(x, mask), _stack([tg[i] for i in b]))
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            sched.step()
            step += 1
            running.append(loss.item())
            if step % 100 == 0:
                print(
                    f"step {step}/{total} epoch {step / steps_per_epoch:.2f} loss {np.mean(running):.4f} "
                    f"({(time.monotonic() - t0) / 60:.1f} min)",
                    flush=True,
                )
                running = []
            if step % a.save_every == 0 or step == total:
                state.parent.mkdir(parents=True, exist_ok=True)
                args = {k: v for k, v in vars(a).items() if k not in ("budget_min", "threads", "state", "out")}
                torch.save(
                    {
                        "model": model.state_dict(),
                        "opt": opt.state_dict(),
                        "sched": sched.state_dict(),
                        "step": step,
                        "log": log,
                        "args": args,
                    },
                    state,
                )
            if step % steps_per_epoch == 0 or time.monotonic() >= deadline:
                break
        readings = read_states(model, vs)
        right = np.mean([same(r, t) for r, (_, t, _) in zip(readings, val, strict=True)])
        log.append({"step": step, "val_right": round(float(right), 4)})
        print(f"validation after step {step}: {right:.4f} read right", flush=True)
    readings = read_states(model, vs)
    threshold, figures = choose_threshold(readings, [t for _, t, _ in val], a.max_wrong)
    print(f"threshold on the validation split: {json.dumps(figures)}", flush=True)
    card = {
        "command": "sdv-train-understanding " + " ".join(argv if argv is not None else sys.argv[1:]),
        "corpus": {"train": a.train, "val": a.val, "seed": a.seed},
        "steps": step,
        "epochs": round(step / steps_per_epoch, 2),
        "complete": step >= total,
        "validation": figures,
        "log": log,
        "minutes": round((time.monotonic() - t_start) / 60, 1),
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    save(a.out, model, threshold, card)
    print(f"wrote {a.out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
