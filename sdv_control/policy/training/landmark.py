"""sdv-train-landmark: train the landmark reader (landmark.py) on rendered junction
approaches (sdv-landmark-data).

Losses per 8x8 cell: building or not (binary cross-entropy, mixed cells left out); on
building cells, at the junction ahead or not, and each attribute (cross-entropy).
Photometric augmentation as the policy's; no geometry (the frame is the policy's frame).

Validation every `--eval-every` samples on the validation towns' shards: cell accuracy
per output, and what the runner uses, the description score of a frame: for every
description a frame could be asked about (those of the data), positive where a building
so described stands at the junction ahead with at least `MIN_PIXELS` pixels (150 at
400x176, the instruction generator's rule, scaled to the frame), negative where no
building so described is in view at all. The score is the mean of the true-positive rate and
one minus the false-positive rate on descriptions one word away from a building that
stands there (the confusions that turn a car too early), at the best of `THRESHOLDS`; that
threshold is stored in the checkpoint for the runner, and the score picks `best.pt`.
The turns head (which turns the junction ahead offers) is scored as the recall of absent
and of present sides. `last.pt` is resumable (optimiser, schedule, step).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch
from torch.nn import functional as F

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.readers.landmark import (
    ATTRIBUTES,
    TURNS,
    LandmarkConfig,
    LandmarkReader,
    description_scores,
    load,
    save,
    split_logits,
)
from sdv_control.policy.training.readers import add_training_args, train_reader

THRESHOLDS = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)  # the one that scores best is the runner's
MIN_PIXELS = 150 * (200 * 88) / (400 * 176)  # sdv_language.landmarks.MIN_PIXELS at 200x88


def losses(
    out: torch.Tensor, cells: torch.Tensor, turn_logits: torch.Tensor | None = None, turns: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """out (B, C, h, w) logits, cells (B, h, w, 6) int labels (-1: not labelled); the
    turns head's logits (B, 3) against the turns the junction offers (B, 3) 0/1."""
    parts = split_logits(out)
    c = cells.long()
    known = c[..., 0] >= 0
    L = {"building": F.binary_cross_entropy_with_logits(parts["building"][known], c[..., 0][known].float())}
    bld = c[..., 0] == 1
    if bld.any():
        L["junction"] = F.binary_cross_entropy_with_logits(parts["junction"][bld], c[..., 1][bld].float())
        for k, (name, _) in enumerate(ATTRIBUTES):
            logits = parts[name].permute(0, 2, 3, 1)[bld]
            L[name] = F.cross_entropy(logits, c[..., 2 + k][bld])
    if turn_logits is not None and turns is not None:
        L["turns"] = F.binary_cross_entropy_with_logits(turn_logits, turns.float())
    L["total"] = sum(L.values())  # type: ignore[assignment]
    return L


def frame_targets(visible: list[list[dict]], descriptions: list[str]) -> np.ndarray:
    """(N, D) 1 (the described building stands at the junction ahead, large enough to
    be named), 0 (no such building in view) or -1 (in view but small or elsewhere)."""
    idx = {d: i for i, d in enumerate(descriptions)}
    out = np.zeros((len(visible), len(descriptions)), np.int8)
    for n, vis in enumerate(visible):
        for v in vis:
            i = idx.get(v["description"])
            if i is None:
                continue
            if v["at_junction"] and v["pixels"] >= MIN_PIXELS:
                out[n, i] = 1
            elif out[n, i] != 1:
                out[n, i] = -1
    return out


def image(rgb_uint8_or_float: torch.Tensor) -> torch.Tensor:
    x = rgb_uint8_or_float.float()
    if rgb_uint8_or_float.dtype == torch.uint8:
        x = x / 255.0
    return x - 0.5


