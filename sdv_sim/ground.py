"""The ground: a top-down raster of the town's surface, and its projection into a camera.

TinyRenderer is slow on large triangles near the camera and draws everything, so the
flat ground (grass, sidewalks, asphalt, painted lines) is not a PyBullet body. It is a
10 cm raster painted once per town and ray-cast into the camera per frame: because the
car stays flat and the camera is rigidly mounted, each below-horizon pixel sees a fixed
ground point in the car frame, so a frame costs one 2D rotation and one gather. PyBullet
draws everything that stands on the ground; wherever it drew nothing, the ground (or
the sky) shows. This is exact occlusion for a flat world, since every body stands on it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from . import semantics as sem
from .town import LANE_WIDTH, NODE_HALF_SIZE, ROAD_HALF_WIDTH, SIDEWALK_WIDTH, Town
from .weather import Weather

RES = 0.1  # m per raster cell

# Raster surface codes and what the segmentation calls them.
G_TERRAIN, G_ROAD, G_WHITE, G_SIDEWALK, G_DRIVEWAY, G_YELLOW = range(6)
G_TO_CLASS = np.array([sem.TERRAIN, sem.ROAD, sem.LANE_MARKING, sem.SIDEWALK, sem.ROAD, sem.LANE_MARKING], dtype=np.uint8)
G_DRIVABLE = np.array([False, True, True, False, False, True])
G_RGB = np.array([(78, 118, 52), (78, 78, 82), (225, 225, 220), (168, 164, 158), (92, 90, 88), (222, 188, 60)], dtype=np.float32)


class GroundMap:
    def __init__(self, town: Town):
        self.town = town
        x0, y0, x1, y1 = town.bounds
        self.origin = (x0, y0)
        self.w = int(math.ceil((x1 - x0) / RES))
        self.h = int(math.ceil((y1 - y0) / RES))
        self.raster = np.full((self.h, self.w), G_TERRAIN, np.uint8)
        self._paint()
        rng = np.random.default_rng(town.seed)
        self.noise: np.ndarray = cv2.GaussianBlur(rng.normal(1.0, 0.06, (256, 256)).astype(np.float32), (3, 3), 0)

    # --- painting ----------------------------------------------------------------------
    def _px(self, x: float, y: float) -> tuple[int, int]:
        return int(round((x - self.origin[0]) / RES)), int(round((y - self.origin[1]) / RES))

    def _rect(self, x0, y0, x1, y1, code) -> None:
        a, b = self._px(min(x0, x1), min(y0, y1))
        c, d = self._px(max(x0, x1), max(y0, y1))
        self.raster[max(b, 0) : max(d, 0), max(a, 0) : max(c, 0)] = code

    def _line(self, p0, p1, width: float, code) -> None:
        """A painted stripe of `width` metres between two world points."""
        d = np.subtract(p1, p0)
        n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9) * width / 2
        poly = np.array([p0 + n, p1 + n, p1 - n, p0 - n])
        pix = np.stack([(poly[:, 0] - self.origin[0]) / RES, (poly[:, 1] - self.origin[1]) / RES], 1)
        cv2.fillConvexPoly(self.raster, np.round(pix * 4).astype(np.int32), int(code), shift=2)

    def _paint(self) -> None:
        t = self.town
        walk = ROAD_HALF_WIDTH + SIDEWALK_WIDTH
        for road in t.roads:
            xs, ys = (road.start[0], road.end[0]), (road.start[1], road.end[1])
            self._rect(min(xs) - walk, min(ys) - walk, max(xs) + walk, max(ys) + walk, G_SIDEWALK)
        for node in t.nodes:
            h = NODE_HALF_SIZE + SIDEWALK_WIDTH
            self._rect(node.x - h, node.y - h, node.x + h, node.y + h, G_SIDEWALK)
        for b in t.buildings:
            if b.driveway:
                self._rect(*b.driveway, G_DRIVEWAY)
        for road in t.roads:
            xs, ys = (road.start[0], road.end[0]), (road.start[1], road.end[1])
            r = ROAD_HALF_WIDTH
            self._rect(min(xs) - r, min(ys) - r, max(xs) + r, max(ys) + r, G_ROAD)
        for node in t.nodes:
            h = NODE_HALF_SIZE
            self._rect(node.x - h, node.y - h, node.x + h, node.y + h, G_ROAD)
            # A side with no arm is a kerb: the box edge becomes sidewalk again.
            for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
                if (dx, dy) not in node.arms:
                    cx, cy = node.x + dx * (h - 0.5), node.y + dy * (h - 0.5)
                    hw = 0.5 if dx else h
                    hh = h if dx else 0.5
                    self._rect(cx - hw, cy - hh, cx + hw, cy + hh, G_SIDEWALK)
        # Markings: solid white edge lines, dashed yellow centre line, stop lines.
        for road in t.roads:
            d = road.direction
            n = np.array([-d[1], d[0]])
            s, e = np.array(road.start), np.array(road.end)
            for side in (1, -1):
                off = n * side * (ROAD_HALF_WIDTH - 0.3)
                self._line(s + off, e + off, 0.15, G_WHITE)
            L = road.length
            for a0 in np.arange(1.0, L - 1.0, 6.0):
                a1 = min(a0 + 3.0, L - 1.0)
                self._line(s + d * a0, s + d * a1, 0.15, G_YELLOW)
        for lane in t.lanes:
            if lane.kind == "road" and lane.node is not None and t.nodes[lane.node].kind == "junction":
                p = lane.points[-1]
                d = lane.points[-1] - lane.points[-2]
                d /= np.linalg.norm(d)
                n = np.array([d[1], -d[0]])
                c = p - d * 0.3
                self._line(c - n * (LANE_WIDTH / 2 - 0.1), c + n * (LANE_WIDTH / 2 - 0.2), 0.4, G_WHITE)

    # --- queries -----------------------------------------------------------------------
    def code_at(self, x: float, y: float) -> int:
        i, j = self._px(x, y)
        if 0 <= i < self.w and 0 <= j < self.h:
            return int(self.raster[j, i])
        return G_TERRAIN

    def is_drivable(self, x: float, y: float) -> bool:
        return bool(G_DRIVABLE[self.code_at(x, y)])

    def sample(self, xy: np.ndarray) -> np.ndarray:
        """Surface codes at world points (N, 2); off the map is terrain."""
        i = np.floor((xy[:, 0] - self.origin[0]) / RES).astype(np.int64)
        j = np.floor((xy[:, 1] - self.origin[1]) / RES).astype(np.int64)
        ok = (i >= 0) & (i < self.w) & (j >= 0) & (j < self.h)
        out = np.full(len(xy), G_TERRAIN, np.uint8)
        out[ok] = self.raster[j[ok], i[ok]]
        return out

    def surface_rgb(self, codes: np.ndarray, xy: np.ndarray, weather: Weather) -> np.ndarray:
        """Colour of ground points: base colour per surface, grain, and wetness."""
        base = G_RGB.copy()
        if weather.wetness > 0:
            wet = np.array([1.0 - 0.45 * weather.wetness] * 3, np.float32)
            wet[2] += 0.08 * weather.wetness
            base[[G_ROAD, G_DRIVEWAY]] *= wet
            base[G_SIDEWALK] *= 1.0 - 0.25 * weather.wetness
        ni = np.floor(xy[:, 0] / RES).astype(np.int64) & 255
        nj = np.floor(xy[:, 1] / RES).astype(np.int64) & 255
        return base[codes] * self.noise[nj, ni, None]

    def top_down(self) -> np.ndarray:
        """RGB picture of the raster (north up), for maps."""
        img = G_RGB[self.raster].astype(np.uint8)
        return img[::-1]
