"""sdv-eval-segmenter: per-class IoU and mIoU of a segmenter checkpoint on bag folders.

Give one `--set name=folder` per evaluation set (training towns, held-out towns of the
same family, the other family, held-out weathers...). Prints the IoU table, writes a
confusion matrix picture per set and overlay pictures (RGB | ground truth | prediction).
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

import cv2
import numpy as np
import torch

from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors

from .checkpoint import CheckpointError, load
from .classes import CLASS_NAMES, NUM_CLASSES, colorize
from .metrics import iou
from .train import batch_of, evaluate


def confusion_picture(conf: np.ndarray, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    norm = conf / np.maximum(conf.sum(1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
    im = ax.imshow(norm, vmin=0, vmax=1, cmap="viridis")
    ax.set_xticks(range(NUM_CLASSES), CLASS_NAMES, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(NUM_CLASSES), CLASS_NAMES, fontsize=7)
    for i in range(NUM_CLASSES):
        for j in range(NUM_CLASSES):
            ax.text(
                j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=6, color="white" if norm[i, j] < 0.5 else "black"
            )
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=8)
    fig.colorbar(im)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


@torch.no_grad()
def overlays(model: Any, ds: Any, idx: Any, path: str) -> None:
    rgb, sem = batch_of(ds, idx)
    pred = model(rgb).argmax(1).numpy()
    rows = []
    for k in range(len(idx)):
        im = (rgb[k].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
        rows.append(np.concatenate([im, colorize(sem[k].numpy()), colorize(pred[k])], axis=1))
    cv2.imwrite(path, cv2.cvtColor(np.concatenate(rows, 0), cv2.COLOR_RGB2BGR))


@one_line_errors("sdv-eval-segmenter")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-eval-segmenter", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument(
        "--checkpoint",
        default=os.path.join(os.path.dirname(__file__), "checkpoints", "segmenter.pt"),
        help="segmenter checkpoint (default: the shipped one)",
    )
    ap.add_argument(
        "--set",
        action="append",
        required=True,
        metavar="NAME=FOLDER[:FAMILY]",
        help="an evaluation set: its name, its bag folder and optionally one family (repeatable)",
    )
    ap.add_argument("--stride", type=int, default=5, help="evaluate every n-th frame")
    ap.add_argument("--out", default="out/segmenter_eval", help="folder for the metrics JSON and pictures")
    ap.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    try:
        model, extra = load(a.checkpoint, inference=True)
    except CheckpointError as exc:
        print(f"sdv-eval-segmenter: {exc}")
        return 2
    from sdv_data.dataset import BagDataset

    os.makedirs(a.out, exist_ok=True)
    report = {}
    print(f"{'set':24} {'frames':>6} {'mIoU':>6} " + " ".join(f"{n[:10]:>10}" for n in CLASS_NAMES))
    for spec in a.set:
        name, _, folder = spec.partition("=")
        folder, _, fam = folder.partition(":")
        ds = BagDataset(folder, families=[fam] if fam else None)
        if len(ds) == 0:
            print(f"{name:24} no frames in {folder}")
            continue
        idx = np.arange(0, len(ds), a.stride)
        conf = evaluate(model, ds, idx)
        ious = iou(conf)
        miou = float(np.nanmean(ious))
        print(f"{name:24} {len(idx):>6} {miou:>6.3f} " + " ".join(f"{v:>10.3f}" for v in ious))
        report[name] = {
            "folder": folder,
            "frames": int(len(idx)),
            "miou": miou,
            "iou": dict(zip(CLASS_NAMES, [float(v) for v in ious], strict=False)),
            "confusion": conf.tolist(),
            "skipped_bags": ds.skipped,
        }
        confusion_picture(conf, os.path.join(a.out, f"confusion_{name}.png"), f"{name}: mIoU {miou:.3f}")
        pick = np.linspace(0, len(ds) - 1, 4).astype(int)
        overlays(model, ds, pick, os.path.join(a.out, f"overlay_{name}.png"))
    with open(os.path.join(a.out, "report.json"), "w") as f:
        json.dump(report, f, indent=1)
    print(f"pictures and report.json in {a.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
