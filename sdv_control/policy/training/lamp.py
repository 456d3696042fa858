"""sdv-train-lamp: train the lamp reader (sdv_control.policy.readers.lamp) from episode bags.

Labels are the bags' own: `tl_present` (a governing light within 25 m), `tl_state` and
`tl_distance`. Half of each batch is lit frames (red, yellow and green drawn in equal
shares: yellow is a few percent of the frames and the one that must not read as green),
half frames without a governing light in range (among them the lights of other approaches
and the ones beyond 25 m, which must read as absent). Photometric augmentation as the
policy's; no geometry.

Validation on the validation towns every `--eval-every` samples: presence accuracy, and
state accuracy per distance to the stop line beside the share of red (what "always red"
scores), the same bins as `python -m sdv_bench.light_visibility`. Checkpoints `last.pt`
(resumable: optimiser, schedule, step) and `best.pt` (best mean state accuracy over the
8-25 m bins, where braking must start).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch
from torch.nn import functional as F

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.readers.lamp import LIGHT_RANGE_M, LampConfig, LampReader, load, save
from sdv_control.policy.training.readers import add_training_args, bag_datasets, train_reader

BINS = ((0.0, 3.0), (3.0, 8.0), (8.0, 15.0), (15.0, 25.0))


def _frames(ds) -> dict[str, np.ndarray]:
    """(episode, frame) of every frame, with its light labels, as flat arrays."""
    ep, fr, present, state, dist = [], [], [], [], []
    for e, episode in enumerate(ds.episodes):
        a = episode.arrays
        ep.append(np.full(episode.n, e))
        fr.append(np.arange(episode.n))
        present.append(np.asarray(a["tl_present"]))
        state.append(np.asarray(a["tl_state"]))
        dist.append(np.asarray(a["tl_distance"]))
    cat = np.concatenate
    return {"ep": cat(ep), "fr": cat(fr), "present": cat(present) == 1, "state": cat(state), "dist": cat(dist)}


def sampling_weights(f: dict[str, np.ndarray]) -> np.ndarray:
    w = np.zeros(len(f["ep"]))
    lit = f["present"]
    states = [s for s in (1, 2, 3) if (lit & (f["state"] == s)).any()]
    for s in states:
        m = lit & (f["state"] == s)
        w[m] = 0.5 / len(states) / m.sum()
    if (~lit).any():
        w[~lit] = 0.5 / (~lit).sum()
    return w / w.sum()


def gather(ds, f: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, torch.Tensor]:
    rgb = np.stack([ds.episodes[int(f["ep"][i])].arrays["rgb"][int(f["fr"][i])] for i in idx])
    return {
        "rgb": torch.from_numpy(rgb).permute(0, 3, 1, 2),
        "present": torch.from_numpy(f["present"][idx].astype(np.float32)),
        "state": torch.from_numpy(np.clip(f["state"][idx].astype(np.int64) - 1, 0, 2)),
        "dist": torch.from_numpy((f["dist"][idx] / LIGHT_RANGE_M).astype(np.float32)),
    }


def image(rgb: torch.Tensor) -> torch.Tensor:
    """RGB (B, 3, H, W) float in [0, 1] -> the policy image tensor's RGB planes."""
    return (rgb - 0.5).contiguous(memory_format=torch.channels_last)


def losses(out: dict, b: dict) -> dict[str, torch.Tensor]:
    lit = b["present"] > 0.5
    zero = out["present_logit"].sum() * 0
    L = {
        "present": F.binary_cross_entropy_with_logits(out["present_logit"], b["present"]),
        "state": F.cross_entropy(out["state_logits"][lit], b["state"][lit]) if lit.any() else zero,
        "distance": F.l1_loss(out["distance"][lit], b["dist"][lit]) if lit.any() else zero,
    }
    L["total"] = L["present"] + L["state"] + 0.5 * L["distance"]
    return L


