"""The policy as a function of one frame: what the `policy` node, the in-process closed
loop and the inference benchmark all call, so they cannot drift apart.

Every input is checked before the network sees it; a frame that fails a check gets a
full brake and a reason, never an exception (the node logs the reason and keeps serving).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from sdv_sim.dynamics import VehicleParams

from .checkpoint import DEFAULT_CHECKPOINT, load
from .features import from_numpy
from .model import COMMAND_CLASSES, LIGHT_STATES, SPEED_LIMITS

BRAKE = (0.0, 0.0, 1.0)
BRAKE_DEADBAND = 0.1   # predicted brake below this is released (a regressor never says exactly 0)
LONGITUDINAL = ("target_speed", "direct")
CAR = VehicleParams()


def pedals_for(target: float, v: float, horizon_s: float, vp: VehicleParams = CAR) -> tuple[float, float]:
    """Throttle and brake that change the speed from v to `target` over `horizon_s`, through
    the car's engine, brake and resistance figures (the expert's feedforward, without its
    route knowledge). Standing still with a target near zero holds the brake."""
    if target < 0.3 and v < 0.3:
        return 0.0, 0.6
    a_des = max(-7.0, min(2.5, (target - v) / horizon_s))
    resist = vp.rolling + vp.drag * v * v
    if a_des + resist >= 0.0:
        authority = vp.max_accel * max(0.05, 1.0 - v / vp.top_speed)
        return max(0.0, min(0.85, (a_des + resist) / authority)), 0.0
    return 0.0, max(0.0, min(1.0, -(a_des + resist) / vp.max_brake))


@dataclass
class PolicyOutput:
    steer: float
    throttle: float
    brake: float
    ok: bool = True
    reason: str = ""
    command: str = ""
    command_probs: dict[str, float] = field(default_factory=dict)
    light_present: float = 0.0
    light_state: str = ""
    light_probs: dict[str, float] = field(default_factory=dict)
    limit_present: float = 0.0
    limit_kmh: int = 0
    speed: float = 0.0
    target_speed: float = 0.0

    @property
    def control(self) -> tuple[float, float, float]:
        return self.steer, self.throttle, self.brake


def braking(reason: str) -> PolicyOutput:
    return PolicyOutput(*BRAKE, ok=False, reason=reason)


class PolicyRunner:
    def __init__(self, checkpoint: str = DEFAULT_CHECKPOINT, threads: int | None = None,
                 longitudinal: str = "target_speed"):
        """`longitudinal`: `target_speed` drives the pedals from the target-speed head
        (pedals_for), `direct` uses the control head's throttle and brake (thesis)."""
        if longitudinal not in LONGITUDINAL:
            raise ValueError(f"unknown longitudinal mode {longitudinal!r}; choose one of {', '.join(LONGITUDINAL)}")
        self.longitudinal = longitudinal
        if threads:
            torch.set_num_threads(threads)
        self.path = checkpoint
        self.model, self.info = load(checkpoint)
        self.model = self.model.to(memory_format=torch.channels_last)
        cfg = self.model.cfg
        self.height, self.width = cfg.height, cfg.width
        self.uses_language = self.model.uses_language
        self.encoder_identity: str | None = self.info.get("encoder_identity")
        self.embed_dim = cfg.embed_dim

    def check_embedding(self, embedding: np.ndarray | None, identity: str | None) -> str | None:
        """None when the embedding may be used, else why not."""
        if not self.uses_language:
            return None
        if embedding is None:
            return "no instruction yet"
        if identity is not None and self.encoder_identity and identity != self.encoder_identity:
            return (f"embedding from encoder {identity}, this policy was trained with encoder "
                    f"{self.encoder_identity}")
        if embedding.shape != (self.embed_dim,):
            return f"embedding of length {embedding.size}, expected {self.embed_dim}"
        if not np.all(np.isfinite(embedding)):
            return "embedding holds NaN or infinite values"
        return None

    @torch.inference_mode()
    def act(self, rgb: np.ndarray, seg7: np.ndarray, speed: float, embedding: np.ndarray | None,
            embedding_identity: str | None = None) -> PolicyOutput:
        """rgb (H, W, 3) uint8, seg7 (H, W) 7-class ids, speed m/s, embedding (128,)."""
        want = (self.height, self.width)
        if rgb is None or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            return braking(f"camera image must be (H, W, 3) uint8, got {getattr(rgb, 'shape', None)}")
        if rgb.shape[:2] != want:
            return braking(f"camera image is {rgb.shape[1]}x{rgb.shape[0]}, this policy takes {want[1]}x{want[0]}")
        if seg7 is None or seg7.shape != want:
            return braking(f"segmentation is {getattr(seg7, 'shape', None)}, expected {want}")
        try:
            speed = float(speed)
        except (TypeError, ValueError):
            return braking(f"speed {speed!r} is not a number")
        if not math.isfinite(speed):
            return braking("speed is NaN or infinite")
        why = self.check_embedding(embedding, embedding_identity)
        if why:
            return braking(why)
        emb = torch.from_numpy(np.asarray(embedding, np.float32))[None] if self.uses_language else None
        x = from_numpy(rgb, seg7).contiguous(memory_format=torch.channels_last)
        p = self.model(x, torch.tensor([speed], dtype=torch.float32), emb)
        steer, throttle, brake = float(p["steer"][0]), float(p["throttle"][0]), float(p["brake"][0])
        target = float(p["target_speed"][0])
        if self.longitudinal == "target_speed":
            throttle, brake = pedals_for(target, speed, self.model.cfg.target_horizon * 0.1)
        elif brake < BRAKE_DEADBAND:
            brake = 0.0
        cmd = torch.softmax(p["command_logits"][0], 0).tolist()
        light = torch.softmax(p["light_state_logits"][0], 0).tolist()
        limit = torch.softmax(p["limit_value_logits"][0], 0).tolist()
        return PolicyOutput(
            steer, throttle, brake,
            command=COMMAND_CLASSES[int(np.argmax(cmd))], command_probs=dict(zip(COMMAND_CLASSES, cmd)),
            light_present=float(torch.sigmoid(p["light_present_logit"][0])),
            light_state=LIGHT_STATES[int(np.argmax(light))], light_probs=dict(zip(LIGHT_STATES, light)),
            limit_present=float(torch.sigmoid(p["limit_present_logit"][0])),
            limit_kmh=SPEED_LIMITS[int(np.argmax(limit))], speed=float(p["speed"][0]), target_speed=target)
