"""Losses for the segmenter.

Cross-entropy alone, weighted towards rare classes, made the UNet paint thin poles and
sign faces fat: recall of `traffic_control` 0.93 but precision 0.72, so its IoU stuck at
0.68. The Lovász-softmax loss (Berman, Triki, Blaschko, CVPR 2018) is a convex surrogate
of the per-class Jaccard index itself, so it trades false positives against false
negatives the way the metric does; it is added to plain cross-entropy.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def _lovasz_grad(fg_sorted: torch.Tensor) -> torch.Tensor:
    """Gradient of the Lovász extension of the Jaccard loss w.r.t. sorted errors."""
    gts = fg_sorted.sum()
    intersection = gts - fg_sorted.cumsum(0)
    union = gts + (1.0 - fg_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    jaccard[1:] = jaccard[1:] - jaccard[:-1].clone()
    return jaccard


def lovasz_softmax(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over the classes present in the batch of the Lovász hinge on softmax errors.

    logits (B, C, H, W), target (B, H, W) int64; the whole batch is one image (the
    batch-level variant: per-image Jaccard is noisy for classes a few pixels large).
    """
    c = logits.shape[1]
    probas = F.softmax(logits, dim=1).permute(0, 2, 3, 1).reshape(-1, c)
    labels = target.reshape(-1)
    losses = []
    for k in range(c):
        fg = (labels == k).to(probas.dtype)
        if fg.sum() == 0:
            continue
        errors = (fg - probas[:, k]).abs()
        errors_sorted, perm = torch.sort(errors, descending=True)
        losses.append(torch.dot(errors_sorted, _lovasz_grad(fg[perm])))
    if not losses:
        return logits.sum() * 0.0
    return torch.stack(losses).mean()


def segmentation_loss(
    logits: torch.Tensor, target: torch.Tensor, kind: str = "ce+lovasz", weight: torch.Tensor | None = None
) -> torch.Tensor:
    if kind == "ce":
        return F.cross_entropy(logits, target, weight=weight)
    if kind == "lovasz":
        return lovasz_softmax(logits, target)
    if kind == "ce+lovasz":
        return F.cross_entropy(logits, target, weight=weight) + lovasz_softmax(logits, target)
    raise ValueError(f"unknown loss {kind!r}: choose ce, lovasz or ce+lovasz")
