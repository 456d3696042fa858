"""sdv-landmark-data: frames of junction approaches with every building cell labelled,
for the landmark reader (landmark.py).

Why rendered and not read from the bags: the labels the reader needs (which building
each pixel shows, and whether that building stands at the junction ahead) come from the
render's body ids, which the bags do not keep; and rendering a pose is cheap (a few ms at
200x88), where driving to it is not. Poses: on every road lane that ends at a junction,
`--per-lane` points 2-35 m before its stop line, with a lateral offset (sd 0.35 m) and a
heading error (sd 3 degrees) like the policy's own; the town's weather drawn from the
training weathers per town. The buildings stand as in the episodes (town generation is
deterministic); NPCs are left out.

Per town one shard `FAMILY-SEED.npz` (written atomically, skipped when present: a stopped
run resumes): `rgb` (N, H, W, 3) uint8, `cells` (N, h, w, 6) int8: building (1), no
building (0) or mixed (-1), at the junction ahead (1 / 0 / -1), then the size, colour,
texture and type indices (-1 where no building), and `visible` (JSON per frame: every
building in view with its description, pixels and whether it stands at the junction),
and `turns` (N, 3) int8: whether the junction ahead offers a left, a right, a straight on
(the approach lane's connectors).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.readers.landmark import ATTRIBUTES, CELL, JUNCTION_RADIUS_M, TURNS

TRAIN_WEATHERS = ("clear_noon", "cloudy_noon", "wet_noon", "clear_sunset")
MAJORITY = 0.4  # a cell is a building's when that building covers this share of it
EMPTY = 0.1  # ... and no building's when all buildings together cover less


def parse_seeds(text: str) -> list[int]:
    """'0-99' or '0-9,20,30-31' -> seeds."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _footprint_distance(fp: tuple[float, float, float, float], x: float, y: float) -> float:
    dx = max(fp[0] - x, 0.0, x - fp[2])
    dy = max(fp[1] - y, 0.0, y - fp[3])
    return math.hypot(dx, dy)


def offered(town, lane) -> np.ndarray:
    """(3,) int8: whether the lane's junction offers a LEFT, a RIGHT, a STRAIGHT."""
    turns = {town.lanes[s].turn for s in lane.successors}
    return np.array([t in turns for t in TURNS], np.int8)


def approach_poses(town, per_lane: int, rng: np.random.Generator) -> list[tuple[float, float, float, int, np.ndarray]]:
    """(x, y, yaw, junction node, turns offered) on the road lanes that end at a junction."""
    from sdv_sim.town import LANE_STEP

    out = []
    for lane in town.lanes:
        if lane.kind != "road" or lane.node is None or town.nodes[lane.node].kind != "junction" or lane.length < 6:
            continue
        heads = lane.headings()
        for _ in range(per_lane):
            d = rng.uniform(2.0, min(35.0, lane.length - 1.0))
            i = int(np.clip(len(lane.points) - 1 - round(d / LANE_STEP), 0, len(lane.points) - 1))
            yaw = float(heads[i])
            off = rng.normal(0.0, 0.35)
            x = float(lane.points[i, 0]) - math.sin(yaw) * off
            y = float(lane.points[i, 1]) + math.cos(yaw) * off
            out.append((x, y, yaw + float(rng.normal(0.0, math.radians(3.0))), int(lane.node), offered(town, lane)))
    return out


def cell_labels(bid_map: np.ndarray, town, node: int) -> tuple[np.ndarray, list[dict]]:
    """(h, w, 6) int8 labels from a per-pixel building-id map (-1: no building), and the
    buildings in view."""
    H, W = bid_map.shape
    h, w = H // CELL, W // CELL
    ids, counts = np.unique(bid_map[bid_map >= 0], return_counts=True)
    jx, jy = town.nodes[node].x, town.nodes[node].y
    cells = np.full((h, w, 6), -1, np.int8)
    crop = bid_map[: h * CELL, : w * CELL]
    total = (crop >= 0).reshape(h, CELL, w, CELL).mean((1, 3))
    best = np.zeros((h, w))
    visible = []
    for b, n in zip(ids.tolist(), counts.tolist(), strict=False):
        bld = town.buildings[b]
        near = _footprint_distance(bld.footprint, jx, jy) <= JUNCTION_RADIUS_M
        visible.append({"description": bld.description, "pixels": int(n), "at_junction": bool(near)})
        share = (crop == b).reshape(h, CELL, w, CELL).mean((1, 3))
        take = (share >= MAJORITY) & (share > best)
        best = np.where(take, share, best)
        words = {"size": bld.size, "color": bld.color, "texture": bld.texture, "type": bld.type}
        cells[take, 0] = 1
        cells[take, 1] = int(near)
        for k, (name, vocab) in enumerate(ATTRIBUTES):
            cells[take, 2 + k] = vocab.index(words[name])
    cells[total < EMPTY, 0] = 0
    cells[total < EMPTY, 1] = 0
    return cells, visible


