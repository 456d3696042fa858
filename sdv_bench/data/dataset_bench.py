"""sdv-dataset-bench: dataset figures (a benchmark, not a test).

1. Collection throughput with 1 and 2 workers (the same episode list, into temporary
   folders), and bytes per frame on disk.
2. Reader throughput of BagDataset on a folder (random access, and a DataLoader with
   0 and 2 worker processes), against the samples/s of a CPU training step of the
   UNet segmenter that trains from these bags.
3. With --check, rosbags' own reader opens every bag and per-frame counts are compared.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Any

import numpy as np

from sdv_base.arguments import non_negative_int
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_sim.camera import CameraConfig


def collect_rate(workers: int, episodes: int, width: int, height: int) -> dict:
    exe = os.path.join(os.path.dirname(sys.executable), "sdv-collect")
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run(
            [
                exe,
                "--out",
                d,
                "--families",
                "dense",
                "--town-seeds",
                "0-4",
                "--episodes-per-family",
                str(episodes),
                "--workers",
                str(workers),
                "--width",
                str(width),
                "--height",
                str(height),
                "--seed",
                "9",
                "--domain-base",
                str(40 + 5 * workers),
            ],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-2000:])
        return json.loads(r.stdout.strip().splitlines()[-1])


def reader_rate(folder: str) -> dict:
    import torch
    from torch.utils.data import DataLoader

    from sdv_data.dataset import BagDataset

    t0 = time.perf_counter()
    ds = BagDataset(folder, progress=True)
    t_index = time.perf_counter() - t0
    t0 = time.perf_counter()
    BagDataset(folder)
    t_cached = time.perf_counter() - t0
    idx = np.random.default_rng(0).integers(0, len(ds), 3000)
    t0 = time.perf_counter()
    for i in idx:
        ds[int(i)]
    random_sps = len(idx) / (time.perf_counter() - t0)
    out = {
        "frames": len(ds),
        "episodes": len(ds.episodes),
        "index_build_s": round(t_index, 1),
        "index_cached_s": round(t_cached, 2),
        "random_access_samples_per_s": round(random_sps),
    }
    for nw in (0, 2):
        dl = DataLoader(ds, batch_size=32, shuffle=True, num_workers=nw, generator=torch.Generator().manual_seed(0))
        n, t0 = 0, time.perf_counter()
        for k, b in enumerate(dl):
            n += len(b["rgb"])
            if k == 60:
                break
        out[f"dataloader_{nw}_workers_samples_per_s"] = round(n / (time.perf_counter() - t0))
    return out


def training_step_rate(threads: int = 2, batch: int = 16) -> float:
    import torch
    from torch.nn import functional as F

    from sdv_perception.classes import NUM_CLASSES
    from sdv_perception.unet import UNet

    torch.set_num_threads(threads)
    m = UNet(NUM_CLASSES)
    opt = torch.optim.AdamW(m.parameters())
    x, y = torch.rand(batch, 3, 88, 200), torch.randint(0, NUM_CLASSES, (batch, 88, 200))
    for k in range(13):
        if k == 3:
            t0 = time.perf_counter()
        loss = F.cross_entropy(m(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return 10 * batch / (time.perf_counter() - t0)


@one_line_errors("sdv-dataset-bench")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-dataset-bench", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", default="bags/sample", help="folder of bags for the reader figures")
    ap.add_argument("--collect-episodes", type=non_negative_int, default=8, help="episodes per collection run (0 = skip)")
    ap.add_argument("--width", type=int, default=200, help="camera width of the generated episode, pixels")
    ap.add_argument("--height", type=int, default=88, help="camera height, pixels")
    ap.add_argument("--check", action="store_true", help="also check every frame decodes the same as written")
    a = ap.parse_args(argv)
    try:
        CameraConfig(width=a.width, height=a.height)
    except ValueError as exc:
        print(f"sdv-dataset-bench: {exc}", file=sys.stderr)
        return 2
    res: dict[str, Any] = {}
    if a.collect_episodes:
        for w in (1, 2):
            r = collect_rate(w, a.collect_episodes, a.width, a.height)
            res[f"collect_{w}_workers"] = r
            print(
                f"collection, {w} worker(s): {r['frames_per_s']} frames/s over {r['frames']} frames, "
                f"{r['bytes_per_frame']} bytes/frame",
                flush=True,
            )
    r = reader_rate(a.data)
    res["reader"] = r
    print(f"reader on {a.data}: {json.dumps(r)}", flush=True)
    sps = training_step_rate()
    res["unet_training_samples_per_s"] = round(sps, 1)
    print(
        f"UNet training step (batch 16, 2 threads): {sps:.1f} samples/s; the reader is "
        f"{r['random_access_samples_per_s'] / sps:.0f}x faster",
        flush=True,
    )
    if a.check:
        from pathlib import Path

        from sdv_bench.data.stats import check_bag

        bags = [p for p in Path(a.data).iterdir() if p.is_dir() and not p.name.startswith(".")]
        problems = {b.name: check_bag(b) for b in bags}
        bad = {k: v for k, v in problems.items() if v}
        print(f"rosbags check: {len(bags)} bags, {len(bad)} with problems {bad if bad else ''}")
        res["check_problems"] = bad
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
