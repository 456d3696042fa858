"""sdv-train-segmenter: train the UNet on the segmentation recorded in episode bags.

Progress shows loss and samples/s; every epoch ends with validation mIoU and a
checkpoint (`<out>/last.pt`, and `<out>/best.pt` by validation mIoU); `--resume`
continues from last.pt (weights, optimiser, epoch, RNG). `--init` starts from another
checkpoint's weights (fine-tuning). The loss is cross-entropy plus Lovász-softmax by
default (see `losses`). After the last epoch the per-class logit offsets of best.pt are
fitted on the validation frames (`calibration.calibrate_bias`) and stored in it. Seeds make
runs repeatable on the same machine and thread count.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import numpy as np
import torch

from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors

from .augment import augment
from .calibration import calibrate_bias
from .checkpoint import CheckpointError, load, save
from .classes import CLASS_NAMES, NUM_CLASSES, SIM_TO_SEG
from .losses import segmentation_loss
from .metrics import confusion, iou
from .unet import UNet

LUT = torch.from_numpy(SIM_TO_SEG.astype(np.int64))


def frames_of(ds: Any, stride: int = 1) -> np.ndarray:
    return np.arange(0, len(ds), stride)


def batch_of(ds: Any, idx: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """RGB float (B,3,H,W) and merged class ids (B,H,W), read straight from the cache arrays."""
    rgbs, sems = [], []
    for i in idx:
        ep, k = ds.locate(int(i))
        rgbs.append(np.asarray(ep.arrays["rgb"][k]))
        sems.append(np.asarray(ep.arrays["semantic"][k]))
    rgb = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2).float() / 255.0
    sem = LUT[torch.from_numpy(np.stack(sems).astype(np.int64))]
    return rgb, sem


@torch.no_grad()
def evaluate(model: UNet, ds: Any, idx: np.ndarray, batch: int = 64) -> np.ndarray:
    model.eval()
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for k in range(0, len(idx), batch):
        rgb, sem = batch_of(ds, idx[k : k + batch])
        conf += confusion(model(rgb).argmax(1), sem, NUM_CLASSES)
    return conf


def class_weights(ds: Any, idx: np.ndarray) -> torch.Tensor:
    counts = np.zeros(NUM_CLASSES)
    for i in idx[:: max(1, len(idx) // 400)]:
        ep, k = ds.locate(int(i))
        counts += np.bincount(SIM_TO_SEG[np.asarray(ep.arrays["semantic"][k])].ravel(), minlength=NUM_CLASSES)
    freq = counts / counts.sum()
    w = 1.0 / np.sqrt(freq + 1e-4)
    return torch.tensor(w / w.mean(), dtype=torch.float32)


@one_line_errors("sdv-train-segmenter")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-train-segmenter", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", required=True, help="folder of training episode bags")
    ap.add_argument("--families", nargs="*", default=None, help="only episodes of these town families (default: all)")
    ap.add_argument("--val-data", help="folder of validation bags (default: every 10th training episode)")
    ap.add_argument("--out", default="out/segmenter", help="folder for checkpoints and the training log")
    ap.add_argument("--epochs", type=int, default=4, help="passes over the training frames")
    ap.add_argument("--batch", type=int, default=16, help="frames per step")
    ap.add_argument("--lr", type=float, default=3e-3, help="learning rate")
    ap.add_argument("--base", type=int, default=8, help="UNet width: channels of the first stage")
    ap.add_argument("--stride", type=int, default=1, help="use every n-th frame")
    ap.add_argument("--max-minutes", type=float, default=0.0, help="stop after this wall time (0 = no limit)")
    ap.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--loss", default="ce+lovasz", choices=("ce", "lovasz", "ce+lovasz"), help="training loss")
    ap.add_argument(
        "--class-weights",
        default="none",
        choices=("none", "sqrt"),
        help="cross-entropy class weights: none, or inverse square root of pixel frequency",
    )
    ap.add_argument("--init", help="start from this segmenter checkpoint's weights (its base wins over --base)")
    ap.add_argument("--no-calibrate", action="store_true", help="skip fitting logit offsets on validation frames")
    ap.add_argument("--resume", action="store_true", help="go on from the last checkpoint in --out")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    from tqdm import tqdm

    from sdv_data.dataset import BagDataset
    from sdv_data.distributed import Dist

    # Under torchrun: data-parallel (DDP, gloo on CPU / NCCL on GPU), --batch the global
    # batch, rank 0 alone builds missing bag caches, validates, prints and checkpoints.
    dist = Dist.from_env()
    if dist.enabled and a.batch % dist.world:
        print(f"sdv-train-segmenter: --batch {a.batch} is not divisible by the {dist.world} processes")
        return 2
    dist.init()
    try:
        return _train(a, argv, dist, tqdm, BagDataset)
    finally:
        dist.close()


def _train(a: Any, argv: list[str] | None, dist: Any, tqdm: Any, BagDataset: Any) -> int:  # noqa: C901 (over the cap of 15: to split, issue 34)
    try:
        if not dist.main:
            dist.barrier()  # rank 0 builds the caches first
        ds = BagDataset(a.data, families=a.families, progress=dist.main)
        if dist.main:
            dist.barrier()
    except FileNotFoundError as exc:
        print(f"sdv-train-segmenter: {exc}")
        return 2
    if len(ds) == 0:
        print(f"sdv-train-segmenter: no readable frames in {a.data}")
        return 2
    if a.val_data:
        val_ds = BagDataset(a.val_data, families=a.families)
        train_idx = frames_of(ds, a.stride)
        val_idx = frames_of(val_ds, 5)
    else:
        val_eps = set(range(0, len(ds.episodes), 10))
        all_idx = frames_of(ds, a.stride)
        ep_of = np.searchsorted(ds.offsets, all_idx, side="right") - 1
        train_idx = all_idx[~np.isin(ep_of, list(val_eps))]
        val_idx = all_idx[np.isin(ep_of, list(val_eps))][::5]
        val_ds = ds
    if dist.main:
        os.makedirs(a.out, exist_ok=True)
    torch.manual_seed(a.seed)  # the same initial weights on every rank
    model = UNet(NUM_CLASSES, base=a.base)
    if a.init:
        try:
            model, _ = load(a.init)
        except CheckpointError as exc:
            print(f"sdv-train-segmenter: {exc}")
            return 2
        model.logit_bias.zero_()
        print(f"initialised from {a.init} (UNet{model.config})")
    # Channels-last runs the CPU convolutions about 1.5x faster in training too.
    model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    steps_per_epoch = len(train_idx) // a.batch
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=max(1, a.epochs * steps_per_epoch), pct_start=0.1)
    start_epoch, best, history = 0, -1.0, []
    last = os.path.join(a.out, "last.pt")
    rng = np.random.default_rng(a.seed)  # the same frame order on every rank; each takes its share
    g = torch.Generator().manual_seed(a.seed + 1000 * dist.rank)
    if a.resume and os.path.exists(last):
        st = torch.load(last, map_location="cpu", weights_only=True)
        model.load_state_dict(st["state_dict"])
        opt.load_state_dict(st["extra"]["optimizer"])
        sched.load_state_dict(st["extra"]["scheduler"])
        start_epoch, best, history = st["extra"]["epoch"] + 1, st["extra"]["best"], st["extra"]["history"]
        rng = np.random.default_rng(a.seed + start_epoch)
        g.manual_seed(a.seed + start_epoch + 1000 * dist.rank)
        print(f"resumed from {last} at epoch {start_epoch}")
    weights = class_weights(ds, train_idx) if a.class_weights == "sqrt" else None
    info = {
        "command": "sdv-train-segmenter " + " ".join(sys.argv[1:] if argv is None else argv),
        "data": a.data,
        "families": a.families,
        "episodes": len(ds.episodes),
        "train_frames": int(len(train_idx)),
        "val_frames": int(len(val_idx)),
        "towns": sorted({(e.meta["town"]["family"], e.meta["town"]["seed"]) for e in ds.episodes}),
        "weathers": sorted({e.meta["weather"] for e in ds.episodes}),
        "base": model.config["base"],
        "batch": a.batch,
        "loss": a.loss,
        "class_weights": a.class_weights,
        "init": a.init,
        "epochs": a.epochs,
        "stride": a.stride,
        "lr": a.lr,
        "seed": a.seed,
        "processes": dist.world,
    }
    net = dist.wrap(model)
    t_start = time.perf_counter()
    seen = 0
    stop = False
    for epoch in range(start_epoch, a.epochs):
        model.train()
        order = rng.permutation(train_idx)
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{a.epochs}", unit="step", disable=not dist.main)
        t_ep = time.perf_counter()
        for s in bar:
            rgb, sem = batch_of(ds, order[s * a.batch : (s + 1) * a.batch][dist.share(a.batch)])
            rgb = augment(rgb, g).contiguous(memory_format=torch.channels_last)
            loss = segmentation_loss(net(rgb), sem, a.loss, weights)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            seen += len(rgb) * dist.world
            if s % 20 == 0:
                bar.set_postfix(loss=f"{loss.item():.3f}", sps=f"{(s + 1) * a.batch / (time.perf_counter() - t_ep):.0f}")
            if dist.any(bool(a.max_minutes) and time.perf_counter() - t_start > a.max_minutes * 60):
                stop = True
                break
        if not dist.main:
            dist.barrier()  # rank 0 validates and checkpoints
            if stop:
                break
            continue
        conf = evaluate(model, val_ds, val_idx)
        ious = iou(conf)
        miou = float(np.nanmean(ious))
        history.append(
            {
                "epoch": epoch,
                "val_miou": miou,
                "val_iou": dict(zip(CLASS_NAMES, np.round(ious, 4).tolist(), strict=False)),
                "wall_s": time.perf_counter() - t_start,
                "samples": seen,
            }
        )
        print(
            f"epoch {epoch + 1}: val mIoU {miou:.4f} " + " ".join(f"{n}={v:.3f}" for n, v in zip(CLASS_NAMES, ious, strict=False))
        )
        extra = {
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "epoch": epoch,
            "best": max(best, miou),
            "history": history,
            "training": info,
        }
        save(last, model, extra)
        if miou > best:
            best = miou
            save(os.path.join(a.out, "best.pt"), model, {"history": history, "training": info})
        dist.barrier()
        if stop:
            print(f"stopped after {a.max_minutes} min")
            break
    wall = time.perf_counter() - t_start
    if not dist.main:
        return 0
    summary = {
        "best_val_miou": best,
        "wall_s": round(wall, 1),
        "samples_per_s": round(seen / wall, 1) if seen else None,
        "processes": dist.world,
    }
    best_path = os.path.join(a.out, "best.pt")
    if not a.no_calibrate and os.path.exists(best_path) and not stop:
        summary["calibration"] = calibrate(best_path, val_ds, val_idx)
    print(json.dumps(summary))
    return 0


@torch.no_grad()
def calibrate(path: str, ds: Any, idx: np.ndarray, batch: int = 64) -> dict:
    """Fit best.pt's logit offsets on the validation frames and store them in it."""
    model, extra = load(path)  # load() has checked the class table is CLASS_NAMES
    model.logit_bias.zero_()
    parts: list[torch.Tensor] = []
    targets: list[torch.Tensor] = []
    for k in range(0, len(idx), batch):
        rgb, sem = batch_of(ds, idx[k : k + batch])
        parts.append(model(rgb).half())
        targets.append(sem.to(torch.uint8))
    logits, target = torch.cat(parts).float(), torch.cat(targets).long()
    before = iou(confusion(logits.argmax(1), target, NUM_CLASSES))
    bias = calibrate_bias(logits, target, NUM_CLASSES)
    after = iou(confusion((logits + bias.view(1, -1, 1, 1)).argmax(1), target, NUM_CLASSES))
    model.logit_bias.copy_(bias)
    extra["calibration"] = {
        "logit_bias": dict(zip(CLASS_NAMES, bias.tolist(), strict=False)),
        "val_frames": int(len(idx)),
        "val_iou_before": dict(zip(CLASS_NAMES, np.round(before, 4).tolist(), strict=False)),
        "val_iou_after": dict(zip(CLASS_NAMES, np.round(after, 4).tolist(), strict=False)),
    }
    save(path, model, extra)
    print(
        f"calibrated {path}: val mIoU {np.nanmean(before):.4f} -> {np.nanmean(after):.4f}, offsets "
        + " ".join(f"{n}={v:+.2f}" for n, v in zip(CLASS_NAMES, bias.tolist(), strict=False))
    )
    return extra["calibration"]


if __name__ == "__main__":
    raise SystemExit(main())
