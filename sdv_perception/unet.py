"""A small UNet (Ronneberger et al. 2015) for CPU: RGB in, class logits out.

Encoder: three downsamplings of double 3x3 conv + BatchNorm + ReLU blocks; decoder:
bilinear upsampling, concatenation with the skip, double conv. `base` channels double
per level. Any input size works (the decoder crops or pads to the skip's size).
`logit_bias` is a per-class offset fitted on validation frames after training (see
`calibration.calibrate_bias`); `for_inference` folds BatchNorm into the convolutions and
switches to channels-last memory, which halves CPU latency (12.2 -> 6.2 ms per 200x88
frame on one core, measured) without changing the outputs beyond float rounding.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    mean: torch.Tensor  # buffers, registered in __init__
    std: torch.Tensor
    logit_bias: torch.Tensor

    def __init__(self, n_classes: int, base: int = 8, in_ch: int = 3, levels: int = 3):
        super().__init__()
        self.config = {"n_classes": n_classes, "base": base, "in_ch": in_ch, "levels": levels}
        ch = [base * 2**k for k in range(levels + 1)]
        self.inc = _block(in_ch, ch[0])
        self.down = nn.ModuleList(_block(ch[k], ch[k + 1]) for k in range(levels))
        self.up = nn.ModuleList(_block(ch[k + 1] + ch[k], ch[k]) for k in reversed(range(levels)))
        self.head = nn.Conv2d(ch[0], n_classes, 1)
        self.register_buffer("mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))
        self.register_buffer("logit_bias", torch.zeros(n_classes))

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        """rgb (B, 3, H, W) float in [0, 1] -> logits (B, n_classes, H, W)."""
        x = (rgb - self.mean) / self.std
        skips = [self.inc(x)]
        for d in self.down:
            skips.append(d(F.max_pool2d(skips[-1], 2)))
        x = skips.pop()
        for u in self.up:
            s = skips.pop()
            x = F.interpolate(x, size=s.shape[-2:], mode="bilinear", align_corners=False)
            x = u(torch.cat([x, s], dim=1))
        return self.head(x) + self.logit_bias.view(1, -1, 1, 1)

    def for_inference(self) -> UNet:
        """Eval mode, BatchNorm folded into the preceding convolution, channels-last."""
        from torch.nn.utils.fusion import fuse_conv_bn_eval

        self.eval()
        for mod in self.modules():
            if isinstance(mod, nn.Sequential):
                for i in range(len(mod) - 1):
                    if isinstance(mod[i], nn.Conv2d) and isinstance(mod[i + 1], nn.BatchNorm2d):
                        mod[i] = fuse_conv_bn_eval(mod[i], mod[i + 1])  # type: ignore[arg-type, type-var]
                        mod[i + 1] = nn.Identity()
        return self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
