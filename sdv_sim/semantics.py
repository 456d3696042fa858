"""Semantic class table shared by the simulator, the segmenter and the policy.

The ids are part of the dataset format: bags store class-id images, so changing an id
silently corrupts every recorded dataset. Add classes at the end only.
"""

from __future__ import annotations

from typing import Final

import numpy as np

UNLABELED: Final = 0  # sky and anything the renderer did not draw
ROAD: Final = 1  # drivable asphalt, junction boxes and driveways
LANE_MARKING: Final = 2  # centre, edge and stop lines painted on the road
SIDEWALK: Final = 3
BUILDING: Final = 4  # every part of a building: walls, roofs, porches, canopies, pumps
VEHICLE: Final = 5  # NPC cars (the ego car is not drawn in its own camera)
TRAFFIC_LIGHT: Final = 6  # light heads (housing and lamps)
TRAFFIC_SIGN: Final = 7  # speed-limit and stop sign faces
TERRAIN: Final = 8  # grass and verges
POLE: Final = 9  # posts that carry lights and signs

CLASS_NAMES: Final[tuple[str, ...]] = (
    "unlabeled",
    "road",
    "lane_marking",
    "sidewalk",
    "building",
    "vehicle",
    "traffic_light",
    "traffic_sign",
    "terrain",
    "pole",
)
NUM_CLASSES: Final = len(CLASS_NAMES)

# Colours for viewing segmentation (RGB), loosely after the CARLA / Cityscapes palette.
PALETTE: Final = np.array(
    [
        (0, 0, 0),  # unlabeled
        (128, 64, 128),  # road
        (157, 234, 50),  # lane_marking
        (244, 35, 232),  # sidewalk
        (70, 70, 70),  # building
        (0, 0, 142),  # vehicle
        (250, 170, 30),  # traffic_light
        (220, 220, 0),  # traffic_sign
        (107, 142, 35),  # terrain
        (153, 153, 153),  # pole
    ],
    dtype=np.uint8,
)


def colorize(semantic: np.ndarray) -> np.ndarray:
    """Class-id image (H, W) to an RGB picture (H, W, 3)."""
    return PALETTE[np.clip(semantic, 0, NUM_CLASSES - 1)]
