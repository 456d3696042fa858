"""ModelV2 (thesis 5.3, Figures 5.6-5.12), sized for CPU training.

Vision block: a ResNet written here (no torchvision), its first convolution taking 4
channels (RGB + the segmentation channel), pooled and projected to `vision_dim`.
NLP block: the 128-d instruction embedding (the sdv_language GRU encoder; the policy
either takes the encoder's embedding as an input, frozen, or carries a copy of the
encoder and fine-tunes it). Measure block: speed to 32-d. Heads:

- control (steer, throttle, brake) from vision + NLP + measure,
- low-level command from vision + NLP (Figure 5.10),
- traffic light: governing light within 25 m present, and its state (red/yellow/green),
- speed limit: sign within 25 m present, and its value (30/40/50 km/h),
- speed from vision alone (CILRS: it makes the vision features carry the car's motion),
- target speed (the speed the expert drives 1 s later) from vision + NLP, without the
  measured speed: the runner can drive the pedals from it with the car's known engine and
  brake figures instead of the control head's throttle / brake, which, reading the car's
  own speed, learns that a car standing still stays still (the inertia problem).

`conditioning` switches the NLP block for the baselines (issue: baselines run, not copied):

- `language`: ModelV2,
- `none`: non-conditional imitation (Codevilla et al. 2018): no instruction at all,
- `goal`: goal-conditional imitation: the goal's position in the car's frame
  (`features.goal_features`) through a small MLP where the NLP block was,
- `command`: branched conditional imitation (CIL): one control branch (steer, throttle,
  brake, target speed) per low-level command, the branch picked by the route planner's
  command (privileged); the command head then reads vision alone.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from sdv_control.policy.readers.lamp import CUE_DIM, LIGHT_RANGE_M, LampReader, cue

COMMAND_CLASSES = ("LANE_FOLLOW", "LEFT", "RIGHT", "STRAIGHT", "STOP")
COMMAND_IDS = (0, 1, 2, 3, 6)  # sdv_sim.commands.LowLevelCommand ids of the classes
LIGHT_STATES = ("red", "yellow", "green")  # dataset tl_state 1, 2, 3
SPEED_LIMITS = (30, 40, 50)
SPEED_SCALE = 10.0  # m/s per unit of the speed input and the speed head
CONDITIONINGS = ("language", "none", "goal", "command", "memory")
AGENT_OF = {"language": "modelv2", "none": "noconditional", "goal": "gcil", "command": "cil", "memory": "memory"}
PROGRESS_EMBED = 32
GOAL_FEATURES = 3


@dataclass(frozen=True)
class PolicyConfig:
    conditioning: str = "language"
    block: str = "basic"  # basic (ResNet18/34-style) | bottleneck (ResNet50-style)
    layers: tuple[int, ...] = (1, 1, 1, 1)
    widths: tuple[int, ...] = (32, 64, 128, 256)
    stem_width: int = 32
    vision_dim: int = 512  # thesis: 1000
    in_channels: int = 4  # RGB + segmentation channel
    height: int = 88
    width: int = 200
    embed_dim: int = 128
    measure_dim: int = 32
    dropout: float = 0.3
    seg_source: str = "gt"  # what the segmentation channel was trained on: gt | pred
    target_horizon: int = 10  # frames ahead whose speed the target-speed head predicts
    # cil: the target speed from one head over vision + the command (all frames train it),
    # not per branch: per-branch heads see a junction branch standing still at lights
    # about half the time and learn to stop at every junction (measured: cil v1 stalled)
    shared_target_speed: bool = True
    # memory: the instruction's plan (sdv_language.plan, PLAN_DIM values: what to count
    # at which junction) read beside the progress state; 0 = not read (older checkpoints)
    plan_dim: int = 0
    # the lamp reader (lamp.py): a full-resolution block whose light reading (lamp.cue)
    # the control branches and the target-speed head read, and which answers the light
    # head; False = the light head on the ResNet's features (older checkpoints)
    lamp: bool = False
    # the light adjustment (below) also reads the measured speed; always scaled by the
    # reader's P(light present), so far from any light it still adds nothing
    adjust_reads_speed: bool = False

    def __post_init__(self):
        if self.conditioning not in CONDITIONINGS:
            raise ValueError(f"unknown conditioning {self.conditioning!r}; choose one of {', '.join(CONDITIONINGS)}")
        if self.block not in ("basic", "bottleneck"):
            raise ValueError(f"unknown block {self.block!r}; choose basic or bottleneck")
        if len(self.layers) != len(self.widths):
            raise ValueError("layers and widths must have the same length")

    @classmethod
    def preset(cls, name: str, **kw) -> PolicyConfig:
        """Named vision sizes: the CPU default and the thesis's ResNet50."""
        presets = {
            "resnet10s": dict(block="basic", layers=(1, 1, 1, 1), widths=(32, 64, 128, 256), stem_width=32),
            "resnet18": dict(block="basic", layers=(2, 2, 2, 2), widths=(64, 128, 256, 512), stem_width=64),
            "resnet34": dict(block="basic", layers=(3, 4, 6, 3), widths=(64, 128, 256, 512), stem_width=64),
            "resnet50": dict(block="bottleneck", layers=(3, 4, 6, 3), widths=(64, 128, 256, 512), stem_width=64, vision_dim=1000),
        }
        if name not in presets:
            raise ValueError(f"unknown vision preset {name!r}; choose one of {', '.join(presets)}")
        return cls(**{**presets[name], **kw})

    def to_dict(self) -> dict:
        d = asdict(self)
        d["layers"], d["widths"] = list(self.layers), list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PolicyConfig:
        d = dict(d)
        d.setdefault("shared_target_speed", False)  # checkpoints from before the field: per-branch
        d["layers"], d["widths"] = tuple(d["layers"]), tuple(d["widths"])
        return cls(**d)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, width: int, stride: int):
        super().__init__()
        self.c1 = nn.Conv2d(cin, width, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(width)
        self.c2 = nn.Conv2d(width, width, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(width)
        self.down = None
        if stride != 1 or cin != width:
            self.down = nn.Sequential(nn.Conv2d(cin, width, 1, stride, bias=False), nn.BatchNorm2d(width))

    def forward(self, x):
        y = torch.relu(self.b1(self.c1(x)))
        y = self.b2(self.c2(y))
        return torch.relu(y + (x if self.down is None else self.down(x)))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int):
        super().__init__()
        out = width * 4
        self.c1 = nn.Conv2d(cin, width, 1, bias=False)
        self.b1 = nn.BatchNorm2d(width)
        self.c2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.b2 = nn.BatchNorm2d(width)
        self.c3 = nn.Conv2d(width, out, 1, bias=False)
        self.b3 = nn.BatchNorm2d(out)
        self.down = None
        if stride != 1 or cin != out:
            self.down = nn.Sequential(nn.Conv2d(cin, out, 1, stride, bias=False), nn.BatchNorm2d(out))

    def forward(self, x):
        y = torch.relu(self.b1(self.c1(x)))
        y = torch.relu(self.b2(self.c2(y)))
        y = self.b3(self.c3(y))
        return torch.relu(y + (x if self.down is None else self.down(x)))


class ResNet(nn.Module):
    """He et al. 2016 with a 4-channel stem; the last feature map is kept for Grad-CAM."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        block = BasicBlock if cfg.block == "basic" else Bottleneck
        self.stem = nn.Sequential(
            nn.Conv2d(cfg.in_channels, cfg.stem_width, 5, 2, 2, bias=False),
            nn.BatchNorm2d(cfg.stem_width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        stages, cin = [], cfg.stem_width
        for i, (n, w) in enumerate(zip(cfg.layers, cfg.widths, strict=False)):
            blocks = []
            for j in range(n):
                blocks.append(block(cin, w, 2 if (j == 0 and i > 0) else 1))
                cin = w * block.expansion
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.Sequential(*stages)
        self.out_channels = cin
        self.fc = nn.Linear(cin, cfg.vision_dim)
        self.feature_map: torch.Tensor | None = None

    def forward(self, x):
        f = self.stages(self.stem(x))
        self.feature_map = f
        return torch.relu(self.fc(f.mean(dim=(2, 3))))


def mlp(cin: int, hidden: int, cout: int, dropout: float) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, hidden), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(hidden, cout))


class ModelV2(nn.Module):
    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.cfg = cfg
        self.vision = ResNet(cfg)
        v, e, m, d = cfg.vision_dim, cfg.embed_dim, cfg.measure_dim, cfg.dropout
        self.lamp: LampReader | None = LampReader() if cfg.lamp else None
        q = CUE_DIM if cfg.lamp else 0  # the lamp cue, appended last to the inputs that read it
        self.conditioning = cfg.conditioning
        self.uses_language = cfg.conditioning in ("language", "memory")
        self.progress = self.junction = None
        self.measure = nn.Sequential(nn.Linear(1, m), nn.ReLU(inplace=True), nn.Linear(m, m), nn.ReLU(inplace=True))
        self.nlp = self.goal = self.branches = None
        if self.uses_language:
            self.nlp = nn.Sequential(nn.Linear(e, e), nn.ReLU(inplace=True))
        elif cfg.conditioning == "goal":
            self.goal = nn.Sequential(
                nn.Linear(GOAL_FEATURES, 64), nn.ReLU(inplace=True), nn.Linear(64, e), nn.ReLU(inplace=True)
            )
        else:
            e = 0
        self.command_embed = None
        branched = cfg.conditioning in ("command", "memory")
        if branched:
            # (steer, throttle, brake[, target speed]) per command, as Codevilla's branches
            shared = cfg.shared_target_speed
            self.branches = nn.ModuleList(mlp(v + m + q, 256, 3 if shared else 4, d) for _ in COMMAND_CLASSES)
            if shared:
                self.command_embed = nn.Embedding(len(COMMAND_CLASSES), 32)
        else:
            self.control = mlp(v + e + m + q, 256, 3, d)
        if cfg.conditioning == "memory":
            from sdv_control.policy.network.inputs import PROGRESS_DIM

            self.progress = nn.Sequential(nn.Linear(PROGRESS_DIM + cfg.plan_dim, PROGRESS_EMBED), nn.ReLU(inplace=True))
            self.junction = mlp(v, 128, 3, d)  # inside-junction, offers-left, offers-right logits
            self.command = mlp(v + e + PROGRESS_EMBED, 128, len(COMMAND_CLASSES), d)
        else:
            self.command = mlp(v + e, 128, len(COMMAND_CLASSES), d)
        self.light = None if cfg.lamp else mlp(v, 128, 1 + len(LIGHT_STATES), d)  # presence logit, state logits
        self.limit = mlp(v, 128, 1 + len(SPEED_LIMITS), d)  # presence logit, value logits
        self.speed = mlp(v, 128, 1, d)
        # the lamp's own say in the target speed: a small MLP over the cue alone, scaled by
        # the reader's P(light present) and added to the target head's output. Measured:
        # with the cue only appended to the 500-odd inputs of the target head, 100,000
        # samples of fine-tuning left its weights at half the others' and the target at
        # green lights where it was at red (3.4 m/s against the expert's 6.9). It reads
        # no image, and the measured speed only with adjust_reads_speed: given the speed and
        # not scaled by P(present), it learnt that a car standing still stays still (most
        # standstill frames wait at a red) and left cars standing far from any light (8 of
        # 60 blocked). Scaled, without a light it adds nothing; its last layer starts at
        # zero, so a policy given the lamp starts as it was.
        self.light_adjust = None
        if cfg.lamp:
            last = nn.Linear(64, 1)
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
            self.light_adjust = nn.Sequential(
                nn.Linear(CUE_DIM + (m if cfg.adjust_reads_speed else 0), 64),
                nn.ReLU(inplace=True),
                nn.Linear(64, 64),
                nn.ReLU(inplace=True),
                last,
            )
        if self.branches is None:
            self.target_speed = mlp(v + e + q, 128, 1, d)
        elif self.command_embed is not None:
            self.target_speed = mlp(v + 32 + q, 128, 1, d)

    def forward(
        self, image: torch.Tensor, speed: torch.Tensor, condition: Any, all_branches: bool = False
    ) -> dict[str, torch.Tensor]:
        """image (B, 4, H, W) as `features.image_tensor` makes it, speed (B,) m/s, and the
        condition: the instruction embedding (B, 128) for `language`, the goal features
        (B, 3) for `goal`, the command class index (B,) int64 for `command`, None for `none`;
        for `memory` a tuple (embedding (B, 128), progress features (B, 17, then the plan's
        cfg.plan_dim when the policy reads the plan), command class
        index (B,) or None): with None the branch is the command head's own choice.
        `all_branches` (branched policies) adds every branch's steer, throttle, brake and
        target speed, (B, commands) each under `branch_<name>`: the runner drives another
        branch than the command head's without a second pass through the vision block."""
        v = self.vision(image)
        m = self.measure((speed / SPEED_SCALE).unsqueeze(1))
        lamp = self.lamp(image) if self.lamp is not None else None
        light_cue = cue(lamp) if lamp is not None else None
        q = [] if light_cue is None else [light_cue]  # appended last to the inputs that read it
        parts = [v]
        if self.conditioning != "none" and condition is None:
            need = {
                "language": "an instruction embedding",
                "goal": "the goal features",
                "command": "the route planner's command",
                "memory": "an instruction embedding and the progress features",
            }[self.conditioning]
            raise ValueError(f"this policy is conditioned on {self.conditioning}: {need} is needed")
        choice = progress = None
        if self.progress is not None:
            condition, progress, choice = condition
        if self.nlp is not None:
            parts.append(self.nlp(condition))
        elif self.goal is not None:
            parts.append(self.goal(condition))
        vn = torch.cat(parts, 1)
        command_logits = (
            self.command(torch.cat([vn, self.progress(progress)], 1)) if self.progress is not None else self.command(vn)
        )
        if self.progress is not None:
            condition = command_logits.argmax(1) if choice is None else choice
        if self.branches is not None:
            out = torch.stack([b(torch.cat([v, m, *q], 1)) for b in self.branches], 1)  # (B, commands, 3|4)
            c = out[torch.arange(len(v)), condition.long()]
            target = (
                self.target_speed(torch.cat([v, self.command_embed(condition.long()), *q], 1))[:, 0]
                if self.command_embed is not None
                else c[:, 3]
            )
        else:
            c = self.control(torch.cat([vn, m, *q], 1))
            target = self.target_speed(torch.cat([vn, *q], 1))[:, 0]
        every_target = None  # (B, commands): each branch's target speed, before the light adjustment
        if all_branches and self.branches is not None:
            k = len(COMMAND_CLASSES)
            if self.command_embed is not None:
                ids = self.command_embed(torch.arange(k, device=v.device))
                rows = [v.unsqueeze(1).expand(-1, k, -1), ids.unsqueeze(0).expand(len(v), -1, -1)]
                rows += [t.unsqueeze(1).expand(-1, k, -1) for t in q]
                every_target = self.target_speed(torch.cat(rows, 2).flatten(0, 1))[:, 0].view(len(v), k)
            else:
                every_target = out[:, :, 3]
        if self.light_adjust is not None and light_cue is not None:
            a = torch.cat([light_cue, m], 1) if self.cfg.adjust_reads_speed else light_cue
            adjust = light_cue[:, 0] * self.light_adjust(a)[:, 0]
            target = target + adjust
            if every_target is not None:
                every_target = every_target + adjust[:, None]
        every: dict[str, torch.Tensor] = {}
        if every_target is not None:
            every = {
                "branch_steer": torch.tanh(out[:, :, 0]),
                "branch_throttle": torch.sigmoid(out[:, :, 1]),
                "branch_brake": torch.sigmoid(out[:, :, 2]),
                "branch_target_speed": torch.relu(every_target) * SPEED_SCALE,
            }
        limit = self.limit(v)
        extra: dict[str, torch.Tensor] = {}
        if lamp is not None:
            light_present, light_state = lamp["present_logit"], lamp["state_logits"]
            extra["light_distance_m"] = lamp["distance"] * LIGHT_RANGE_M
        else:
            assert self.light is not None
            light = self.light(v)
            light_present, light_state = light[:, 0], light[:, 1:]
        if self.junction is not None:
            j = self.junction(v)
            extra |= {"junction_logit": j[:, 0], "offers_left_logit": j[:, 1], "offers_right_logit": j[:, 2]}
        return (
            extra
            | every
            | {
                "steer": torch.tanh(c[:, 0]),
                "throttle": torch.sigmoid(c[:, 1]),
                "brake": torch.sigmoid(c[:, 2]),
                "command_logits": command_logits,
                "light_present_logit": light_present,
                "light_state_logits": light_state,
                "limit_present_logit": limit[:, 0],
                "limit_value_logits": limit[:, 1:],
                "speed": self.speed(v)[:, 0] * SPEED_SCALE,
                "target_speed": torch.relu(target) * SPEED_SCALE,
            }
        )


def agent_name(cfg: PolicyConfig) -> str:
    return AGENT_OF[cfg.conditioning]


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
