"""The landmark reader: which buildings of the camera frame stand at the junction ahead,
and in what words a person would name them, for the memory policy to turn at the place
it was told.

Why a block of its own: the memory policy turns on building-named steps from its
command head, the instruction's embedding beside the frame, and in the benchmark's
kinds suite that decided nearly every wrong turn (stage 5: 18 of its 18 wrong turns on
the 60-episode set and the kinds suite were steps named by a building: turning at an
earlier junction, or driving past the named one). Counted steps, which the runner
decides from its own junction count, were 12 of 12. This block makes the building step
explicit in the same way: a small fully convolutional network labels every 8x8 cell of
the frame with building or not, whether that building stands at the junction ahead
(its walls within 30 m of the junction's centre, the instruction generator's rule) and
its four attributes (size, colour, texture, type: sdv_sim.town's vocabulary, the words
of the instructions); a description's score is the best cell's product of those
probabilities. The runner turns where the score passes a threshold on the approach.

Dense labels are cheap here: the simulator's render gives the building of every pixel,
so the reader is trained on frames rendered on junction approaches of training towns
(landmark_data.py), not on the policy's bags. It reads RGB only, at the policy's frame
size, so it sees what the policy sees.

Pure torch (no rclpy).
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from sdv_control.policy.readers.checkpoint import WidthsConfig, read_reader, save_reader
from sdv_sim.town import COLORS, SIZES, TEXTURES, TYPES

LANDMARK_KIND = "sdv-landmark-reader"
CELL = 8  # pixels per output cell side
ATTRIBUTES = (("size", SIZES), ("color", COLORS), ("texture", TEXTURES), ("type", TYPES))
# output channels: building, at the junction ahead, then each attribute's logits
CHANNELS = 2 + sum(len(v) for _, v in ATTRIBUTES)
TURNS = ("LEFT", "RIGHT", "STRAIGHT")  # the turns head: which the junction ahead offers
JUNCTION_RADIUS_M = 30.0  # sdv_language.landmarks: a landmark's walls lie this close to the junction

_WORDS = {
    "size": "|".join(SIZES),
    "color": "|".join(COLORS),
    "texture": "|".join(t for t in TEXTURES if t != "plain"),
    "type": "|".join(t for t in TYPES if t != "gas station"),
}
_DESCRIPTION = re.compile(
    rf"\b(gas station|(?:{_WORDS['size']}) (?:{_WORDS['color']}) (?:(?:{_WORDS['texture']}) )?(?:{_WORDS['type']}))\b"
)


def parse_description(text: str) -> str | None:
    """The building a (normalised) instruction step names, in the town's words
    ("small blue gallery house", "gas station"), or None."""
    m = _DESCRIPTION.search(text.lower())
    return m.group(1) if m else None


def attributes_of(description: str) -> dict[str, str]:
    """{"size", "color", "texture", "type"} of a description; a gas station names its type
    alone. Raises ValueError for words outside the vocabulary."""
    if description == "gas station":
        return {"type": "gas station"}
    words = description.split()
    if len(words) == 3:
        words = [words[0], words[1], "plain", words[2]]
    if len(words) != 4:
        raise ValueError(f"not a building description: {description!r}")
    out = dict(zip(("size", "color", "texture", "type"), words, strict=False))
    for name, vocab in ATTRIBUTES:
        if out[name] not in vocab:
            raise ValueError(f"{out[name]!r} is not a {name} word ({', '.join(vocab)})")
    return out


def attribute_indices(description: str) -> dict[str, int]:
    return {name: dict(ATTRIBUTES)[name].index(w) for name, w in attributes_of(description).items()}


@dataclass(frozen=True)
class LandmarkConfig(WidthsConfig):
    widths: tuple[int, ...] = (16, 32, 48, 64, 64)
    height: int = 88
    width: int = 200


def _conv(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, 1, dilation, dilation=dilation, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class LandmarkReader(nn.Module):
    """(B, >=3, H, W) policy image tensor (features.image_tensor: RGB / 255 - 0.5 first) ->
    (B, CHANNELS, H / 8, W / 8) logits: building, at-junction, size, colour, texture, type;
    and, kept in `turn_logits`, whether the junction ahead offers a left, a right, a
    straight on (the supervisor's check before a turn, in place of the policy's side heads).
    The last two convolutions are dilated: whether a building stands at the junction ahead
    is read from the road layout around it, not from its own pixels."""

    def __init__(self, cfg: LandmarkConfig = LandmarkConfig()):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        self.features = nn.Sequential(
            _conv(3, w[0]),
            nn.MaxPool2d(2),
            _conv(w[0], w[1]),
            nn.MaxPool2d(2),
            _conv(w[1], w[2]),
            nn.MaxPool2d(2),
            _conv(w[2], w[3], dilation=2),
            _conv(w[3], w[4], dilation=4),
        )
        self.head = nn.Conv2d(w[4], CHANNELS, 1)
        # which turns the junction ahead offers: read from the whole road layout
        self.turns = nn.Sequential(
            nn.AdaptiveAvgPool2d((3, 5)), nn.Flatten(), nn.Linear(w[4] * 15, 64), nn.ReLU(inplace=True), nn.Linear(64, 3)
        )
        self.frozen = False
        self.turn_logits: torch.Tensor | None = None  # (B, 3) of the last forward: LEFT, RIGHT, STRAIGHT offered

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        f = self.features(image[:, :3])
        self.turn_logits = self.turns(f)
        return self.head(f)

    def freeze(self) -> LandmarkReader:
        self.frozen = True
        for p in self.parameters():
            p.requires_grad_(False)
        return self.eval()

    def train(self, mode: bool = True) -> LandmarkReader:
        return super().train(mode and not self.frozen)


def split_logits(out: torch.Tensor) -> dict[str, torch.Tensor]:
    """The reader's output channels by name: building (B, h, w), junction (B, h, w), and
    each attribute's logits (B, n, h, w)."""
    parts = {"building": out[:, 0], "junction": out[:, 1]}
    k = 2
    for name, vocab in ATTRIBUTES:
        parts[name] = out[:, k : k + len(vocab)]
        k += len(vocab)
    return parts


