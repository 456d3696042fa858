"""sdv-cache-segmentation: the segmenter's own predictions for every frame of a bag
folder, stored beside the bag's decoded cache (`<root>/.cache/<bag>/seg_pred.npy`), so a
policy can be trained on the segmentation channel it will see in the loop rather than
on the ground truth. The predictions are tied to the segmenter checkpoint that made them
(`seg_pred.json`); a different checkpoint redoes them. Resumable: finished bags are
skipped.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time

import numpy as np
import torch

from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors

from .checkpoint import CheckpointError, load
from .segmenter_node import DEFAULT_CHECKPOINT


def file_digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


@one_line_errors("sdv-cache-segmentation")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-cache-segmentation", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", nargs="+", required=True, help="bag folders")
    ap.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="segmenter checkpoint (default: the shipped one)")
    ap.add_argument("--batch", type=int, default=64, help="frames per forward")
    ap.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    from tqdm import tqdm

    from sdv_data.dataset import BagDataset

    try:
        model, _ = load(a.checkpoint, inference=True)
    except CheckpointError as exc:
        print(f"sdv-cache-segmentation: {exc}")
        return 2
    key = {"segmenter": file_digest(a.checkpoint)}
    done = frames = 0
    t0 = time.perf_counter()
    for root in a.data:
        try:
            ds = BagDataset(root, progress=True)
        except FileNotFoundError as exc:
            print(f"sdv-cache-segmentation: {exc}")
            return 2
        for ep in tqdm(ds.episodes, desc=f"segment {root}", unit="bag"):
            cdir = ds.cache / ep.name
            kfile = cdir / "seg_pred.json"
            if kfile.exists() and json.loads(kfile.read_text()) == key and (cdir / "seg_pred.npy").exists():
                continue
            rgb = ep.arrays["rgb"]
            out = np.empty(rgb.shape[:3], np.uint8)
            with torch.inference_mode():
                for s in range(0, len(rgb), a.batch):
                    x = torch.from_numpy(np.ascontiguousarray(rgb[s : s + a.batch])).permute(0, 3, 1, 2).float() / 255.0
                    out[s : s + a.batch] = model(x.contiguous(memory_format=torch.channels_last)).argmax(1).numpy()
            tmp = cdir / "seg_pred.tmp.npy"
            np.save(tmp, out)
            os.replace(tmp, cdir / "seg_pred.npy")
            kfile.write_text(json.dumps(key))
            done += 1
            frames += len(rgb)
    wall = time.perf_counter() - t0
    print(
        json.dumps(
            {
                "bags_segmented": done,
                "frames": frames,
                "wall_s": round(wall, 1),
                "frames_per_s": round(frames / wall, 1) if frames else None,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
