"""sdv_sim: procedural PyBullet towns, the ego car, sensors, traffic and infractions."""

from .camera import CameraConfig
from .sim_env import EpisodeConfig, Observation, SimConfig, TownEnv, validate_control
from .town import Town
from .town_generator import FAMILIES, generate_town
from .weather import HELDOUT_WEATHERS, PRESETS, TRAIN_WEATHERS

__all__ = [
    "CameraConfig",
    "EpisodeConfig",
    "Observation",
    "SimConfig",
    "TownEnv",
    "Town",
    "FAMILIES",
    "generate_town",
    "HELDOUT_WEATHERS",
    "PRESETS",
    "TRAIN_WEATHERS",
    "validate_control",
]
