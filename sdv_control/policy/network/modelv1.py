"""ModelV1, the thesis's first model (chapter 4, Figures 4.1-4.5), as a baseline.

- Image block: PilotNet-style (Bojarski et al. 2016: five convolutions, 24-36-48 5x5
  stride 2 then 64-64 3x3) on a 5-channel image: RGB, the segmentation channel and depth
  (thesis 4.3: "tags and depth values ... added as additional channels"), to 512-d.
- NLP block: a pre-trained transformer sentence encoder (all-MiniLM-L6-v2 here; the thesis
  used DistilBERT, which cannot be fetched), pre-trained on the instructions alone to
  classify STRAIGHT / LEFT / RIGHT (`pretrain_nlp`), then frozen; it embeds a sentence
  into 512-d. Only its last transformer layer and the projection are trained, so a
  checkpoint stores those and reads the rest from the package.
- Sensor block: speed, acceleration and the traffic-light state (privileged, from the
  simulator, as the thesis's CARLA measurements) to 32-d.
- Combined regressor: dense layers from the three to steer, throttle and brake. No
  low-level command, light, speed-limit or speed heads.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from sdv_control.policy.network.inputs import image_tensor
from sdv_control.policy.network.model import SPEED_SCALE
from sdv_perception.classes import CLASS_NAMES

FORMAT = "sdv-modelv1/1"
NLP_FORMAT = "sdv-modelv1-nlp/1"
NLP_CLASSES = ("LEFT", "RIGHT", "STRAIGHT")  # sdv_sim.commands.DECISIONS order
DEPTH_MAX_M = 60.0
ACCEL_SCALE = 5.0  # m/s^2 per unit of the acceleration input
LIGHT_INPUTS = ("none", "red", "yellow", "green")  # dataset tl_state 0..3


def depth_channel(depth: torch.Tensor) -> torch.Tensor:
    """(B, H, W) metres (inf = far) -> (B, 1, H, W) in [-0.5, 0.5]."""
    d = torch.nan_to_num(depth.float(), nan=DEPTH_MAX_M, posinf=DEPTH_MAX_M).clamp(0, DEPTH_MAX_M)
    return (d / DEPTH_MAX_M - 0.5).unsqueeze(1)


def image5(rgb: torch.Tensor, seg7: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    return torch.cat([image_tensor(rgb, seg7), depth_channel(depth)], 1)


def sensors(speed: torch.Tensor, accel: torch.Tensor, light: torch.Tensor) -> torch.Tensor:
    """speed (B,) m/s, accel (B,) m/s^2, light (B,) int 0..3 -> (B, 6)."""
    onehot = nn.functional.one_hot(light.long().clamp(0, 3), len(LIGHT_INPUTS)).float()
    return torch.cat([(speed / SPEED_SCALE)[:, None], (accel / ACCEL_SCALE).clamp(-2, 2)[:, None], onehot], 1)


@dataclass(frozen=True)
class ModelV1Config:
    height: int = 88
    width: int = 200
    in_channels: int = 5
    image_dim: int = 512
    nlp_dim: int = 512
    sensor_dim: int = 32
    dropout: float = 0.3
    seg_source: str = "gt"
    conditioning: str = "modelv1"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelV1Config:
        return cls(**d)


class PilotNet(nn.Module):
    def __init__(self, cfg: ModelV1Config):
        super().__init__()
        chans = [(cfg.in_channels, 24, 5, 2), (24, 36, 5, 2), (36, 48, 5, 2), (48, 64, 3, 1), (64, 64, 3, 1)]
        layers = []
        for cin, cout, k, s in chans:
            layers += [nn.Conv2d(cin, cout, k, s), nn.BatchNorm2d(cout), nn.ELU(inplace=True)]
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            n = self.conv(torch.zeros(1, cfg.in_channels, cfg.height, cfg.width)).numel()
        self.fc = nn.Sequential(nn.Linear(n, cfg.image_dim), nn.ReLU(inplace=True))
        self.feature_map: torch.Tensor | None = None

    def forward(self, x):
        f = self.conv(x)
        self.feature_map = f
        return self.fc(f.flatten(1))


class ModelV1(nn.Module):
    def __init__(self, cfg: ModelV1Config):
        super().__init__()
        self.cfg = cfg
        self.conditioning = "modelv1"
        self.uses_language = True
        self.image = PilotNet(cfg)
        self.sensor = nn.Sequential(
            nn.Linear(2 + len(LIGHT_INPUTS), cfg.sensor_dim),
            nn.ReLU(inplace=True),
            nn.Linear(cfg.sensor_dim, cfg.sensor_dim),
            nn.ReLU(inplace=True),
        )
        d = cfg.dropout
        self.regressor = nn.Sequential(
            nn.Linear(cfg.image_dim + cfg.nlp_dim + cfg.sensor_dim, 256),
            nn.ReLU(inplace=True),
            nn.Dropout(d),
            nn.Linear(256, 64),
            nn.ReLU(inplace=True),
            nn.Linear(64, 3),
        )

    def forward(self, image: torch.Tensor, sensor_in: torch.Tensor, sentence: torch.Tensor) -> dict[str, torch.Tensor]:
        """image (B, 5, H, W) from `image5`, sensor_in (B, 6) from `sensors`, sentence (B, 512)
        from the frozen NLP block."""
        c = self.regressor(torch.cat([self.image(image), sentence, self.sensor(sensor_in)], 1))
        return {"steer": torch.tanh(c[:, 0]), "throttle": torch.sigmoid(c[:, 1]), "brake": torch.sigmoid(c[:, 2])}


class SentenceEncoder(nn.Module):
    """The NLP block: MiniLM (its last layer trainable during pre-training), a 512-d
    projection, and the STRAIGHT/LEFT/RIGHT head used only for pre-training."""

    def __init__(self, dim: int = 512, pretrained: bool = True):
        super().__init__()
        from sdv_language.minilm import HIDDEN, MiniLM, WordPiece, load_pretrained, model_dir

        if pretrained:
            self.minilm, self.tok = load_pretrained()
        else:
            self.minilm, self.tok = MiniLM(), WordPiece(os.path.join(model_dir(), "vocab.txt"))
        self.proj = nn.Sequential(nn.Linear(HIDDEN, dim), nn.ReLU(inplace=True))
        self.head = nn.Linear(dim, len(NLP_CLASSES))
        for p in self.minilm.parameters():
            p.requires_grad = False
        for p in self.minilm.layers[-1].parameters():
            p.requires_grad = True

    def forward(self, texts: list[str]) -> torch.Tensor:
        ids, mask = self.tok.batch(texts)
        return self.proj(self.minilm(ids, mask))

    def trained_state(self) -> dict[str, torch.Tensor]:
        """What pre-training changed (the last layer, projection, head): all a checkpoint
        needs besides the package's weights."""
        n = len(self.minilm.layers) - 1
        return {k: v for k, v in self.state_dict().items() if not k.startswith("minilm.") or k.startswith(f"minilm.layers.{n}.")}

    @torch.inference_mode()
    def embed(self, texts: list[str]) -> np.ndarray:
        self.eval()
        return self(texts).numpy()


