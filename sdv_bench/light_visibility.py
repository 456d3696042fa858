"""Can the driver's camera see the light it must obey? Measured on recorded episodes.

Every policy here runs red lights and, once it does stop at one, often never pulls away
(blocked): the light-state heads stay at 0.60-0.82. This projects the governing light's
lamps (town regenerated from the episode's seed, the car's recorded pose, the camera's
mounting and intrinsics) into the frame, per distance to the stop line, and says how
often the lamp is inside the image and how many pixels tall it is there, for each head of
the light: the near one on the right-hand corner before the junction, and the far one
across it (added because the near one leaves the frame before the car reaches the line).
Poses come from the bag, the heads from today's town generator, so bags recorded before
the far head existed still answer where it would have been seen.

    python -m sdv_bench.light_visibility --data bags/policy_val [--out docs/light_at_stop_line.png]
        [--checkpoint memory.pt ...]

With `--checkpoint`, the policy's light-state head is scored on the same frames, per
distance and while waiting at the line: whether it can read a light it can see. With
`--colour-test`, so is a fixed rule that only counts saturated red / yellow / green pixels
inside the ground-truth traffic-light mask: whether the state is in the pixels at all.
With `--probe-data DIR`, a linear probe is fitted on a checkpoint's frozen vision features
of those bags and scored here: whether the features still hold the state at all.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_sim.camera import CameraConfig

LAMP_Z = 4.45  # the red lamp's centre, m above the road (sdv_sim.scene)
LAMP_M = 0.30
BINS = ((0.0, 3.0), (3.0, 8.0), (8.0, 15.0), (15.0, 25.0))


def governing_light(town, x: float, y: float, yaw: float, distance: float):
    """The light facing the car whose stop line lies `distance` ahead (the ground truth's)."""
    hx, hy = math.cos(yaw), math.sin(yaw)
    best, err = None, 3.0
    for lt in town.lights:
        if lt.facing[0] * hx + lt.facing[1] * hy > -0.7:
            continue
        d = math.hypot(lt.stop_line[0] - x, lt.stop_line[1] - y)
        if abs(d - distance) < err:
            best, err = lt, abs(d - distance)
    return best


def project(cam: CameraConfig, x: float, y: float, yaw: float, p: np.ndarray) -> tuple[float, float, float] | None:
    """Pixel (u, v) and depth of world point p, or None behind the camera."""
    eye, fwd, up = cam.pose_world(x, y, yaw)
    right = np.cross(fwd, up)
    d = p - eye
    z = float(d @ fwd)
    if z <= 0.1:
        return None
    fx, fy, cx, cy = cam.intrinsics()
    return cx + fx * float(d @ right) / z, cy - fy * float(d @ up) / z, z


HEADS = ("near", "far", "either")


def _heads_in_view(cam: CameraConfig, fx: float, x: float, y: float, yaw: float, lt) -> tuple[tuple, tuple]:
    """Per head (near, far, either): the red lamp inside the frame, and its height in px."""
    seen, size = [], []
    for px, py in lt.poles:
        lamp = np.array([px + lt.facing[0] * 0.21, py + lt.facing[1] * 0.21, LAMP_Z])
        pr = project(cam, x, y, yaw, lamp)
        seen.append(pr is not None and 0 <= pr[0] < cam.width and 0 <= pr[1] < cam.height)
        size.append(fx * LAMP_M / pr[2] if pr is not None else 0.0)
    if len(seen) == 1:
        seen.append(False)
        size.append(0.0)
    either = seen[0] or seen[1]
    return (seen[0], seen[1], either), (
        size[0],
        size[1],
        max(z for s, z in zip(seen, size, strict=False) if s) if either else 0.0,
    )


def _summary(v: list) -> dict:
    out: dict = {"frames": len(v)}
    for h, name in enumerate(HEADS):
        shown = [z[h] for s, z in v if s[h]]
        out[name] = {
            "lamp_in_view": round(float(np.mean([s[h] for s, _ in v])), 3) if v else None,
            "lamp_px_when_in_view": round(float(np.mean(shown)), 1) if shown else None,
        }
    return out


def measure(data: list[str]) -> tuple[dict, list]:
    from sdv_data.dataset import BagDataset
    from sdv_sim.town_generator import generate_town

    ds = BagDataset(data)
    rows: dict[str, list] = {f"{a:.0f}-{b:.0f} m": [] for a, b in BINS}
    standing_red = []
    towns: dict = {}
    for ep in ds.episodes:
        a = ep.arrays
        fam, seed = ep.meta["town"]["family"], int(ep.meta["town"]["seed"])
        town = towns.setdefault((fam, seed), generate_town(fam, seed))
        w, h = ep.meta.get("camera", [200, 88])
        cam = CameraConfig(width=int(w), height=int(h))
        fx = cam.intrinsics()[0]
        for i in np.nonzero(np.asarray(a["tl_present"]) == 1)[0]:
            dist = float(a["tl_distance"][i])
            x, y, yaw = float(a["x"][i]), float(a["y"][i]), float(a["yaw"][i])
            lt = governing_light(town, x, y, yaw, dist)
            if lt is None:
                continue
            seen, size = _heads_in_view(cam, fx, x, y, yaw, lt)
            for (lo, hi), key in zip(BINS, rows, strict=False):
                if lo <= dist < hi:
                    rows[key].append((seen, size))
            if int(a["tl_state"][i]) == 1 and float(a["speed"][i]) < 0.1:
                standing_red.append((ep, int(i), seen))
    table = {k: _summary(v) for k, v in rows.items()}
    seen_red = [s for *_, s in standing_red]
    table["standing at a red light"] = {"frames": len(seen_red)} | {
        name: {"lamp_in_view": round(float(np.mean([s[h] for s in seen_red])), 3) if seen_red else None}
        for h, name in enumerate(HEADS)
    }
    return table, standing_red


WAITING = "waiting at the line (under 3 m, stopped)"


def _per_distance(ok: np.ndarray, dist: np.ndarray, speed: np.ndarray) -> dict:
    """Frames and accuracy of per-frame verdicts `ok` per distance bin and while waiting."""
    masks = [(f"{lo:.0f}-{hi:.0f} m", (dist >= lo) & (dist < hi)) for lo, hi in BINS]
    masks.append((WAITING, (dist < 3.0) & (speed < 0.1)))
    return {
        key: {"frames": int(m.sum()), "state_accuracy": round(float(ok[m].mean()), 3) if m.any() else None} for key, m in masks
    }


def _lit_frames(ep, stride: int) -> np.ndarray:
    """Every `stride`-th frame of an episode with a governing light within 25 m."""
    return np.nonzero(np.asarray(ep.arrays["tl_present"]) == 1)[0][::stride]


def _vision_features(model, data: list[str], stride: int, max_episodes: int | None = None, features=None):
    """Frozen vision features (or what `features` makes of the image tensor) of every
    `stride`-th lit frame: (X, state 0..2, distance, speed)."""
    import torch

    from sdv_control.policy.network.inputs import image_tensor
    from sdv_data.dataset import BagDataset
    from sdv_perception.classes import merge

    xs, ys, ds_, ss = [], [], [], []
    for ep in BagDataset(data).episodes[:max_episodes]:
        a = ep.arrays
        idx = _lit_frames(ep, stride)
        if len(idx) == 0:
            continue
        rgb = torch.from_numpy(np.stack([a["rgb"][i] for i in idx])).permute(0, 3, 1, 2)
        seg = torch.from_numpy(np.stack([merge(a["semantic"][i]) for i in idx]).astype(np.int64))
        with torch.no_grad():
            xs.append((features or model.vision)(image_tensor(rgb, seg)))
        ys.append(torch.from_numpy(np.asarray(a["tl_state"])[idx].astype(np.int64) - 1))
        ds_.append(np.asarray(a["tl_distance"])[idx])
        ss.append(np.asarray(a["speed"])[idx])
    if not xs:
        raise ValueError(f"no frame with a traffic light in {', '.join(data)}")
    return torch.cat(xs), torch.cat(ys), np.concatenate(ds_), np.concatenate(ss)


def light_head_accuracy(path: str, data: list[str], stride: int = 2) -> dict:
    """Light-state accuracy (red / yellow / green) of a policy checkpoint on frames with a
    governing light, per distance to the line, on the ground-truth segmentation channel."""
    import torch

    from sdv_control.policy.network.checkpoint import load

    model, _ = load(path)
    if getattr(model, "lamp", None) is not None:  # the light head is the lamp reader's
        return lamp_accuracy(model.lamp, data, stride)
    head = model.light
    assert head is not None  # a policy without the lamp reader has its own light head
    x, y, dist, speed = _vision_features(model, data, stride)
    with torch.no_grad():
        ok = (head(x)[:, 1:].argmax(1) == y).numpy()
    return _per_distance(ok, dist, speed)


def lamp_accuracy(reader, data: list[str], stride: int = 2) -> dict:
    """Light-state accuracy of a lamp reader (sdv_control.policy.readers.lamp: a checkpoint path or
    the module) per distance, as the policies' heads are scored."""
    if isinstance(reader, str):
        from sdv_control.policy.readers.lamp import load as load_lamp

        reader = load_lamp(reader)[0]
    reader.eval()
    x, y, dist, speed = _vision_features(None, data, stride, features=lambda im: reader(im)["state_logits"])
    return _per_distance((x.argmax(1) == y).numpy(), dist, speed)


def linear_probe_accuracy(path: str, train: list[str], data: list[str], steps: int = 400) -> dict:
    """A linear light-state classifier on the checkpoint's frozen vision features, fitted on
    `train` (every 6th lit frame of at most 200 episodes) and scored on `data` per distance."""
    import torch

    from sdv_control.policy.network.checkpoint import load

    model, _ = load(path)
    torch.manual_seed(0)
    xt, yt, _, _ = _vision_features(model, train, 6, 200)
    xv, yv, dv, sv = _vision_features(model, data, 2)
    mu, sd = xt.mean(0), xt.std(0) + 1e-6
    lin = torch.nn.Linear(xt.shape[1], 3)
    opt = torch.optim.Adam(lin.parameters(), 1e-2, weight_decay=1e-4)
    for _ in range(steps):
        opt.zero_grad()
        torch.nn.functional.cross_entropy(lin((xt - mu) / sd), yt).backward()
        opt.step()
    with torch.no_grad():
        ok = (lin((xv - mu) / sd).argmax(1) == yv).numpy()
        fit = float((lin((xt - mu) / sd).argmax(1) == yt).float().mean())
    out: dict[str, Any] = {"fitted_frames": len(yt), "accuracy_on_fitted_frames": round(fit, 3)}
    return out | _per_distance(ok, dv, sv)


def lamp_colour_state(rgb: np.ndarray, light_mask: np.ndarray) -> int:
    """1 red, 2 yellow, 3 green (dataset tl_state) from the lit pixels inside a light mask;
    red when nothing is lit (the commonest state where a car waits)."""
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    counts = [
        int(np.sum(light_mask & (r - np.maximum(g, b) > 50) & (g < 90))),
        int(np.sum(light_mask & (r > 110) & (g > 90) & (b < 60))),
        int(np.sum(light_mask & (g - np.maximum(r, b) > 40))),
    ]
    return 1 + int(np.argmax(counts)) if max(counts) > 0 else 1


MASKS = ("light", "traffic_control", "predicted")


def colour_test_accuracy(data: list[str], stride: int = 2, mask: str = "light", segmenter: str | None = None) -> dict:
    """Accuracy of `lamp_colour_state` per distance, inside the ground-truth light mask
    (`light`), the segmenter's class (`traffic_control`: lights, signs and poles, from the
    ground truth) or that class as the shipped segmenter predicts it (`predicted`), which
    is what a car could compute at run time."""
    from sdv_data.dataset import BagDataset
    from sdv_perception.classes import SIM_TO_SEG, merge
    from sdv_sim import semantics as sem

    if mask not in MASKS:
        raise ValueError(f"mask {mask!r}: choose one of {', '.join(MASKS)}")
    tc = int(SIM_TO_SEG[sem.TRAFFIC_LIGHT])
    model = None
    if mask == "predicted":
        import os

        import torch

        import sdv_perception
        from sdv_perception.checkpoint import load

        shipped = os.path.join(os.path.dirname(sdv_perception.__file__), "checkpoints", "segmenter.pt")
        model, _ = load(segmenter or shipped, inference=True)
    ok, dist, speed = [], [], []
    for ep in BagDataset(data).episodes:
        a = ep.arrays
        idx = _lit_frames(ep, stride)
        if len(idx) == 0:
            continue
        if model is not None:
            with torch.inference_mode():
                x = torch.from_numpy(np.stack([a["rgb"][i] for i in idx])).permute(0, 3, 1, 2).float() / 255.0
                masks = model(x.contiguous(memory_format=torch.channels_last)).argmax(1).numpy() == tc
        elif mask == "light":
            masks = np.stack([a["semantic"][i] == sem.TRAFFIC_LIGHT for i in idx])
        else:
            masks = np.stack([merge(a["semantic"][i]) == tc for i in idx])
        ok += [lamp_colour_state(a["rgb"][i], masks[j]) == int(a["tl_state"][i]) for j, i in enumerate(idx)]
        dist.append(np.asarray(a["tl_distance"])[idx])
        speed.append(np.asarray(a["speed"])[idx])
    if not ok:
        raise ValueError(f"no frame with a traffic light in {', '.join(data)}")
    return _per_distance(np.array(ok), np.concatenate(dist), np.concatenate(speed))


SPEED_ROWS = (
    ("red, waiting at the line", 1, 0.0, 3.0, "stopped"),
    ("red, 0-3 m, moving", 1, 0.0, 3.0, "moving"),
    ("red, 3-8 m, moving", 1, 3.0, 8.0, "moving"),
    ("red, 8-15 m, moving", 1, 8.0, 15.0, "moving"),
    ("red, 15-25 m, moving", 1, 15.0, 25.0, "moving"),
    ("green, waiting at the line", 3, 0.0, 3.0, "stopped"),
    ("green, 3-15 m, moving", 3, 3.0, 15.0, "moving"),
    ("no light in range, moving", 0, 0.0, 0.0, "moving"),
)


def target_speed_by_light(path: str, data: list[str], per_row: int = 300, seed: int = 0) -> dict:
    """Open loop on the expert's frames: the policy's target speed (what drives its pedals)
    beside the expert's own speed 1 s later, per light state and distance to the line.
    A policy that reads the light brakes harder at red than at green at the same place;
    one that does not slows for every light alike. Up to `per_row` frames per row."""
    import torch

    from sdv_control.policy.network.checkpoint import load
    from sdv_control.policy.network.inputs import image_tensor
    from sdv_control.policy.training.policy import add_progress_labels, batch, episode_embeddings, frame_set
    from sdv_data.dataset import BagDataset
    from sdv_language.classifier import DEFAULT_CHECKPOINT
    from sdv_language.encoder import load as load_encoder

    model, _ = load(path)
    model.eval()
    cond = model.cfg.conditioning
    ds = BagDataset(data)
    if cond == "memory":
        add_progress_labels(ds, plan=model.cfg.plan_dim > 0)
    enc, vocab = load_encoder(DEFAULT_CHECKPOINT)[:2]
    emb = episode_embeddings(ds, range(len(ds.episodes)), enc, vocab)
    fs = frame_set(ds, range(len(ds.episodes)), "all")
    cat = lambda k: np.concatenate([np.asarray(e.arrays[k]) for e in ds.episodes])  # noqa: E731
    present, state, dist, speed = cat("tl_present") == 1, cat("tl_state"), cat("tl_distance"), cat("speed")
    rng = np.random.default_rng(seed)
    out = {}
    for name, st, lo, hi, motion in SPEED_ROWS:
        moving = speed > 1.0 if motion == "moving" else speed < 0.3
        sel = moving & ((present & (state == st) & (dist >= lo) & (dist < hi)) if st else ~present)
        if not sel.any():
            continue
        idx = rng.choice(np.nonzero(sel)[0], min(per_row, int(sel.sum())), replace=False)
        b = batch(fs, idx, model.cfg.seg_source, emb, conditioning=cond)
        x = image_tensor(b["rgb"], b["seg"])
        condition = {
            "memory": (b.get("embedding"), b.get("progress"), b.get("command_index")),
            "language": b.get("embedding"),
            "command": b.get("command_index"),
            "goal": b.get("goal"),
            "none": None,
        }[cond]
        with torch.no_grad():
            p = model(x, b["speed"], condition)
        out[name] = {
            "frames": len(idx),
            "speed": round(float(b["speed"].mean()), 2),
            "expert_target": round(float(b["target_speed"].mean()), 2),
            "policy_target": round(float(p["target_speed"].mean()), 2),
        }
    return out


def picture(standing_red: list, out: str) -> None:
    """Pairs of frames: approaching a red light, and waiting at its line."""
    import cv2

    rows, used = [], set()
    for ep, i, _ in standing_red:
        if ep.name in used:
            continue
        a = ep.arrays
        d = np.asarray(a["tl_distance"], float)
        ahead = [j for j in range(max(i - 80, 0), i) if a["tl_present"][j] == 1 and 12.0 < d[j] < 20.0]
        if not ahead:
            continue
        used.add(ep.name)
        pair = []
        for j, label in ((ahead[-1], f"{d[ahead[-1]]:.0f} m to the line"), (i, f"at the line ({d[i]:.1f} m), red")):
            im = cv2.resize(np.ascontiguousarray(a["rgb"][j][..., ::-1]), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
            cv2.putText(im, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            pair.append(im)
        rows.append(np.concatenate(pair, 1))
        if len(rows) == 3:
            break
    if rows:
        cv2.imwrite(out, np.concatenate(rows, 0))


@one_line_errors("light_visibility")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sdv_bench.light_visibility", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", nargs="+", default=["bags/policy_val"])
    ap.add_argument("--out", help="also draw frames approaching and waiting at red lights here (PNG)")
    ap.add_argument("--checkpoint", nargs="*", default=[], help="also score these policies' light-state heads")
    ap.add_argument("--lamp", nargs="*", default=[], help="also score these lamp readers (sdv-train-lamp)")
    ap.add_argument(
        "--target-speed", nargs="*", default=[], help="also print these policies' target speed per light state and distance"
    )
    ap.add_argument("--probe-data", nargs="*", default=[], help="fit a linear probe on --checkpoint's features of these bags")
    ap.add_argument(
        "--colour-test", nargs="*", choices=MASKS, help="also score a lit-pixel colour rule inside these masks (default: light)"
    )
    a = ap.parse_args(argv)
    table, standing = measure(a.data)
    print(json.dumps(table, indent=1))
    for path in a.checkpoint:
        print(json.dumps({"checkpoint": path, "light_state": light_head_accuracy(path, a.data)}, indent=1))
        if a.probe_data:
            print(json.dumps({"checkpoint": path, "linear_probe": linear_probe_accuracy(path, a.probe_data, a.data)}, indent=1))
    for path in a.target_speed:
        print(json.dumps({"checkpoint": path, "target_speed_m_s": target_speed_by_light(path, a.data)}, indent=1))
    for path in a.lamp:
        print(json.dumps({"lamp": path, "light_state": lamp_accuracy(path, a.data)}, indent=1))
    for mask in (a.colour_test or ["light"]) if a.colour_test is not None else []:
        print(json.dumps({"colour_test": mask, "light_state": colour_test_accuracy(a.data, mask=mask)}, indent=1))
    if a.out:
        picture(standing, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
