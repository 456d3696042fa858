"""Per-class logit offsets fitted after training, on validation frames."""

from __future__ import annotations

import torch

from .metrics import confusion, iou

GRID = tuple(k / 4 for k in range(-12, 13))  # logit offsets tried, -3 to 3


def calibrate_bias(
    logits: torch.Tensor,
    target: torch.Tensor,
    n_classes: int,
    grid: tuple[float, ...] = GRID,
    passes: int = 2,
    min_gain: float = 1e-4,
) -> torch.Tensor:
    """Per-class logit offsets that maximise mIoU on held-back frames (coordinate search).

    Training's class balance sets where the argmax boundaries sit; this moves them to
    where the metric wants them, measured on validation frames, never on a test set. An
    offset is only taken for a gain of at least `min_gain` mIoU, so a model that is
    already calibrated (as Lovász-trained ones are) keeps zero offsets instead of
    fitting noise.
    """
    bias = torch.zeros(n_classes)

    def score(b: torch.Tensor) -> float:
        conf = confusion((logits + b.view(1, -1, 1, 1)).argmax(1), target, n_classes)
        return float(torch.tensor(iou(conf)).nanmean())

    best = score(bias)
    for _ in range(passes):
        for k in range(1, n_classes):  # class 0 is the reference
            for v in grid:
                trial = bias.clone()
                trial[k] = v
                s = score(trial)
                if s > best + min_gain:
                    best, bias = s, trial
    return bias