def render_town(family: str, seed: int, per_lane: int, width: int, height: int, out_dir: str) -> tuple[str, int]:
    """Render one town's shard; returns (path, frames)."""
    path = os.path.join(out_dir, f"{family}-{seed}.npz")
    if os.path.exists(path):
        with np.load(path) as z:
            return path, int(z["rgb"].shape[0])
    from sdv_sim.camera import CameraConfig
    from sdv_sim.postfx import apply_weather
    from sdv_sim.sim_env import EpisodeConfig, SimConfig, TownEnv

    rng = np.random.default_rng([seed, 0 if family == "dense" else 1, 77])
    weather_name = TRAIN_WEATHERS[int(rng.integers(len(TRAIN_WEATHERS)))]
    env = TownEnv(SimConfig(camera=CameraConfig(width=width, height=height)))
    try:
        env.reset(options=EpisodeConfig(family=family, town_seed=seed, weather=weather_name))
        town, scene = env.current_town, env.scene
        assert scene is not None
        lut = scene.building_of_uid
        rgbs, cells, visible, turns = [], [], [], []
        for k, (x, y, yaw, node, offers) in enumerate(approach_poses(town, per_lane, rng)):
            turns.append(offers)
            rgbf, depth, _, uids = scene.render(x, y, yaw, env.weather)
            rgbs.append(apply_weather(rgbf, depth, env.weather, k, seed))
            bid = np.full(uids.shape, -1, np.int32)
            for uid, b in lut.items():
                bid[uids == uid] = b
            c, v = cell_labels(bid, town, node)
            cells.append(c)
            visible.append(json.dumps(v))
    finally:
        env.close()
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, rgb=np.stack(rgbs), cells=np.stack(cells), visible=np.array(visible), turns=np.stack(turns))
    os.replace(tmp, path)
    return path, len(rgbs)


def load_shards(paths: list[str]) -> dict[str, np.ndarray]:
    """Every shard under the given folders (or files), concatenated."""
    files = []
    for p in paths:
        if os.path.isdir(p):
            files += sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".npz") and ".tmp" not in f)
        elif os.path.isfile(p):
            files.append(p)
        else:
            raise ValueError(f"no landmark data at {p} (make it with sdv-landmark-data)")
    if not files:
        raise ValueError(f"no landmark shards (*.npz) in {', '.join(paths)} (make them with sdv-landmark-data)")
    parts: dict[str, list[np.ndarray]] = {"rgb": [], "cells": [], "visible": [], "turns": []}
    for f in files:
        try:
            with np.load(f) as z:
                for k in parts:
                    parts[k].append(z[k])
        except Exception as exc:
            raise ValueError(f"{f} is not a landmark shard: {str(exc).splitlines()[0]}") from None
    return {k: np.concatenate(v) for k, v in parts.items()}


@one_line_errors("sdv-landmark-data")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-landmark-data", description=__doc__.split("\n\n")[0], formatter_class=HelpFormatter)
    ap.add_argument("--out", required=True, help="folder for the per-town shards")
    ap.add_argument("--families", nargs="+", default=["dense", "sparse"], help="town families")
    ap.add_argument("--town-seeds", default="0-299", help="e.g. 0-299 (training split) or 1000-1049 (validation)")
    ap.add_argument("--per-lane", type=int, default=2, help="poses per junction approach lane")
    ap.add_argument("--width", type=int, default=200, help="camera width, pixels")
    ap.add_argument("--height", type=int, default=88, help="camera height, pixels")
    ap.add_argument("--workers", type=int, default=2, help="worker processes")
    a = ap.parse_args(argv)
    try:
        return _run(a)
    except ValueError as exc:
        print(f"sdv-landmark-data: {exc}", file=sys.stderr)
        return 2


def _run(a: argparse.Namespace) -> int:
    from sdv_sim.splits import split_of
    from sdv_sim.town_generator import FAMILIES

    for f in a.families:
        if f not in FAMILIES:
            raise ValueError(f"unknown town family {f!r}; choose one of {', '.join(FAMILIES)}")
    seeds = parse_seeds(a.town_seeds)
    if len({split_of(s) for s in seeds}) > 1:
        raise ValueError(f"town seeds {a.town_seeds} span more than one split")
    os.makedirs(a.out, exist_ok=True)
    jobs = [(f, s) for s in seeds for f in a.families]
    from tqdm import tqdm

    t0, frames = time.perf_counter(), 0
    with ProcessPoolExecutor(max_workers=max(1, a.workers)) as ex:
        futs = [ex.submit(render_town, f, s, a.per_lane, a.width, a.height, a.out) for f, s in jobs]
        for fut in tqdm(futs, desc="landmark data", unit="town"):
            frames += fut.result()[1]
    print(json.dumps({"out": a.out, "towns": len(jobs), "frames": frames, "wall_s": round(time.perf_counter() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
