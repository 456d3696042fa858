"""Confusion matrices and IoU."""

from __future__ import annotations

import numpy as np
import torch


def confusion(pred: torch.Tensor, target: torch.Tensor, n: int) -> np.ndarray:
    """(n, n) counts, rows = truth, columns = prediction."""
    k = target.reshape(-1).long() * n + pred.reshape(-1).long()
    return torch.bincount(k, minlength=n * n).reshape(n, n).numpy()


def iou(conf: np.ndarray) -> np.ndarray:
    tp = np.diag(conf).astype(float)
    den = conf.sum(0) + conf.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, tp / den, np.nan)
