"""The stop-sign reader: a small full-resolution network that sees a stop sign ahead and
how far it stands (the rule that brings the car to a standstill before the sign's line,
waits and goes is rules/stop_sign.py).

Why a block of its own, and a rule rather than a head: a stop sign asks for a complete
stop (below 0.1 m/s within 10 m of the line, CARLA's rule, sdv_sim.infractions) and then
for the car to go on, and the one frame a Markovian policy sees at the line is the same
before and after the stop. The policies learned to slow for signs but never stopped:
stop-sign runs were the only infraction of 5 of the 11 unsafe endings of the wrong suite
(stage 6) and 6-9 per suite elsewhere. The expert does it with the map (it knows the
junction the sign belongs to); the policy has no map, so the reader gives the distance
while the sign is in view and the car's own odometry carries it to the line after the
sign has left the view (it does, a few metres before the line).

The network is the lamp reader's (lamp.py: full-resolution first convolutions, max-pools,
a coarse max map), reading the top `rows` of the frame: a stop sign's plate stands above
the horizon like a lamp, but lower and larger. Outputs: a stop sign within 25 m ahead
facing the car (logit) and its distance / 25 m. Trained on the bags' own frames, labelled
with the simulator's rule (sdv_sim.sim_env.sign_ahead) over the recorded poses.

Pure torch and numpy (no rclpy).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sdv_control.policy.readers.checkpoint import read_reader, save_reader
from sdv_control.policy.readers.lamp import LampConfig, LampReader

STOP_KIND = "sdv-stop-reader"
STOP_RANGE_M = 25.0


@dataclass(frozen=True)
class StopConfig(LampConfig):
    rows: int = 56  # a sign's plate 3-25 m ahead lies in rows 20-50 of the 88


class StopSignReader(LampReader):
    """(B, >=3, H, W) policy image tensor -> present logit (B,), distance / 25 m (B,)."""

    def __init__(self, cfg: StopConfig = StopConfig()):
        super().__init__(cfg)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        out = super().forward(image)
        return {"present_logit": out["present_logit"], "distance": out["distance"]}


def save(path: str, model: StopSignReader, extra: dict) -> None:
    save_reader(path, STOP_KIND, model, model.cfg.to_dict(), extra)


def load(path: str) -> tuple[StopSignReader, dict]:
    """A stop-reader checkpoint; anything else is refused in one line."""
    ck = read_reader(path, STOP_KIND, "stop")
    model = StopSignReader(StopConfig.from_dict(ck["config"]))
    model.load_state_dict(ck["state_dict"])
    return model, ck.get("extra", {})
