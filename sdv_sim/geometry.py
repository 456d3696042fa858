"""Planar geometry used by town generation, collision checks and lane queries."""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def to_body_frame(px, py, x, y, yaw):
    """A map-frame point's (forward, left) offset in metres from a pose; works on arrays."""
    dx, dy = px - x, py - y
    c, s = np.cos(yaw), np.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy


def right_normal(d: np.ndarray) -> np.ndarray:
    """Unit normal to the right of heading d (right-hand traffic drives on this side)."""
    return np.array([d[1], -d[0]], dtype=float)


def resample_polyline(points: np.ndarray, step: float) -> np.ndarray:
    """Points along the polyline every `step` metres, keeping both ends."""
    seg = np.diff(points, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    s = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = s[-1]
    n = max(int(math.ceil(total / step)), 1)
    t = np.linspace(0.0, total, n + 1)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def quadratic_bezier(p0: np.ndarray, c: np.ndarray, p1: np.ndarray, n: int = 24) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * c + t**2 * p1


def line_intersection(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    """Intersection of lines p + t d and q + u e, or None when parallel."""
    den = d[0] * e[1] - d[1] * e[0]
    if abs(den) < 1e-9:
        return None
    t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / den
    return p + t * d


def obb_corners(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) of an oriented box centred at (x, y), counter-clockwise."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([x, y])


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex polygons given as (N, 2) corner arrays."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        axes = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        for ax in axes:
            pa = a @ ax
            pb = b @ ax
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def rect_corners(xmin: float, ymin: float, xmax: float, ymax: float) -> np.ndarray:
    return np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]], dtype=float)


def rects_overlap(a: tuple[float, float, float, float], b: tuple[float, float, float, float], margin: float = 0.0) -> bool:
    """Axis-aligned rectangles (xmin, ymin, xmax, ymax), optionally grown by margin."""
    return not (a[2] + margin <= b[0] or b[2] + margin <= a[0] or a[3] + margin <= b[1] or b[3] + margin <= a[1])


def point_polyline_distance(p: np.ndarray, pts: np.ndarray) -> tuple[float, int]:
    """Distance from p to the nearest sample of a densely sampled polyline, and its index."""
    d = np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1])
    i = int(np.argmin(d))
    return float(d[i]), i