def description_scores(out: torch.Tensor, descriptions: list[str], at_junction: bool = True) -> torch.Tensor:
    """(B, D): for each description, the best cell's probability that it shows a building
    so described (standing at the junction ahead, unless `at_junction` is False)."""
    parts = split_logits(out)
    base = nn.functional.logsigmoid(parts["building"])
    if at_junction:
        base = base + nn.functional.logsigmoid(parts["junction"])
    logs = {name: torch.log_softmax(parts[name], 1) for name, _ in ATTRIBUTES}
    cols = []
    for d in descriptions:
        logp = base
        for name, idx in attribute_indices(d).items():
            logp = logp + logs[name][:, idx]
        cols.append(logp.flatten(1).max(1).values)
    return torch.stack(cols, 1).exp()


def description_score(out: torch.Tensor, description: str, at_junction: bool = True) -> torch.Tensor:
    """(B,) description_scores for one description."""
    return description_scores(out, [description], at_junction)[:, 0]


class LandmarkEvidence:
    """What the frames of one junction approach say about the named building: the best
    mean of `window` successive scores since the evidence was last reset (a junction
    passed). One frame is not enough (a cell can flicker), a whole approach is too much
    (the building comes into view late)."""

    def __init__(self, window: int = 3):
        self.window = window
        self.reset()

    def reset(self) -> None:
        self._recent: deque[float] = deque(maxlen=self.window)
        self.best = 0.0

    @property
    def frames(self) -> int:
        """Frames read since the last reset (up to the window)."""
        return len(self._recent)

    def update(self, score: float) -> float:
        self._recent.append(float(score))
        if len(self._recent) == self.window:
            self.best = max(self.best, float(np.mean(self._recent)))
        return self.best


def save(path: str, model: LandmarkReader, extra: dict) -> None:
    save_reader(path, LANDMARK_KIND, model, model.cfg.to_dict(), extra)


def load(path: str) -> tuple[LandmarkReader, dict]:
    """A landmark-reader checkpoint; anything else is refused in one line."""
    ck = read_reader(path, LANDMARK_KIND, "landmark")
    model = LandmarkReader(LandmarkConfig.from_dict(ck["config"]))
    model.load_state_dict(ck["state_dict"])
    return model, ck.get("extra", {})
