"""Photometric augmentation for towns and weathers the segmenter has not seen.

Colour jitter (brightness, contrast, saturation, per-channel gain for tinted light),
random Gaussian blur, haze (a fog-coloured blend that grows towards the horizon), rain
streaks and sensor noise, on batches of float RGB in [0, 1]. Geometry is
left alone: the camera is fixed to the car and labels stay pixel-exact.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def augment(rgb: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    b = rgb.shape[0]

    def u(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(b, *shape, generator=g)

    x = rgb * u(0.6, 1.35, 1, 1, 1)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * u(0.6, 1.4, 1, 1, 1) + mean
    gray = x.mean(dim=1, keepdim=True)
    x = (x - gray) * u(0.4, 1.5, 1, 1, 1) + gray
    x = x * u(0.85, 1.15, 3, 1, 1)
    blur = torch.rand(b, generator=g) < 0.3
    if blur.any():
        taps = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0])
        kernel = (taps[:, None] * taps[None, :]) / 256.0
        w = kernel.expand(3, 1, 5, 5).contiguous()
        x[blur] = F.conv2d(F.pad(x[blur], (2, 2, 2, 2), mode="replicate"), w, groups=3)
    # Haze: blend towards a grey-ish fog colour, more towards the top (farther away).
    haze = torch.rand(b, generator=g) < 0.3
    if haze.any():
        n_haze = int(haze.sum())
        h = x.shape[2]
        ramp = torch.linspace(1.0, 0.3, h).view(1, 1, h, 1)
        amount = (0.15 + 0.5 * torch.rand(n_haze, 1, 1, 1, generator=g)) * ramp
        fog = 0.55 + 0.3 * torch.rand(n_haze, 3, 1, 1, generator=g)
        x[haze] = x[haze] * (1 - amount) + fog * amount
    # Rain: thin bright streaks.
    rain = torch.rand(b, generator=g) < 0.2
    for i in torch.nonzero(rain).flatten().tolist():
        hh, ww = x.shape[2], x.shape[3]
        n_drops = int(hh * ww / 250)
        ys = torch.randint(0, hh - 4, (n_drops,), generator=g)
        xs = torch.randint(0, ww, (n_drops,), generator=g)
        for k in range(4):
            x[i, :, ys + k, xs] = x[i, :, ys + k, xs] * 0.6 + 0.33
    x = x + torch.randn(x.shape, generator=g) * u(0.0, 0.04, 1, 1, 1)
    return x.clamp(0.0, 1.0)
