"""The segmenter's class table: the simulator's 10 classes merged into the thesis' 7.

Sky and terrain become `other` (neither is driven on nor obstructs); traffic lights,
traffic signs and their poles become `traffic_control` (thin, small, and what matters
about them is where they stand). A checkpoint stores this table; one trained for a
different table is refused.
"""

from __future__ import annotations

import numpy as np

from sdv_sim import semantics as sem

CLASS_NAMES: tuple[str, ...] = ("other", "road", "lane_marking", "sidewalk", "building", "vehicle", "traffic_control")
NUM_CLASSES = len(CLASS_NAMES)
SIM_TO_SEG = np.zeros(sem.NUM_CLASSES, np.uint8)
SIM_TO_SEG[[sem.UNLABELED, sem.TERRAIN]] = 0
SIM_TO_SEG[sem.ROAD] = 1
SIM_TO_SEG[sem.LANE_MARKING] = 2
SIM_TO_SEG[sem.SIDEWALK] = 3
SIM_TO_SEG[sem.BUILDING] = 4
SIM_TO_SEG[sem.VEHICLE] = 5
SIM_TO_SEG[[sem.TRAFFIC_LIGHT, sem.TRAFFIC_SIGN, sem.POLE]] = 6
PALETTE = np.array(
    [(70, 130, 180), (128, 64, 128), (157, 234, 50), (244, 35, 232), (70, 70, 70), (0, 0, 142), (250, 170, 30)], np.uint8
)


def merge(sim_ids: np.ndarray) -> np.ndarray:
    """Simulator class ids to segmenter class ids."""
    return SIM_TO_SEG[np.clip(sim_ids, 0, sem.NUM_CLASSES - 1)]


def colorize(ids: np.ndarray) -> np.ndarray:
    return PALETTE[np.clip(ids, 0, NUM_CLASSES - 1)]