@torch.inference_mode()
def evaluate(model: LandmarkReader, data: dict[str, np.ndarray], descriptions: list[str], batch: int = 64) -> dict:
    model.eval()
    n = len(data["rgb"])
    hits = {name: [0, 0] for name in ("building", "junction", *(a for a, _ in ATTRIBUTES))}
    scores, turn_p = [], []
    for i in range(0, n, batch):
        rgb = torch.from_numpy(data["rgb"][i : i + batch]).permute(0, 3, 1, 2)
        out = model(image(rgb))
        c = torch.from_numpy(data["cells"][i : i + batch]).long()
        parts = split_logits(out)
        known, bld = c[..., 0] >= 0, c[..., 0] == 1
        pred_b = parts["building"] > 0
        hits["building"][0] += int((pred_b == (c[..., 0] == 1))[known].sum())
        hits["building"][1] += int(known.sum())
        hits["junction"][0] += int(((parts["junction"] > 0) == (c[..., 1] == 1))[bld].sum())
        hits["junction"][1] += int(bld.sum())
        for k, (name, _) in enumerate(ATTRIBUTES):
            pred = parts[name].argmax(1)
            hits[name][0] += int((pred == c[..., 2 + k])[bld].sum())
            hits[name][1] += int(bld.sum())
        scores.append(description_scores(out, descriptions).numpy())
        assert model.turn_logits is not None
        turn_p.append(torch.sigmoid(model.turn_logits).numpy())
    s = np.concatenate(scores)
    t = frame_targets([json.loads(v) for v in data["visible"]], descriptions)
    # what a person's instruction asks about is rarely a description absent from the
    # frame in every word: the confusions that send a car into a wrong turn are the
    # descriptions one word away from a building that stands there, counted apart
    near = _one_word_pairs(descriptions)
    res = {f"{k}_acc": round(h / max(1, m), 4) for k, (h, m) in hits.items()}
    res |= {"positives": int((t == 1).sum()), "negatives": int((t == 0).sum())}
    best = None
    for th in THRESHOLDS:
        tpr = float((s[t == 1] > th).mean()) if (t == 1).any() else 0.0
        fpr = float((s[t == 0] > th).mean()) if (t == 0).any() else 0.0
        fpr1 = _one_word_fpr(s, t, near, th)
        row = {"threshold": th, "tpr": round(tpr, 4), "fpr": round(fpr, 4), "fpr_one_word": round(fpr1, 4)}
        row["score"] = round((tpr + 1 - fpr1) / 2, 4)
        if best is None or row["score"] > best["score"]:
            best = row
    assert best is not None
    res |= best
    # the supervisor stops before a turn the junction lacks: how often a missing side
    # reads as missing, and a present one as present
    tp, tt = np.concatenate(turn_p), data["turns"].astype(bool)
    for k, name in enumerate(TURNS):
        res[f"{name.lower()}_absent_recall"] = round(float((tp[~tt[:, k], k] < 0.5).mean()) if (~tt[:, k]).any() else 1.0, 4)
        res[f"{name.lower()}_present_recall"] = round(float((tp[tt[:, k], k] >= 0.5).mean()) if tt[:, k].any() else 1.0, 4)
    return res


def _one_word_pairs(descriptions: list[str]) -> np.ndarray:
    words = [d.split() for d in descriptions]
    near = np.zeros((len(descriptions), len(descriptions)), bool)
    for i, a in enumerate(words):
        for j, b in enumerate(words):
            near[i, j] = len(a) == len(b) and sum(x != y for x, y in zip(a, b, strict=False)) == 1
    return near


def _one_word_fpr(s: np.ndarray, t: np.ndarray, near: np.ndarray, threshold: float) -> float:
    """False-positive rate on descriptions absent from the frame that differ in one word
    from one standing at the junction."""
    fp = total = 0
    for n in range(len(t)):
        present = np.flatnonzero(t[n] == 1)
        if not present.size:
            continue
        ask = near[present].any(0) & (t[n] == 0)
        fp += int((s[n][ask] > threshold).sum())
        total += int(ask.sum())
    return fp / max(1, total)


def _descriptions(data: dict[str, np.ndarray]) -> list[str]:
    seen = set()
    for v in data["visible"]:
        seen |= {b["description"] for b in json.loads(v)}
    return sorted(seen)


@one_line_errors("sdv-train-landmark")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-train-landmark", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", nargs="+", default=["bags/landmarks/train"], help="shard folders of training towns")
    ap.add_argument("--val-data", default="bags/landmarks/val", help="shard folder of validation towns")
    ap.add_argument("--out", default="runs/landmark", help="folder for checkpoints and the training log")
    add_training_args(ap, batch=32, samples=100_000, eval_every=25_000)
    a = ap.parse_args(argv)
    try:
        return _train(a, argv)
    except ValueError as exc:
        print(f"sdv-train-landmark: {exc}", file=sys.stderr)
        return 2


def _train(a: argparse.Namespace, argv: list[str] | None) -> int:
    from sdv_control.policy.training.landmark_data import load_shards

    torch.set_num_threads(a.threads)
    data = load_shards(a.data)
    val = load_shards([a.val_data]) if a.val_data else None
    n = len(data["rgb"])
    descriptions = _descriptions(data)
    torch.manual_seed(a.seed)
    model = LandmarkReader(LandmarkConfig(height=data["rgb"].shape[1], width=data["rgb"].shape[2]))
    info = {
        "command": "sdv-train-landmark " + " ".join(sys.argv[1:] if argv is None else argv),
        "data": a.data,
        "val_data": a.val_data,
        "train_frames": n,
        "val_frames": len(val["rgb"]) if val is not None else 0,
        "descriptions": len(descriptions),
        "batch": a.batch,
        "lr": a.lr,
        "samples": a.samples,
        "seed": a.seed,
    }

    def draw(rng: np.random.Generator) -> tuple[torch.Tensor, np.ndarray]:
        idx = np.sort(rng.choice(n, a.batch, replace=False))
        return torch.from_numpy(data["rgb"][idx]).permute(0, 3, 1, 2).float() / 255.0, idx

    def loss(m: LandmarkReader, rgb: torch.Tensor, idx: np.ndarray) -> dict[str, torch.Tensor]:
        out = m(image(rgb))
        return losses(out, torch.from_numpy(data["cells"][idx]), m.turn_logits, torch.from_numpy(data["turns"][idx]))

    return train_reader(
        a,
        model,
        info,
        draw,
        loss,
        (lambda m: evaluate(m, val, descriptions)) if val is not None else None,
        load,
        save,
        "train landmark",
        carried=lambda res: {"threshold": res.get("threshold", 0.5)},
    )


if __name__ == "__main__":
    raise SystemExit(main())
