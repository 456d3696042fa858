"""sdv-town-map: a town's top-down map and a camera montage, as PNG files."""

from __future__ import annotations

import argparse
import os
import sys

import cv2

from sdv_base.cli import HelpFormatter, one_line_errors


@one_line_errors("sdv-town-map")
def main(argv: list[str] | None = None) -> int:
    from .town_generator import FAMILIES
    from .weather import PRESETS

    ap = argparse.ArgumentParser(prog="sdv-town-map", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--family", default="dense", help=f"one of {', '.join(FAMILIES)}")
    ap.add_argument("--seed", type=int, default=0, help="town seed")
    ap.add_argument("--weather", default="clear_noon", help=f"one of {', '.join(PRESETS)}")
    ap.add_argument("--out", default="out/maps", help="output folder")
    ap.add_argument("--frames", type=int, default=4, help="camera montage rows (0 = no montage)")
    ap.add_argument("--width", type=int, default=400, help="camera image width, pixels")
    ap.add_argument("--height", type=int, default=176, help="camera image height, pixels")
    a = ap.parse_args(argv)
    try:
        from .town_generator import generate_town

        town = generate_town(a.family, a.seed)
        if a.weather not in PRESETS:
            raise ValueError(f"unknown weather {a.weather!r}; choose one of {', '.join(PRESETS)}")
        if a.frames > 0:
            from .camera import CameraConfig

            CameraConfig(width=a.width, height=a.height)  # refuses a size it cannot render, before any work
    except ValueError as exc:
        print(f"sdv-town-map: {exc}", file=sys.stderr)
        return 2
    from .town_map import draw_town, montage, save

    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, f"map_{town.name}.png")
    save(draw_town(town), path)
    print(f"wrote {path}")
    if a.frames > 0:
        from .camera import CameraConfig
        from .sim_env import EpisodeConfig, SimConfig, TownEnv

        env = TownEnv(SimConfig(camera=CameraConfig(width=a.width, height=a.height)))
        rows = []
        for k in range(a.frames):
            obs, _ = env.reset(options=EpisodeConfig(a.family, a.seed, k, a.weather, 6))
            for _ in range(5):
                obs, *_ = env.step(0.0, 0.0, 1.0)
            rows.append((obs.rgb, obs.depth, obs.semantic))
        env.close()
        img = montage(rows)
        mpath = os.path.join(a.out, f"montage_{town.name}_{a.weather}.png")
        cv2.imwrite(mpath, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        print(f"wrote {mpath}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
