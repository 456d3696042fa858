"""sdv-pretrain-modelv1-nlp: pre-train ModelV1's NLP block to classify instructions.

Thesis 4.3: the transformer's off-the-shelf sentence embeddings put "turn left" and
"turn right" close together (here: cosine 0.97 with all-MiniLM-L6-v2), so it is first
trained on the instructions alone to classify STRAIGHT / LEFT / RIGHT, then frozen for
the driving training. Generated single-decision instructions of the training phrasing
(sdv_language.text_dataset); MiniLM's last layer, a 512-d projection and a linear head
are trained. Prints accuracy on fresh training-phrasing and held-out-wording
instructions and the mean cosine similarity within and across commands.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch

from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.network.modelv1 import NLP_CLASSES, NLP_FORMAT, SentenceEncoder


def _labelled(n: int, split: str, seed: int, heldout_only: bool = False):
    from sdv_language.text_dataset import sample_instructions

    ins = sample_instructions(n, split, seed, heldout_only=heldout_only)
    return [i.text for i in ins], torch.tensor(
        [NLP_CLASSES.index(i.commands[0].name if hasattr(i.commands[0], "name") else i.commands[0]) for i in ins]
    )


@torch.no_grad()
def evaluate(enc: SentenceEncoder, n: int = 600, seed: int = 1) -> dict:
    enc.eval()
    out = {}
    for name, split, held in (("train_phrasing", "train", False), ("heldout_wording", "heldout", True)):
        texts, y = _labelled(n, split, seed, held)
        e = torch.cat([enc(texts[i : i + 100]) for i in range(0, n, 100)])
        out[f"{name}_acc"] = round(float((enc.head(e).argmax(1) == y).float().mean()), 4)
        if name == "train_phrasing":
            z = torch.nn.functional.normalize(e, dim=1)
            sim = z @ z.T
            same = (y[:, None] == y[None, :]) & ~torch.eye(len(y), dtype=torch.bool)
            lr = (y[:, None] == 0) & (y[None, :] == 1)
            out["cosine_same_command"] = round(float(sim[same].mean()), 3)
            out["cosine_left_right"] = round(float(sim[lr].mean()), 3)
    return out


def pretrain(
    steps: int = 400, batch: int = 32, lr: float = 3e-4, seed: int = 0, progress: bool = True
) -> tuple[SentenceEncoder, dict]:
    torch.manual_seed(seed)
    enc = SentenceEncoder()
    texts, y = _labelled(steps * batch, "train", seed)
    opt = torch.optim.AdamW([p for p in enc.parameters() if p.requires_grad], lr=lr)
    t0 = time.perf_counter()
    enc.train()
    for s in range(steps):
        sl = slice(s * batch, (s + 1) * batch)
        loss = torch.nn.functional.cross_entropy(enc.head(enc(texts[sl])), y[sl])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if progress and (s + 1) % 50 == 0:
            print(
                f"step {s + 1}/{steps} loss {loss.item():.4f} ({(s + 1) * batch / (time.perf_counter() - t0):.0f} sentences/s)",
                flush=True,
            )
    info = {"steps": steps, "batch": batch, "lr": lr, "seed": seed, "wall_s": round(time.perf_counter() - t0, 1)}
    return enc, info


def save_nlp(path: str, enc: SentenceEncoder, info: dict) -> None:
    from sdv_language.minilm import package_fingerprint

    tmp = path + ".tmp"
    torch.save({"format": NLP_FORMAT, "minilm": package_fingerprint(), "state": enc.trained_state(), "info": info}, tmp)
    os.replace(tmp, path)


def load_nlp(path: str) -> tuple[SentenceEncoder, dict]:
    from sdv_control.policy.network.checkpoint import PolicyCheckpointError, load_file
    from sdv_language.minilm import package_fingerprint

    ck = load_file(path, "ModelV1 NLP block")
    if not isinstance(ck, dict) or ck.get("format") != NLP_FORMAT:
        raise PolicyCheckpointError(f"{path} is not a ModelV1 NLP block (sdv-pretrain-modelv1-nlp writes one)")
    if ck["minilm"] != package_fingerprint():
        raise PolicyCheckpointError(f"{path} was pre-trained on other MiniLM weights ({ck['minilm']})")
    enc = SentenceEncoder()
    enc.load_state_dict(ck["state"], strict=False)
    return enc.eval(), ck["info"]


@one_line_errors("sdv-pretrain-modelv1-nlp")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-pretrain-modelv1-nlp", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--steps", type=int, default=400, help="training steps")
    ap.add_argument("--batch", type=int, default=32, help="instructions per step")
    ap.add_argument("--lr", type=float, default=3e-4, help="learning rate")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    ap.add_argument("--out", default="runs/modelv1_nlp/nlp.pt", help="the pretrained text module written")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    try:
        before = evaluate(SentenceEncoder(), 300)
    except ImportError as exc:
        print(f"sdv-pretrain-modelv1-nlp: {exc}")
        return 2
    print(json.dumps({"before (untrained head)": before}))
    enc, info = pretrain(a.steps, a.batch, a.lr, a.seed)
    info["eval"] = evaluate(enc)
    info["eval_before"] = before
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    save_nlp(a.out, enc, info)
    print(json.dumps(info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
