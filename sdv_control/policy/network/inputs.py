"""How camera and segmentation become the network's 4-channel input, in one place, so
that training, the node and the benchmark can never disagree.

Channels 0-2: RGB / 255 - 0.5. Channel 3: the segmentation channel, the 7-class id of
sdv_perception.classes (other 0, road 1, lane_marking 2, sidewalk 3, building 4,
vehicle 5, traffic_control 6) scaled to id / 6 - 0.5, so classes are distinct levels of
one plane (the thesis stacks the segmentation as one extra channel). At training time it
comes from the ground truth (sim ids merged to 7 classes) or from the segmenter's cached
predictions; in the loop it is the segmenter node's output.
"""

from __future__ import annotations

import numpy as np
import torch

from sdv_perception.classes import NUM_CLASSES
from sdv_sim.geometry import to_body_frame

# width of the memory policy's progress input (rules.progress.progress_features makes it;
# the network only needs its size, so it lives with the inputs, not with the rules)
PROGRESS_DIM = 17

SEG_SCALE = 1.0 / (NUM_CLASSES - 1)


def image_tensor(rgb: torch.Tensor, seg7: torch.Tensor) -> torch.Tensor:
    """rgb (B, 3, H, W) uint8 or float in [0, 1]; seg7 (B, H, W) integer 7-class ids ->
    (B, 4, H, W) float32."""
    x = rgb.float() / 255.0 if rgb.dtype == torch.uint8 else rgb.float()
    s = seg7.float().unsqueeze(1) * SEG_SCALE
    return torch.cat([x, s], 1) - 0.5


def from_numpy(rgb_hwc: np.ndarray, seg7_hw: np.ndarray) -> torch.Tensor:
    """One frame as the node receives it: (H, W, 3) uint8 and (H, W) class ids -> (1, 4, H, W)."""
    rgb = torch.from_numpy(np.array(rgb_hwc, np.uint8)).permute(2, 0, 1)[None]
    seg = torch.from_numpy(np.asarray(seg7_hw).astype(np.int64))[None]
    return image_tensor(rgb, seg)


GOAL_SCALE_M = 50.0


goal_in_car_frame = to_body_frame  # the goal's (forward, left) offset from the car


def goal_features(forward, left) -> np.ndarray:
    """The goal-conditional baseline's input: forward / 50 m, left / 50 m (each clipped to
    +-3) and the distance / 100 m (clipped to 3), so nearby goals are resolved finely and
    far ones still say which way. (N, 3) float32 for arrays, (3,) for scalars."""
    f, lft = np.asarray(forward, np.float64), np.asarray(left, np.float64)
    d = np.hypot(f, lft)
    out = np.stack(
        [np.clip(f / GOAL_SCALE_M, -3, 3), np.clip(lft / GOAL_SCALE_M, -3, 3), np.clip(d / (2 * GOAL_SCALE_M), 0, 3)], -1
    )
    return out.astype(np.float32)
