"""sdv-train-stop: train the stop-sign reader (sdv_control.policy.readers.stop_sign) from
episode bags.

Labels: the bags' own `stop_present` (a stop sign within 25 m ahead facing the car), and
its distance, which the bags do not hold: each episode's town is regenerated from its
(family, seed) and the simulator's rule (sdv_sim.sim_env.sign_ahead) is applied to the
recorded poses, so the label is the simulator's own; the frames where it disagrees with
the recorded presence are counted and left out. Half of each batch is frames with a
sign, half without (among them speed-limit signs and the stop signs of other
approaches, which must read as absent). Photometric augmentation as the policy's.

Validation on the validation towns every `--eval-every` samples: presence accuracy,
recall per distance bin, the false-positive rate on frames without a sign, and the
distance error. Checkpoints `last.pt` (resumable) and `best.pt` (best mean of the
5-15 m recall and 1 - the false-positive rate: where the car must start braking, and
the stops it must not make).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import torch
from torch.nn import functional as F

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.readers.stop_sign import STOP_RANGE_M, StopConfig, StopSignReader, load, save
from sdv_control.policy.training.lamp import image
from sdv_control.policy.training.readers import add_training_args, bag_datasets, train_reader

BINS = ((0.0, 5.0), (5.0, 10.0), (10.0, 15.0), (15.0, 25.0))


def stop_distances(meta: dict, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Metres from the car's front to the stop sign ahead of each pose (nan: none), by the
    simulator's rule on the episode's regenerated town."""
    from sdv_sim.dynamics import VehicleParams
    from sdv_sim.sim_env import sign_ahead
    from sdv_sim.town_generator import generate_town

    town = generate_town(meta["town"]["family"], int(meta["town"]["seed"]))
    half = VehicleParams().length / 2
    out = np.full(len(x), np.nan)
    for i in range(len(x)):
        got = sign_ahead(town.signs, "stop", x[i] + math.cos(yaw[i]) * half, y[i] + math.sin(yaw[i]) * half, yaw[i])
        if got is not None:
            out[i] = got[1]
    return out


def frames_of(ds) -> dict[str, np.ndarray]:
    """(episode, frame, present, distance) of every usable frame, as flat arrays."""
    ep, fr, present, dist = [], [], [], []
    disagree = 0
    for e, episode in enumerate(ds.episodes):
        a = episode.arrays
        d = stop_distances(episode.meta, np.asarray(a["x"]), np.asarray(a["y"]), np.asarray(a["yaw"]))
        rec = np.asarray(a["stop_present"]) == 1
        ok = rec == np.isfinite(d)
        disagree += int((~ok).sum())
        ep.append(np.full(int(ok.sum()), e))
        fr.append(np.nonzero(ok)[0])
        present.append(rec[ok])
        dist.append(np.nan_to_num(d[ok], nan=0.0))
    cat = np.concatenate
    return {"ep": cat(ep), "fr": cat(fr), "present": cat(present), "dist": cat(dist), "disagree": np.asarray(disagree)}


def sampling_weights(f: dict[str, np.ndarray]) -> np.ndarray:
    w = np.zeros(len(f["ep"]))
    p = f["present"]
    if p.any():
        w[p] = 0.5 / p.sum()
    if (~p).any():
        w[~p] = 0.5 / (~p).sum()
    return w / w.sum()


def gather(ds, f: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, torch.Tensor]:
    rgb = np.stack([ds.episodes[int(f["ep"][i])].arrays["rgb"][int(f["fr"][i])] for i in idx])
    return {
        "rgb": torch.from_numpy(rgb).permute(0, 3, 1, 2),
        "present": torch.from_numpy(f["present"][idx].astype(np.float32)),
        "dist": torch.from_numpy((f["dist"][idx] / STOP_RANGE_M).astype(np.float32)),
    }


def losses(out: dict, b: dict) -> dict[str, torch.Tensor]:
    seen = b["present"] > 0.5
    zero = out["present_logit"].sum() * 0
    L = {
        "present": F.binary_cross_entropy_with_logits(out["present_logit"], b["present"]),
        "distance": F.l1_loss(out["distance"][seen], b["dist"][seen]) if seen.any() else zero,
    }
    L["total"] = L["present"] + L["distance"]
    return L


@torch.no_grad()
def evaluate(model: StopSignReader, ds, f: dict[str, np.ndarray], stride: int = 2, batch: int = 256) -> dict:
    model.eval()
    idx = np.arange(0, len(f["ep"]), stride)
    pres, dist = [], []
    for s in range(0, len(idx), batch):
        b = gather(ds, f, idx[s : s + batch])
        o = model(image(b["rgb"].float() / 255.0))
        pres.append(o["present_logit"].numpy() > 0)
        dist.append(o["distance"].numpy() * STOP_RANGE_M)
    p, d = np.concatenate(pres), np.concatenate(dist)
    truth_p, truth_d = f["present"][idx], f["dist"][idx]
    res: dict = {"frames": len(idx), "sign_frames": int(truth_p.sum()), "present_acc": round(float(np.mean(p == truth_p)), 4)}
    res["false_positive_rate"] = round(float(np.mean(p[~truth_p])), 4) if (~truth_p).any() else None
    res["recall"] = {}
    for lo, hi in BINS:
        m = truth_p & (truth_d >= lo) & (truth_d < hi)
        if m.any():
            res["recall"][f"{lo:g}-{hi:g} m"] = {"frames": int(m.sum()), "recall": round(float(np.mean(p[m])), 4)}
    res["distance_mae_m"] = round(float(np.mean(np.abs(d[truth_p] - truth_d[truth_p]))), 3) if truth_p.any() else None
    near = [v["recall"] for k, v in res["recall"].items() if k in ("5-10 m", "10-15 m")]
    fp = res["false_positive_rate"] or 0.0
    res["score"] = round(float(np.mean(near + [1.0 - fp])), 4) if near else round(1.0 - fp, 4)
    return res


@one_line_errors("sdv-train-stop")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-train-stop", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", nargs="+", default=["bags/policy"], help="training bags (train-split towns)")
    ap.add_argument("--val-data", default="bags/policy_val", help="bags of validation towns")
    ap.add_argument("--out", default="runs/stop", help="folder for checkpoints and the training log")
    ap.add_argument("--val-stride", type=int, default=2, help="validate on every n-th validation frame")
    add_training_args(ap, batch=64, samples=120_000, eval_every=40_000)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    got = bag_datasets("sdv-train-stop", a.data, a.val_data)
    if got is None:
        return 2
    ds, val = got
    f = frames_of(ds)
    if not f["present"].any():
        print(f"sdv-train-stop: no frame with a stop sign ahead in {' '.join(a.data)}")
        return 2
    fv = frames_of(val) if val is not None and val.episodes else None
    torch.manual_seed(a.seed)
    model = StopSignReader(StopConfig()).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    weights = sampling_weights(f)
    info = {
        "command": "sdv-train-stop " + " ".join(sys.argv[1:] if argv is None else argv),
        "data": a.data,
        "val_data": a.val_data,
        "train_frames": len(f["ep"]),
        "train_sign_frames": int(f["present"].sum()),
        "frames_left_out_label_disagrees": int(f["disagree"]),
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
            "train stop",
            shown=("distance",),
        )
    except ValueError as exc:
        print(f"sdv-train-stop: {exc}")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
