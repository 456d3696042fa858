"""sdv-saliency: Grad-CAM maps (Selvaraju et al. 2017) of the policy's heads over chosen
frames of a bag, as in thesis Figures 5.16-5.18: where in the image the network looks
when it decides the traffic light's state, the speed limit's value and the low-level
command. The map is the ReLU of the last vision feature map weighted by the spatially
averaged gradient of the head's chosen logit, upsampled onto the RGB frame."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import cv2
import numpy as np
import torch

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.network.checkpoint import DEFAULT_CHECKPOINT, PolicyCheckpointError, load
from sdv_control.policy.network.inputs import image_tensor
from sdv_control.policy.network.model import COMMAND_CLASSES, LIGHT_STATES, SPEED_LIMITS

HEADS = {
    "light": ("light_state_logits", LIGHT_STATES),
    "limit": ("limit_value_logits", SPEED_LIMITS),
    "command": ("command_logits", COMMAND_CLASSES),
}


def grad_cam(model, x: torch.Tensor, speed: torch.Tensor, emb, head: str) -> tuple[np.ndarray, str]:
    """(H, W) map in [0, 1] for one frame, and the class the head chose."""
    key, names = HEADS[head]
    model.zero_grad()
    out = model(x.clone().requires_grad_(True), speed, emb)  # maps get gradients even where weights are frozen
    # a policy with the lamp reader answers the light head from the reader's own map
    lamp = getattr(model, "lamp", None)
    fmap = lamp.feature_map if head == "light" and lamp is not None else model.vision.feature_map
    fmap.retain_grad()
    logits = out[key][0]
    c = int(logits.argmax())
    logits[c].backward()
    w = fmap.grad[0].mean(dim=(1, 2))
    cam = torch.relu((w[:, None, None] * fmap[0]).sum(0)).detach().numpy()
    rows = lamp.cfg.rows if head == "light" and lamp is not None else x.shape[2]  # the reader sees the top rows
    cam = cv2.resize(cam, (x.shape[3], rows), interpolation=cv2.INTER_LINEAR)
    cam = np.pad(cam, ((0, x.shape[2] - rows), (0, 0)))
    return cam / (cam.max() + 1e-8), str(names[c])


def overlay(rgb: np.ndarray, cam: np.ndarray, label: str, scale: int = 3) -> np.ndarray:
    heat = cv2.applyColorMap((cam * 255).astype(np.uint8), cv2.COLORMAP_JET)[:, :, ::-1]
    blend = (0.55 * rgb + 0.45 * heat).astype(np.uint8)
    img = cv2.resize(blend, (rgb.shape[1] * scale, rgb.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    cv2.putText(img, label, (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.65, (255, 255, 255), 2)
    return img


@one_line_errors("sdv-saliency")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-saliency", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="policy checkpoint (default: the shipped one)")
    ap.add_argument("--bag", required=True, help="a bag folder (BagDataset root)")
    ap.add_argument("--frames", type=int, default=6, help="frames per head, chosen where the head has something to see")
    ap.add_argument("--heads", nargs="+", default=list(HEADS), choices=list(HEADS), help="heads whose saliency is drawn")
    ap.add_argument("--out", default="out/saliency", help="folder for the pictures")
    a = ap.parse_args(argv)
    try:
        model, info = load(a.checkpoint)
    except PolicyCheckpointError as exc:
        print(f"sdv-saliency: {exc}")
        return 2
    from sdv_data.dataset import BagDataset
    from sdv_language.classifier import DEFAULT_CHECKPOINT as ENC
    from sdv_language.encoder import embed_text
    from sdv_language.encoder import load as load_encoder
    from sdv_perception.classes import merge

    encoder, vocab, _ = load_encoder(ENC)
    try:
        ds = BagDataset(a.bag)
    except FileNotFoundError as exc:  # found by fuzzing the CLIs: was a traceback
        print(f"sdv-saliency: {exc}", file=sys.stderr)
        return 2
    if not len(ds):
        print(f"sdv-saliency: no frames in {a.bag}", file=sys.stderr)
        return 2
    if model.cfg.conditioning == "memory":
        from sdv_control.policy.training.policy import add_progress_labels

        add_progress_labels(ds, plan=model.cfg.plan_dim > 0)
    os.makedirs(a.out, exist_ok=True)
    rng = np.random.default_rng(0)
    written = []
    for head in a.heads:
        pool = []
        for e, ep in enumerate(ds.episodes):
            arr = ep.arrays
            mask = {
                "light": np.asarray(arr["tl_present"]) > 0,
                "limit": np.asarray(arr["sl_present"]) > 0,
                "command": np.isin(np.asarray(arr["command"]), (1, 2, 3)),
            }[head]
            pool += [(e, int(k)) for k in np.nonzero(mask)[0]]
        if not pool:
            print(f"no frames for the {head} head in {a.bag}")
            continue
        pick = [pool[i] for i in sorted(rng.choice(len(pool), min(a.frames, len(pool)), replace=False))]
        tiles = []
        for e, k in pick:
            ep = ds.episodes[e]
            rgb = np.array(ep.arrays["rgb"][k])
            seg = merge(ep.arrays["semantic"][k])
            x = image_tensor(torch.from_numpy(rgb).permute(2, 0, 1)[None], torch.from_numpy(seg.astype(np.int64))[None])
            emb: Any = (
                torch.from_numpy(embed_text(encoder, vocab, ep.meta.get("instruction_text", "")))[None]
                if model.uses_language
                else None
            )
            if model.cfg.conditioning == "memory":  # the progress the route gives at that frame
                emb = (emb, torch.from_numpy(np.asarray(ep.arrays["progress"][k]))[None], None)
            cam, label = grad_cam(model, x, torch.tensor([float(ep.arrays["speed"][k])]), emb, head)
            tiles.append(overlay(rgb, cam, f"{head}: {label}"))
        grid = np.concatenate(
            [
                np.concatenate(tiles[i : i + 2], 1)
                if i + 1 < len(tiles)
                else np.concatenate([tiles[i], np.zeros_like(tiles[i])], 1)
                for i in range(0, len(tiles), 2)
            ],
            0,
        )
        path = os.path.join(a.out, f"saliency_{head}.png")
        cv2.imwrite(path, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
        written.append(path)
    print(json.dumps({"written": written}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
