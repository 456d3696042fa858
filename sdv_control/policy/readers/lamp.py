"""The lamp reader: a small full-resolution network that reads the governing traffic
light's state from the camera, for the policy to brake on.

Why a block of its own: at 200x88 a lit lamp 8-25 m ahead covers 1-2.6 pixels, and the
ResNet's stem (a strided 5x5 convolution and a max-pool: 4x down before any feature)
averages it away. Measured (sdv_bench.light_visibility): the policies' light heads and a
linear probe on their frozen 512-d features are at or below "always red" wherever braking
must start, while a fixed lit-colour rule on the lights' pixels reads 0.92-0.96. This
block keeps the first two convolutions at full resolution and max-pools (a bright pixel
survives a max, not a mean), and ends in a coarse 2x4 max map so that where a lamp
stands (the governing head is right of centre and high; lamps of other approaches are
seen edge-on) still counts. It reads the top 40 rows only: lights stand above the
horizon (on the validation bags' lit frames every light pixel lies in rows 0-32), and
the full-resolution layers cost in proportion to the rows.

It reads RGB only: the segmenter's traffic_control class joins lights, signs and poles
(a red speed-limit ring looks like a red lamp) and misses many 2-pixel far heads, so a
mask would add the segmenter's errors to the lamp's.

Outputs: governing light within 25 m present (logit), its state (red / yellow / green
logits) and its distance / 25 m. `cue` turns them into the 5 numbers the policy reads.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from sdv_control.policy.readers.checkpoint import WidthsConfig, read_reader, save_reader

LAMP_KIND = "sdv-lamp-reader"
CUE_DIM = 5  # P(present), P(present) x P(red | yellow | green), distance / 25 m
LIGHT_RANGE_M = 25.0


@dataclass(frozen=True)
class LampConfig(WidthsConfig):
    widths: tuple[int, ...] = (12, 16, 32, 32, 48)
    hidden: int = 64
    rows: int = 40  # the image's top rows read: every light pixel of the lit val frames is in rows 0-32
    height: int = 88
    width: int = 200


def _conv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class LampReader(nn.Module):
    """(B, >=3, H, W) policy image tensor (features.image_tensor: RGB / 255 - 0.5 first) ->
    present logit (B,), state logits (B, 3), distance / 25 m (B,)."""

    def __init__(self, cfg: LampConfig = LampConfig()):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        self.features = nn.Sequential(
            _conv(3, w[0]),
            _conv(w[0], w[1]),  # full resolution: a 1-pixel lamp with its housing around it
            nn.MaxPool2d(2),
            _conv(w[1], w[2]),
            _conv(w[2], w[3]),
            nn.MaxPool2d(2),
            _conv(w[3], w[4]),
        )
        self.pool = nn.AdaptiveMaxPool2d((2, 4))
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(w[4] * 8, cfg.hidden), nn.ReLU(inplace=True), nn.Linear(cfg.hidden, 5))
        self.frozen = False
        self.feature_map: torch.Tensor | None = None  # the last map, kept for Grad-CAM

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        f = self.features(image[:, :3, : self.cfg.rows])
        self.feature_map = f
        o = self.head(self.pool(f))
        return {"present_logit": o[:, 0], "state_logits": o[:, 1:4], "distance": o[:, 4]}

    def freeze(self) -> LampReader:
        """Fixed weights and fixed batch-norm statistics, whatever mode the policy is in:
        the policy learns to use the reading, not to change it."""
        self.frozen = True
        for p in self.parameters():
            p.requires_grad_(False)
        return self.eval()

    def train(self, mode: bool = True) -> LampReader:
        return super().train(mode and not self.frozen)


def cue(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """The lamp reading as the policy's input (B, CUE_DIM): present probability, the state
    probabilities scaled by it (so no light reads as zeros), and the distance (0 when absent)."""
    p = torch.sigmoid(out["present_logit"]).unsqueeze(1)
    s = torch.softmax(out["state_logits"], 1) * p
    d = out["distance"].clamp(0, 1.2).unsqueeze(1) * p
    return torch.cat([p, s, d], 1)


def save(path: str, model: LampReader, extra: dict) -> None:
    save_reader(path, LAMP_KIND, model, model.cfg.to_dict(), extra)


def load(path: str) -> tuple[LampReader, dict]:
    """A lamp-reader checkpoint; anything else is refused in one line."""
    ck = read_reader(path, LAMP_KIND, "lamp")
    model = LampReader(LampConfig.from_dict(ck["config"]))
    model.load_state_dict(ck["state_dict"])
    return model, ck.get("extra", {})