@torch.no_grad()
def evaluate(model: LampReader, ds, f: dict[str, np.ndarray], stride: int = 2, batch: int = 256) -> dict:
    """Presence accuracy on every `stride`-th frame, state accuracy per distance bin on the
    lit ones (with the share of red, what "always red" would score) and the distance error."""
    model.eval()
    idx = np.arange(0, len(f["ep"]), stride)
    pres, state, dist = [], [], []
    for s in range(0, len(idx), batch):
        b = gather(ds, f, idx[s : s + batch])
        o = model(image(b["rgb"].float() / 255.0))
        pres.append(o["present_logit"].numpy() > 0)
        state.append(o["state_logits"].argmax(1).numpy())
        dist.append(o["distance"].numpy() * LIGHT_RANGE_M)
    p, st, d = np.concatenate(pres), np.concatenate(state), np.concatenate(dist)
    truth_p, truth_s, truth_d = f["present"][idx], np.clip(f["state"][idx] - 1, 0, 2), f["dist"][idx]
    res: dict = {"frames": len(idx), "present_acc": round(float(np.mean(p == truth_p)), 4), "bins": {}}
    lit = truth_p
    for lo, hi in BINS:
        m = lit & (truth_d >= lo) & (truth_d < hi)
        if m.any():
            res["bins"][f"{lo:g}-{hi:g} m"] = {
                "frames": int(m.sum()),
                "state_acc": round(float(np.mean(st[m] == truth_s[m])), 4),
                "share_red": round(float(np.mean(truth_s[m] == 0)), 4),
                "present_acc": round(float(np.mean(p[m])), 4),
            }
    res["state_acc"] = round(float(np.mean(st[lit] == truth_s[lit])), 4) if lit.any() else None
    res["distance_mae_m"] = round(float(np.mean(np.abs(d[lit] - truth_d[lit]))), 3) if lit.any() else None
    far = [v["state_acc"] for k, v in res["bins"].items() if k in ("8-15 m", "15-25 m")]
    res["score"] = round(float(np.mean(far)), 4) if far else res["state_acc"]
    return res


@one_line_errors("sdv-train-lamp")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-train-lamp", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", nargs="+", default=["bags/policy"], help="training bags (train-split towns)")
    ap.add_argument("--val-data", default="bags/policy_val", help="bags of validation towns")
    ap.add_argument("--out", default="runs/lamp", help="folder for checkpoints and the training log")
    ap.add_argument("--val-stride", type=int, default=2, help="validate on every n-th validation frame")
    add_training_args(ap, batch=64, samples=150_000, eval_every=50_000)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    got = bag_datasets("sdv-train-lamp", a.data, a.val_data)
    if got is None:
        return 2
    ds, val = got
    f = _frames(ds)
    if not f["present"].any():
        print(f"sdv-train-lamp: no frame with a governing light in {' '.join(a.data)}")
        return 2
    fv = _frames(val) if val is not None and val.episodes else None
    torch.manual_seed(a.seed)
    model = LampReader(LampConfig()).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    weights = sampling_weights(f)
    info = {
        "command": "sdv-train-lamp " + " ".join(sys.argv[1:] if argv is None else argv),
        "data": a.data,
        "val_data": a.val_data,
        "train_frames": len(f["ep"]),
        "train_lit_frames": int(f["present"].sum()),
        "train_episodes": len(ds.episodes),
        "batch": a.batch,
        "lr": a.lr,
        "samples": a.samples,
        "seed": a.seed,
    }

    def draw(rng: np.random.Generator) -> tuple[torch.Tensor, dict]:
        b = gather(ds, f, rng.choice(len(weights), a.batch, p=weights))
        return b["rgb"].float() / 255.0, b

    try:
        return train_reader(
            a,
            model,
            info,
            draw,
            lambda m, rgb, b: losses(m(image(rgb)), b),
            (lambda m: evaluate(m, val, fv, a.val_stride)) if fv is not None else None,
            load,
            save,
            "train lamp",
            shown=("state",),
        )
    except ValueError as exc:
        print(f"sdv-train-lamp: {exc}")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
