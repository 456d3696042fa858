"""The driver-seat camera: intrinsics, mounting, and per-pixel rays in the car frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class CameraConfig:
    """Camera on the driver's side (left, for right-hand traffic), at a seated eye height.

    The thesis moved its camera to the driver seat so the car sees what a passenger
    would describe; `vfov_deg` is vertical, the horizontal FOV follows the aspect ratio.
    """

    width: int = 400
    height: int = 176
    vfov_deg: float = 45.0
    mount_forward: float = 0.2  # m ahead of the car centre
    mount_left: float = 0.4  # m to the left of the centre line
    mount_height: float = 1.25  # m above the road
    pitch_deg: float = -4.0  # negative looks down
    near: float = 0.1
    far: float = 150.0
    ground_range: float = 140.0  # the ground raster is drawn out to this distance

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ValueError(f"camera size {self.width}x{self.height} outside 16..4096")

    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan(math.tan(math.radians(self.vfov_deg) / 2) * self.aspect)

    @cached_property
    def axes_car(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """forward, right, up unit vectors of the camera in the car frame (x fwd, y left)."""
        p = math.radians(self.pitch_deg)
        fwd = np.array([math.cos(p), 0.0, math.sin(p)])
        right = np.array([0.0, -1.0, 0.0])
        up = np.cross(right, fwd)
        return fwd, right, up

    @cached_property
    def rays_car(self) -> np.ndarray:
        """(H, W, 3) ray directions through pixel centres, scaled so ray . forward = 1."""
        fwd, right, up = self.axes_car
        ty = math.tan(math.radians(self.vfov_deg) / 2)
        tx = ty * self.aspect
        u = (2 * (np.arange(self.width) + 0.5) / self.width - 1) * tx
        v = (1 - 2 * (np.arange(self.height) + 0.5) / self.height) * ty
        return fwd[None, None] + u[None, :, None] * right[None, None] + v[:, None, None] * up[None, None]

    @cached_property
    def ground(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels that see the ground: flat indices, car-frame ground points (N, 2), z-depth."""
        rays = self.rays_car.reshape(-1, 3)
        down = rays[:, 2] < -1e-6
        t = np.where(down, -self.mount_height / np.where(down, rays[:, 2], -1.0), np.inf)
        ok = down & (t < self.ground_range)
        idx = np.nonzero(ok)[0]
        pts = np.array([self.mount_forward, self.mount_left])[None] + t[idx, None] * rays[idx, :2]
        return idx, pts.astype(np.float64), t[idx].astype(np.float32)

    def pose_world(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eye position, forward and up vectors in the world for a car pose."""
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        eye = np.array([x, y, 0.0]) + rot @ np.array([self.mount_forward, self.mount_left, self.mount_height])
        fwd, _, up = self.axes_car
        return eye, rot @ fwd, rot @ up

    def intrinsics(self) -> tuple[float, float, float, float]:
        """fx, fy, cx, cy in pixels (pinhole, square pixels)."""
        fy = self.height / 2 / math.tan(math.radians(self.vfov_deg) / 2)
        return fy, fy, self.width / 2, self.height / 2
