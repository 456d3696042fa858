"""The training loop the small reader networks share (sdv-train-lamp, sdv-train-landmark):
AdamW with a one-cycle schedule, photometric augmentation, a validation every
`--eval-every` samples that writes `last.pt` (resumable: optimiser, schedule, step, history,
wall time) and `best.pt`, and a wall-time budget that stops at a checkpoint. Each reader
brings what differs: how a batch is drawn, its losses, its validation and the figures its
checkpoint carries. Pure torch (no rclpy)."""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
import torch
from torch import nn

from sdv_base.arguments import positive_int

M = TypeVar("M", bound=nn.Module)


def add_training_args(ap: argparse.ArgumentParser, batch: int, samples: int, eval_every: int) -> None:
    """The options every reader's training takes (its data, output and validation options
    are its own)."""
    ap.add_argument("--batch", type=int, default=batch, help="crops per step")
    ap.add_argument("--lr", type=float, default=2e-3, help="learning rate")
    ap.add_argument("--samples", type=int, default=samples, help="training samples (the schedule's length)")
    ap.add_argument("--eval-every", type=int, default=eval_every, help="samples between validations")
    ap.add_argument("--max-minutes", type=float, default=0.0, help="stop (and checkpoint) after this wall time")
    ap.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--resume", action="store_true", help="go on from the last checkpoint in --out")
    ap.add_argument("--no-augment", action="store_true", help="no photometric augmentation")


def bag_datasets(prog: str, data: list[str], val_data: str):
    """(training-split dataset, validation-split dataset or None) of a reader trained on
    episode bags, or None after one line on stdout naming what is missing."""
    from sdv_data.dataset import BagDataset

    try:
        ds = BagDataset(data, split="train", progress=True)
        val = BagDataset(val_data, split="val") if val_data else None
    except FileNotFoundError as exc:
        print(f"{prog}: {exc}")
        return None
    if not ds.episodes:
        print(f"{prog}: no readable training-split episodes in {' '.join(data)}")
        return None
    return ds, val


def train_reader(
    a: argparse.Namespace,
    model: M,
    info: dict,
    draw: Callable[[np.random.Generator], tuple[torch.Tensor, Any]],
    loss: Callable[[M, torch.Tensor, Any], dict[str, torch.Tensor]],
    evaluate: Callable[[M], dict] | None,
    load: Callable[[str], tuple[M, dict]],
    save: Callable[[str, M, dict], None],
    desc: str,
    carried: Callable[[dict], dict] = lambda res: {},
    shown: tuple[str, ...] = (),
) -> int:
    """Train `model` to `a.samples` samples in `a.out`. `draw(rng)` gives a batch's RGB
    (B, 3, H, W) float in [0, 1] and its targets; `loss(model, rgb, targets)` the loss
    terms with their "total"; `evaluate(model)` the validation figures with their "score"
    (None: the running training loss stands in); `carried(res)` what both checkpoints
    carry from a validation beside the history (the landmark reader's threshold); `shown`,
    loss terms on the progress bar beside the total. ValueError when `--resume` meets a
    run started with another --samples / --batch."""
    from tqdm import tqdm

    from sdv_perception.augment import augment

    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    steps = max(1, a.samples // a.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=steps, pct_start=0.05)
    step, best, history, wall_before = 0, float("-inf"), [], 0.0
    os.makedirs(a.out, exist_ok=True)
    last = os.path.join(a.out, "last.pt")
    if a.resume and os.path.exists(last):
        model_, ex = load(last)
        if ex["training"]["samples"] != a.samples or ex["training"]["batch"] != a.batch:
            raise ValueError(f"cannot resume: {last} was started with another --samples / --batch")
        model.load_state_dict(model_.state_dict())
        opt.load_state_dict(ex["optimizer"])
        sched.load_state_dict(ex["scheduler"])
        step, best, history, wall_before = ex["step"], ex["best"], ex["history"], ex["wall_s"]
        print(f"resumed from {last} at sample {step * a.batch}")
    info = info | {"parameters": sum(p.numel() for p in model.parameters())}
    print(json.dumps({k: v for k, v in info.items() if k != "command"}))
    rng = np.random.default_rng([a.seed, step])
    g = torch.Generator().manual_seed(a.seed * 1_000_003 + step)
    t0 = time.perf_counter()
    bar = tqdm(total=steps, initial=step, desc=desc, unit="step")
    run: dict[str, float] = {}
    stopped = False
    wall = wall_before
    while step < steps:
        rgb, targets = draw(rng)
        if not a.no_augment:
            rgb = augment(rgb, g)
        model.train()
        L = loss(model, rgb, targets)
        opt.zero_grad()
        L["total"].backward()
        opt.step()
        sched.step()
        step += 1
        for k, v in L.items():
            run[k] = 0.98 * run.get(k, v.item()) + 0.02 * v.item()
        wall = wall_before + time.perf_counter() - t0
        if step % 10 == 0:
            terms = {k: f"{run[k]:.3f}" for k in shown}
            bar.set_postfix(loss=f"{run['total']:.3f}", **terms, sps=f"{(step * a.batch) / max(wall, 1e-6):.0f}")
        bar.update(1)
        over = bool(a.max_minutes and wall > a.max_minutes * 60)
        if step % max(1, a.eval_every // a.batch) == 0 or step == steps or over:
            res = evaluate(model) if evaluate is not None else {"score": -run["total"]}
            history.append({"samples": step * a.batch, "wall_s": round(wall, 1), "train_loss": run.copy(), "val": res})
            print(f"\nsamples {step * a.batch}: {json.dumps(res)}", flush=True)
            keep = carried(res)
            extra = {
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "step": step,
                "best": max(best, res["score"]),
                "history": history,
                "wall_s": round(wall, 1),
                "training": info,
            } | keep
            save(last, model, extra)
            if res["score"] >= best:
                best = res["score"]
                save(
                    os.path.join(a.out, "best.pt"), model, {"history": history, "training": info, "wall_s": round(wall, 1)} | keep
                )
            if over:
                stopped = True
                break
    bar.close()
    print(json.dumps({"best_score": best, "samples": step * a.batch, "wall_s": round(wall, 1), "stopped_by_budget": stopped}))
    return 0