class ModelV1CheckpointError(ValueError):
    pass


def save(path: str, model: ModelV1, nlp: SentenceEncoder, fingerprint: str, extra: dict | None = None) -> None:
    tmp = path + ".tmp"
    torch.save(
        {
            "format": FORMAT,
            "config": model.cfg.to_dict(),
            "class_names": list(CLASS_NAMES),
            "minilm": fingerprint,
            "state_dict": model.state_dict(),
            "nlp_state": nlp.trained_state(),
            "extra": extra or {},
        },
        tmp,
    )
    os.replace(tmp, path)


def load(path: str) -> tuple[ModelV1, SentenceEncoder, dict]:
    """(model, NLP block, info); refuses other agents' checkpoints and other MiniLM weights."""
    from sdv_control.policy.network.checkpoint import PolicyCheckpointError, agent_of_file, load_file
    from sdv_language.minilm import package_fingerprint

    ck = load_file(path)
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise PolicyCheckpointError(f"{path} is a {agent_of_file(ck)} checkpoint, not modelv1")
    if tuple(ck["class_names"]) != tuple(CLASS_NAMES):
        raise PolicyCheckpointError(f"{path} was trained for segmentation classes {list(ck['class_names'])}")
    try:
        fp = package_fingerprint()
    except ImportError as exc:
        raise PolicyCheckpointError(f"{path} needs the MiniLM weights: {exc}") from None
    if ck["minilm"] != fp:
        raise PolicyCheckpointError(f"{path} was built on MiniLM weights {ck['minilm']}, installed are {fp}")
    model = ModelV1(ModelV1Config.from_dict(ck["config"]))
    nlp = SentenceEncoder(ck["config"]["nlp_dim"])
    try:
        model.load_state_dict(ck["state_dict"])
        missing = nlp.load_state_dict(ck["nlp_state"], strict=False)
    except RuntimeError as exc:
        raise PolicyCheckpointError(f"{path}: weights do not fit ModelV1: {str(exc).splitlines()[0]}") from None
    if missing.unexpected_keys:
        raise PolicyCheckpointError(f"{path}: unexpected NLP weights {missing.unexpected_keys[:3]}")
    return model.eval(), nlp.eval(), {k: v for k, v in ck.items() if k not in ("state_dict", "nlp_state")}


def load_training_state(path: str) -> dict:
    """A ModelV1 `last.pt` as the training script resumes it (weights, optimiser, history)."""
    from sdv_control.policy.network.checkpoint import PolicyCheckpointError, load_file

    ck = load_file(path, "ModelV1 checkpoint")
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise PolicyCheckpointError(f"{path} is not a ModelV1 checkpoint")
    return ck


def export(src: str, dst: str) -> dict:
    """A ModelV1 checkpoint to ship: without the optimiser state `last.pt` carries."""
    ck = load_training_state(src)
    ex = ck.get("extra", {})
    keep = {k: ex[k] for k in ("training", "history", "wall_s", "samples", "step", "nlp_block") if k in ex}
    keep["exported_from"] = os.path.basename(src)
    out = {k: v for k, v in ck.items() if k != "extra"} | {"extra": keep}
    tmp = dst + ".tmp"
    torch.save(out, tmp)
    os.replace(tmp, dst)
    return keep
