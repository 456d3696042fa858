"""sdv-train-policy: train ModelV2 (or a baseline configuration of it) from episode bags.

Frames come from `BagDataset` (memory-mapped caches of the bags). Sampling is balanced
over the low-level command (LANE_FOLLOW dominates, thesis Table 5.4) with frames where a
red or yellow light governs the lane drawn more often (the first wall a small policy
hits is running lights). Labels are the expert's clean controls, also on frames where
steering noise was driving. RGB gets photometric augmentation (sdv_perception.augment);
geometry is never touched (no mirror flips: traffic keeps right).

Runs against a sample budget with a cosine schedule and a wall-time budget; every
`--eval-every` samples it validates every head on held-out episodes of the training towns
(`val_seen`) and on validation towns (`val_unseen`, town seeds 1000-1099) per family,
and writes `last.pt` (with optimiser, schedule and sampler state) and `best.pt`.
`--resume` continues a stopped run where it was.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.nn import functional as F

from sdv_base.arguments import positive_int
from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.network.checkpoint import PolicyCheckpointError, read, save
from sdv_control.policy.network.inputs import goal_features, goal_in_car_frame, image_tensor
from sdv_control.policy.network.model import AGENT_OF, COMMAND_IDS, CONDITIONINGS, ModelV2, PolicyConfig, parameter_count

if TYPE_CHECKING:
    from sdv_data.dataset import BagDataset

CMD_INDEX = np.full(16, -1, np.int64)
CMD_INDEX[list(COMMAND_IDS)] = np.arange(len(COMMAND_IDS))
LIMIT_INDEX = {30: 0, 40: 1, 50: 2}
LOSS_WEIGHTS = {
    "steer": 1.0,
    "throttle": 0.5,
    "brake": 0.5,
    "speed": 0.3,
    "target_speed": 1.0,
    "command": 0.3,
    "light_present": 0.2,
    "light_state": 0.3,
    "limit_present": 0.1,
    "limit_value": 0.1,
}
MEMORY_LOSS_WEIGHTS = {"command": 1.0, "junction": 0.3, "sides": 0.2}


@dataclass
class FrameSet:
    """Frames of some episodes of one BagDataset, with their episode's instruction."""

    ds: BagDataset
    episodes: np.ndarray  # index into ds.episodes, per frame
    frames: np.ndarray  # frame within the episode
    name: str

    def __len__(self) -> int:
        return len(self.frames)


def _labels(ds, ep: int, key: str) -> np.ndarray:
    return np.asarray(ds.episodes[ep].arrays[key])


def frame_set(ds, episode_ids, name: str, stride: int = 1) -> FrameSet:
    eps, frs = [], []
    for e in episode_ids:
        n = ds.episodes[e].n
        k = np.arange(0, n, stride)
        eps.append(np.full(len(k), e))
        frs.append(k)
    if not eps:
        return FrameSet(ds, np.zeros(0, np.int64), np.zeros(0, np.int64), name)
    return FrameSet(ds, np.concatenate(eps), np.concatenate(frs), name)


def episode_goal(ds, e: int) -> tuple[float, float]:
    """The episode's destination in the map frame: the last waypoint of its route."""
    return tuple(ds.episodes[e].meta["route"]["waypoints"][-1])


def batch(
    fs: FrameSet,
    idx: np.ndarray,
    seg_source: str,
    embeddings: dict[int, torch.Tensor] | None,
    horizon: int = 10,
    conditioning: str = "language",
) -> dict:
    """Gather frames straight from the memory maps (much faster than item-by-item).
    `conditioning` adds what the baselines are conditioned on: `goal` (goal features from
    the frame's pose and the episode's destination) or `command` (the route planner's
    command as a class index; ids outside the table count as LANE_FOLLOW)."""
    from sdv_perception.classes import merge

    lab: dict[str, list] = {
        k: [] for k in ("speed", "steer", "throttle", "brake", "command", "tl_present", "tl_state", "sl_present", "sl_value")
    }
    rgb: list = []
    seg: list = []
    emb: list = []
    target: list = []
    goal: list = []
    for i in idx:
        e, k = int(fs.episodes[i]), int(fs.frames[i])
        a = fs.ds.episodes[e].arrays
        if conditioning == "goal":
            goal.append(goal_in_car_frame(*episode_goal(fs.ds, e), float(a["x"][k]), float(a["y"][k]), float(a["yaw"][k])))
        rgb.append(a["rgb"][k])
        seg.append(merge(a["semantic"][k]) if seg_source == "gt" else a["seg_pred"][k])
        for f in lab:
            lab[f].append(a[f][k])
        target.append(a["speed"][min(k + horizon, fs.ds.episodes[e].n - 1)])
        if embeddings is not None:
            emb.append(embeddings[e])
    out: dict[str, Any] = {
        "rgb": torch.from_numpy(np.stack(rgb)).permute(0, 3, 1, 2),
        "seg": torch.from_numpy(np.stack(seg).astype(np.int64)),
    }
    for f, v in lab.items():
        out[f] = torch.from_numpy(np.asarray(v, np.float32))
    out["target_speed"] = torch.from_numpy(np.asarray(target, np.float32))
    out["command_class"] = torch.from_numpy(CMD_INDEX[np.asarray(lab["command"], np.int64)])
    out["limit_class"] = torch.tensor([LIMIT_INDEX.get(int(v), -1) for v in lab["sl_value"]])
    out["embedding"] = torch.stack(emb) if emb else None
    if conditioning == "goal":
        g = np.asarray(goal, np.float64).reshape(-1, 2)
        out["goal"] = torch.from_numpy(goal_features(g[:, 0], g[:, 1]))
    if conditioning in ("command", "memory"):
        out["command_index"] = out["command_class"].clamp(min=0)
    if conditioning == "memory":  # the progress state and the junction heads' labels (add_progress_labels)
        for key in ("progress", "in_junction", "offers_left", "offers_right"):
            out[key] = torch.from_numpy(
                np.stack([fs.ds.episodes[int(fs.episodes[i])].arrays[key][int(fs.frames[i])] for i in idx]).astype(np.float32)
            )
    if conditioning == "modelv1":  # depth channel, acceleration and the (privileged) light state
        dep, acc = [], []
        for i in idx:
            e, k = int(fs.episodes[i]), int(fs.frames[i])
            a = fs.ds.episodes[e].arrays
            dep.append(a["depth"][k])
            acc.append((a["speed"][k] - a["speed"][k - 1]) / 0.1 if k > 0 else 0.0)
        out["depth"] = torch.from_numpy(np.stack(dep).astype(np.float32))
        out["accel"] = torch.from_numpy(np.asarray(acc, np.float32))
        out["light"] = out["tl_state"].long()
    return out


def add_progress_labels(ds, progress: bool = False, plan: bool = False) -> None:
    """The memory policy's per-frame labels, from each episode's route (progress.route_progress);
    with `plan`, each frame's progress features are followed by the instruction's plan
    (sdv_language.plan, the same for every frame of the episode)."""
    from sdv_control.policy.network.inputs import PROGRESS_DIM
    from sdv_control.policy.training.progress_labels import route_progress
    from sdv_language.plan import PLAN_DIM, instruction_plan

    width = PROGRESS_DIM + (PLAN_DIM if plan else 0)
    eps = ds.episodes
    if progress:
        from tqdm import tqdm

        eps = tqdm(eps, desc="progress labels", unit="episode")
    for ep in eps:
        if "progress" in ep.arrays and ep.arrays["progress"].shape[1] == width:
            continue
        rp = route_progress(ep.meta, ep.arrays["x"], ep.arrays["y"])
        feats = rp.features
        if plan:
            text = ep.meta.get("instruction_text") or ep.meta.get("instruction", {}).get("text", "")
            feats = np.concatenate([feats, np.tile(instruction_plan(text), (len(feats), 1))], 1)
        ep.arrays.update(
            progress=feats.astype(np.float32),
            in_junction=rp.in_junction,
            offers_left=rp.offers_left,
            offers_right=rp.offers_right,
        )


def condition_of(b: dict, conditioning: str, teacher: bool = True):
    """What the network is conditioned on, for the conditionings that need no encoder
    (`memory`: the embedding, the progress and, when `teacher`, the expert's command as
    the branch; without it the network picks its branch itself, as in closed loop)."""
    if conditioning == "memory":
        return b.get("embedding"), b["progress"], b["command_index"] if teacher else None
    return {"goal": b.get("goal"), "command": b.get("command_index"), "none": None}.get(conditioning, b.get("embedding"))


def losses(pred: dict, b: dict) -> dict[str, torch.Tensor]:
    L = {
        "steer": F.l1_loss(pred["steer"], b["steer"]),
        "throttle": F.l1_loss(pred["throttle"], b["throttle"]),
        "brake": F.l1_loss(pred["brake"], b["brake"]),
        "speed": F.l1_loss(pred["speed"], b["speed"]) / 10.0,
        "target_speed": F.l1_loss(pred["target_speed"], b["target_speed"]) / 10.0,
        "command": F.cross_entropy(pred["command_logits"], b["command_class"], ignore_index=-1),
        "light_present": F.binary_cross_entropy_with_logits(pred["light_present_logit"], b["tl_present"]),
        "limit_present": F.binary_cross_entropy_with_logits(pred["limit_present_logit"], b["sl_present"]),
    }
    lit = b["tl_present"] > 0.5
    L["light_state"] = (
        F.cross_entropy(pred["light_state_logits"][lit], (b["tl_state"][lit] - 1).long().clamp(0, 2))
        if lit.any()
        else pred["speed"].sum() * 0
    )
    sl = (b["sl_present"] > 0.5) & (b["limit_class"] >= 0)
    L["limit_value"] = (
        F.cross_entropy(pred["limit_value_logits"][sl], b["limit_class"][sl]) if sl.any() else pred["speed"].sum() * 0
    )
    weights = dict(LOSS_WEIGHTS)
    if "junction_logit" in pred:  # memory: the command head picks the branch, and counts junctions
        weights.update(MEMORY_LOSS_WEIGHTS)
        L["junction"] = F.binary_cross_entropy_with_logits(pred["junction_logit"], b["in_junction"])
        near = b["offers_left"] >= 0
        L["sides"] = (
            F.binary_cross_entropy_with_logits(
                torch.stack([pred["offers_left_logit"][near], pred["offers_right_logit"][near]], 1),
                torch.stack([b["offers_left"][near], b["offers_right"][near]], 1),
            )
            if near.any()
            else pred["speed"].sum() * 0
        )
    L["total"] = torch.stack([weights[k] * v for k, v in L.items()]).sum()
    return L


@torch.no_grad()
def evaluate_heads(
    model: ModelV2, fs: FrameSet, seg_source: str, embeddings, batch_size: int = 128, encode=None, conditioning: str | None = None
) -> dict:
    """Per-head validation figures of one frame set."""
    model.eval()
    acc: dict[str, list] = {
        k: []
        for k in (
            "steer_err",
            "throttle_err",
            "brake_err",
            "speed_err",
            "target_err",
            "cmd_ok",
            "tl_p_ok",
            "tl_s_ok",
            "sl_p_ok",
            "sl_v_ok",
            "loss",
        )
    }
    if (conditioning or model.cfg.conditioning) == "memory":
        acc |= {"junction_ok": [], "junction_cmd_ok": [], "sides_ok": []}
    for s in range(0, len(fs), batch_size):
        cond = conditioning or model.cfg.conditioning
        b = batch(fs, np.arange(s, min(s + batch_size, len(fs))), seg_source, embeddings, conditioning=cond)
        emb = encode(b) if encode else condition_of(b, cond, teacher=False)
        p = model(image_tensor(b["rgb"], b["seg"]), b["speed"], emb)
        if "junction_logit" in p:
            acc["junction_ok"].append(((p["junction_logit"] > 0).float() == b["in_junction"]).float())
            jc = b["command_class"].clamp(min=0)
            at = (jc >= 1) & (jc <= 3)  # the decisions: LEFT / RIGHT / STRAIGHT frames
            acc["junction_cmd_ok"].append((p["command_logits"].argmax(1) == jc)[at].float())
            near = b["offers_left"] >= 0
            acc["sides_ok"].append(
                torch.cat(
                    [
                        ((p["offers_left_logit"] > 0).float() == b["offers_left"])[near],
                        ((p["offers_right_logit"] > 0).float() == b["offers_right"])[near],
                    ]
                ).float()
            )
        acc["loss"].append(losses(p, b)["total"].item() * len(b["speed"]))
        acc["steer_err"].append((p["steer"] - b["steer"]).abs())
        acc["throttle_err"].append((p["throttle"] - b["throttle"]).abs())
        acc["brake_err"].append((p["brake"] - b["brake"]).abs())
        acc["speed_err"].append((p["speed"] - b["speed"]).abs())
        acc["target_err"].append((p["target_speed"] - b["target_speed"]).abs())
        ok = b["command_class"] >= 0
        acc["cmd_ok"].append((p["command_logits"].argmax(1) == b["command_class"])[ok].float())
        acc["tl_p_ok"].append(((p["light_present_logit"] > 0).float() == b["tl_present"]).float())
        lit = b["tl_present"] > 0.5
        acc["tl_s_ok"].append((p["light_state_logits"].argmax(1)[lit] == (b["tl_state"][lit] - 1).long()).float())
        acc["sl_p_ok"].append(((p["limit_present_logit"] > 0).float() == b["sl_present"]).float())
        sl = (b["sl_present"] > 0.5) & (b["limit_class"] >= 0)
        acc["sl_v_ok"].append((p["limit_value_logits"].argmax(1)[sl] == b["limit_class"][sl]).float())
    n = len(fs)
    out = {"frames": n, "loss": sum(acc.pop("loss")) / max(n, 1)}
    # The control loss alone: what `best.pt` is chosen by (the auxiliary heads' cross
    # entropies overfit long before the controls stop improving).
    out["control_loss"] = round(
        sum(LOSS_WEIGHTS[k] * float(torch.cat(acc[f"{k}_err"]).mean()) for k in ("steer", "throttle", "brake"))
        if n
        else float("nan"),
        5,
    )
    if n:  # what drives the pedals in target-speed mode: steer and target speed
        out["control_loss"] = round(out["control_loss"] + float(torch.cat(acc["target_err"]).mean()) / 10.0, 5)
    names = {
        "steer_err": "steer_mae",
        "throttle_err": "throttle_mae",
        "brake_err": "brake_mae",
        "speed_err": "speed_mae_mps",
        "target_err": "target_speed_mae_mps",
        "cmd_ok": "command_acc",
        "tl_p_ok": "light_present_acc",
        "tl_s_ok": "light_state_acc",
        "sl_p_ok": "limit_present_acc",
        "sl_v_ok": "limit_value_acc",
        "junction_ok": "junction_acc",
        "junction_cmd_ok": "decision_command_acc",
        "sides_ok": "sides_acc",
    }
    for k, v in acc.items():
        t = torch.cat(v) if v else torch.zeros(0)
        out[names[k]] = round(float(t.mean()), 4) if len(t) else None
    return out


def losses_v1(pred: dict, b: dict) -> dict[str, torch.Tensor]:
    """ModelV1 has only the combined regressor: steer, throttle, brake."""
    L = {k: F.l1_loss(pred[k], b[k]) for k in ("steer", "throttle", "brake")}
    L["total"] = torch.stack([LOSS_WEIGHTS[k] * v for k, v in L.items()]).sum()
    return L


def forward_v1(model, b: dict, rgb: torch.Tensor | None = None):
    from sdv_control.policy.network.modelv1 import image5, sensors

    x = image5(b["rgb"] if rgb is None else rgb, b["seg"], b["depth"])
    return model(x, sensors(b["speed"], b["accel"], b["light"]), b["embedding"])


@torch.no_grad()
def evaluate_v1(model, fs: FrameSet, seg_source: str, embeddings, batch_size: int = 128) -> dict:
    model.eval()
    err: dict[str, list] = {k: [] for k in ("steer", "throttle", "brake")}
    for s in range(0, len(fs), batch_size):
        b = batch(fs, np.arange(s, min(s + batch_size, len(fs))), seg_source, embeddings, conditioning="modelv1")
        p = forward_v1(model, b)
        for k in err:
            err[k].append((p[k] - b[k]).abs())
    n = len(fs)
    out: dict[str, Any] = {"frames": n}
    for k, v in err.items():
        out[f"{k}_mae"] = round(float(torch.cat(v).mean()), 4) if n else None
    out["control_loss"] = round(sum(LOSS_WEIGHTS[k] * out[f"{k}_mae"] for k in err), 5) if n else float("nan")
    out["loss"] = out["control_loss"]
    return out


def frame_labels(fs: FrameSet, key: str) -> np.ndarray:
    """One label per frame of the set, in the set's order."""
    out = np.empty(len(fs), np.float64)
    for e in np.unique(fs.episodes):
        m = fs.episodes == e
        out[m] = _labels(fs.ds, e, key)[fs.frames[m]]
    return out


def sampling_weights(
    fs: FrameSet,
    light_boost: float,
    start_boost: float = 5.0,
    keep_destination_stops: bool = False,
    steer_boost: float = 0.0,
    decision_boost: float = 1.0,
) -> np.ndarray:
    """Draw probabilities: an equal share per directional low-level command (STOP, the
    last 5 m before the invisible goal, 5%); frames at red / yellow
    lights x light_boost; frames where the expert pulls away from standstill x start_boost;
    frames standing at the destination left out unless kept.

    The last two are against inertia: in the bags 20% of frames stand still and 87% of
    those brake, so a policy that reads its own speed learns that standing still means
    staying still. The destination is not visible (it is a point 8-30 m past the turn),
    so standing there is not a function of the image and only teaches that lesson."""
    cmd, tl = frame_labels(fs, "command"), frame_labels(fs, "tl_state")
    speed, thr = frame_labels(fs, "speed"), frame_labels(fs, "throttle")
    w = np.zeros(len(fs))
    directional = [c for c in np.unique(cmd) if c != 6]
    for c in directional:  # each directional command class gets an equal share
        m = cmd == c
        w[m] = 0.95 / len(directional) / m.sum()
    stop = cmd == 6  # STOP (the last 5 m) only 5%: it brakes for an invisible goal
    if stop.any():
        w[stop] = 0.05 / stop.sum()
    w[(tl == 1) | (tl == 2)] *= light_boost
    w[(speed < 1.0) & (thr > 0.2)] *= start_boost
    # Bends and turns are a few frames of large steer among many straight ones.
    w *= 1.0 + steer_boost * np.abs(frame_labels(fs, "steer"))
    if decision_boost != 1.0:
        # memory: the decisions that need it (which junction? which step?) are the frames
        # near a junction of an episode with more than one (a fifth of the frames, a third of
        # the draws before this boost)
        near = frame_labels(fs, "offers_left") >= 0
        multi = np.array([len(fs.ds.episodes[int(e)].meta["route"]["junction_commands"]) > 1 for e in fs.episodes])
        w[near & multi] *= decision_boost
    if not keep_destination_stops:
        w[(speed < 0.5) & (cmd == 6)] = 0.0
    return w / w.sum()


def weights_to_take(own: dict[str, torch.Tensor], init: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The tensors of `init` a network with state `own` starts from (`--init`).

    Every tensor whose name and shape match is taken (a memory policy starts from a cil or
    ModelV2 checkpoint: same vision block and branches, new command head). A layer that
    gained inputs (the memory policy's progress layer, when it starts reading the
    instruction's plan; the branches and the target-speed head, when they start reading
    the lamp cue) gets the old weights for the old inputs and zeros for the new ones
    (appended last), so it starts as the network it came from."""
    taken = {k: v for k, v in init.items() if k in own and own[k].shape == v.shape}
    for k, v in init.items():
        if (
            k.startswith(("progress.", "branches.", "target_speed.", "control."))
            and k in own
            and k not in taken
            and v.dim() == 2
            and own[k].shape[0] == v.shape[0]
            and own[k].shape[1] > v.shape[1]
        ):
            w = torch.zeros_like(own[k])
            w[:, : v.shape[1]] = v
            taken[k] = w
    return taken


def episode_embeddings(ds, episode_ids, encoder, vocab) -> dict[int, torch.Tensor]:
    from sdv_language.encoder import embed_text

    cache: dict[str, torch.Tensor] = {}
    out = {}
    for e in episode_ids:
        text = ds.episodes[e].meta.get("instruction_text") or ds.episodes[e].meta.get("instruction", {}).get("text", "")
        if text not in cache:
            cache[text] = torch.from_numpy(embed_text(encoder, vocab, text))
        out[e] = cache[text]
    return out


@one_line_errors("sdv-train-policy")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-train-policy", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument(
        "--data",
        nargs="+",
        default=["bags/policy"],
        help="training bags (town seeds of the train split): one or more collection folders",
    )
    ap.add_argument("--val-data", default="bags/policy_val", help="bags of validation towns (split val)")
    ap.add_argument(
        "--seen-val-data", default="bags/policy_val_seen", help="bags of new episodes in training towns (seen-town validation)"
    )
    ap.add_argument("--out", default="runs/policy", help="folder for checkpoints and the training log")
    ap.add_argument("--families", nargs="+", default=["dense", "sparse"], help="town families of the training episodes")
    ap.add_argument("--preset", default="resnet10s", help="vision size: resnet10s (CPU default), resnet18, resnet34, resnet50")
    ap.add_argument(
        "--conditioning",
        default="language",
        choices=CONDITIONINGS,
        help="language (ModelV2), none (noconditional), goal (gcil), command (cil, branched), "
        "memory (ModelV2 with a progress state and branches picked by its own command)",
    )
    ap.add_argument(
        "--model",
        default="modelv2",
        choices=("modelv2", "modelv1"),
        help="modelv2 (with --conditioning for the ModelV2-family baselines) or the thesis's ModelV1",
    )
    ap.add_argument(
        "--nlp-block",
        default="runs/modelv1_nlp/nlp.pt",
        help="ModelV1: the pre-trained NLP block (sdv-pretrain-modelv1-nlp), frozen here",
    )
    ap.add_argument(
        "--nlp",
        default="frozen",
        choices=("frozen", "finetune"),
        help="keep the shipped instruction encoder frozen, or fine-tune a copy with the policy",
    )
    ap.add_argument(
        "--seg-source",
        default="gt",
        choices=("gt", "pred"),
        help="segmentation channel: ground truth, or the segmenter's cached predictions (sdv-cache-segmentation)",
    )
    ap.add_argument("--episode-fraction", type=float, default=1.0, help="train on this share of the episodes (data-size study)")
    ap.add_argument("--batch", type=int, default=64, help="frames per step")
    ap.add_argument("--lr", type=float, default=1e-3, help="learning rate")
    ap.add_argument("--samples", type=int, default=600_000, help="training samples (the schedule's length)")
    ap.add_argument("--eval-every", type=int, default=50_000, help="validate and checkpoint every this many samples")
    ap.add_argument("--val-stride", type=int, default=4, help="every n-th frame of the validation episodes")
    ap.add_argument("--light-boost", type=float, default=2.0, help="sampling weight of frames at red / yellow lights")
    ap.add_argument("--start-boost", type=float, default=5.0, help="sampling weight of frames pulling away from standstill")
    ap.add_argument(
        "--keep-destination-stops", action="store_true", help="also train on frames standing at the (invisible) destination"
    )
    ap.add_argument(
        "--steer-boost", type=float, default=0.0, help="frames weighted by 1 + steer_boost x |steer| (more bends and turns)"
    )
    ap.add_argument(
        "--decision-boost",
        type=float,
        default=1.0,
        help="memory: frames near a junction of a multi-junction episode weighted by this",
    )
    ap.add_argument(
        "--instruction-plan",
        action="store_true",
        help="memory: also read the instruction's plan (sdv_language.plan: which junction or which "
        "turn each step is counted at), which the frozen embedding does not carry",
    )
    ap.add_argument("--init", help="start from this policy checkpoint's weights (same preset)")
    ap.add_argument(
        "--lamp",
        help="a lamp-reader checkpoint (sdv-train-lamp): the policy gets that block, frozen, and its "
        "control branches and target-speed head read its light reading",
    )
    ap.add_argument(
        "--adjust-reads-speed",
        action="store_true",
        help="with --lamp: the light adjustment also reads the measured speed (scaled by P(light present) all the same)",
    )
    ap.add_argument(
        "--fresh-lr-factor",
        type=float,
        default=1.0,
        help="with --init: the modules --init has no weights for (e.g. the light adjustment) learn at this "
        "multiple of --lr while the rest is fine-tuned",
    )
    ap.add_argument("--no-augment", action="store_true", help="no photometric and crop augmentation")
    ap.add_argument("--max-minutes", type=float, default=0.0, help="stop (and checkpoint) after this wall time")
    ap.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--resume", action="store_true", help="go on from the last checkpoint in --out")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    command_line = "sdv-train-policy " + " ".join(sys.argv[1:] if argv is None else argv)
    from sdv_data.distributed import Dist

    dist = Dist.from_env()
    if dist.enabled:
        if a.batch % dist.world:
            print(f"sdv-train-policy: --batch {a.batch} is not divisible by the {dist.world} processes")
            return 2
        dist.init()
    try:
        return _train(a, command_line, dist)
    finally:
        dist.close()


class _Refused(Exception):
    """A run refused before it starts: the one line sdv-train-policy prints (exit 2)."""


@dataclass
class _Data:
    """The run's frames: the training set and every validation set, by name."""

    ds: Any
    val: Any
    seen: Any
    held: list[int]
    train_eps: list[int]
    train: Any
    val_sets: dict


def _load_data(a: argparse.Namespace, dist: Any) -> _Data:
    """The bags of the run (rank 0 builds any missing cache first) and the frames drawn from
    them: seen towns from --seen-val-data, or every 20th training episode held out when
    that folder is absent (named "heldout": in a collection of one episode per town those
    towns were never trained on either); unseen towns from --val-data."""
    from sdv_data.dataset import BagDataset

    if not dist.main:
        dist.barrier()  # rank 0 builds any missing bag cache first; the others then read it
    try:
        ds = BagDataset(a.data, split="train", families=a.families, progress=dist.main)
        val = BagDataset(a.val_data, split="val", families=a.families) if a.val_data and os.path.isdir(a.val_data) else None
        if a.seen_val_data and os.path.isdir(a.seen_val_data):
            BagDataset(a.seen_val_data, split="train", families=a.families)
    except FileNotFoundError as exc:
        raise _Refused(str(exc)) from None
    finally:
        if dist.main:
            dist.barrier()
    if not ds.episodes:
        raise _Refused(f"no readable training-split episodes in {' '.join(a.data)} (skipped: {len(ds.skipped)})")
    if a.seg_source == "pred":
        others = [d for d in (val,) if d is not None]
        if a.seen_val_data and os.path.isdir(a.seen_val_data):
            others.append(BagDataset(a.seen_val_data, split="train", families=a.families))
        missing = [e.name for d in [ds, *others] for e in d.episodes if "seg_pred" not in e.arrays]
        if missing:
            raise _Refused(
                f"{len(missing)} episodes have no cached segmenter predictions (first: {missing[0]}); "
                f"run sdv-cache-segmentation --data {' '.join(a.data)} (and --data {a.val_data})"
            )
    n_eps = len(ds.episodes)
    seen = None
    if a.seen_val_data and os.path.isdir(a.seen_val_data):
        seen = BagDataset(a.seen_val_data, split="train", families=a.families)
        held = []
    else:
        held = [e for e in range(n_eps) if e % 20 == 7]
    train_eps = [e for e in range(n_eps) if e not in set(held)]
    if a.episode_fraction < 1.0:
        rng_eps = np.random.default_rng(a.seed)
        train_eps = sorted(rng_eps.choice(train_eps, max(1, int(len(train_eps) * a.episode_fraction)), replace=False).tolist())
    train = frame_set(ds, train_eps, "train")

    def fam_eps(d: Any, fam: str, among: list[int] | None = None) -> list[int]:
        return [e for e in (range(len(d.episodes)) if among is None else among) if d.episodes[e].meta["town"]["family"] == fam]

    val_sets = {}
    for fam in a.families:
        if seen is not None:
            val_sets[f"seen_{fam}"] = frame_set(seen, fam_eps(seen, fam), f"seen_{fam}", a.val_stride)
        else:
            val_sets[f"heldout_{fam}"] = frame_set(ds, fam_eps(ds, fam, held), f"heldout_{fam}", a.val_stride)
        if val is not None:
            val_sets[f"unseen_{fam}"] = frame_set(val, fam_eps(val, fam), f"unseen_{fam}", a.val_stride)
    return _Data(ds, val, seen, held, train_eps, train, {k: v for k, v in val_sets.items() if len(v)})


def _sentence_embeddings(nlp_block: Any, d: Any) -> dict:
    """ModelV1's frozen sentence embedding of every episode's words, 64 texts at a time."""
    texts = {
        e: d.episodes[e].meta.get("instruction_text") or d.episodes[e].meta["instruction"]["text"] for e in range(len(d.episodes))
    }
    uniq = sorted(set(texts.values()))
    vecs = {
        t: torch.from_numpy(v)
        for t, v in zip(uniq, np.concatenate([nlp_block.embed(uniq[i : i + 64]) for i in range(0, len(uniq), 64)]), strict=False)
    }
    return {e: vecs[t] for e, t in texts.items()}


def _build_model(a: argparse.Namespace) -> Any:
    """The network the run trains: ModelV1, or a ModelV2-family preset."""
    if a.model == "modelv1":
        from sdv_control.policy.network import modelv1 as v1

        return v1.ModelV1(v1.ModelV1Config(seg_source=a.seg_source))
    from sdv_language.plan import PLAN_DIM

    cfg = PolicyConfig.preset(
        a.preset,
        conditioning=a.conditioning,
        seg_source=a.seg_source,
        plan_dim=PLAN_DIM if a.instruction_plan else 0,
        lamp=bool(a.lamp),
        adjust_reads_speed=a.adjust_reads_speed,
    )
    return ModelV2(cfg)


def _start_from(a: argparse.Namespace, model: Any) -> tuple[list[str], dict | None]:
    """--init's weights where they fit (the modules that are new to it), and --lamp's
    frozen lamp reader: (the new modules, what the lamp reader was)."""
    if a.init and a.model == "modelv1":
        raise _Refused("--init is for ModelV2-family policies")
    fresh: list[str] = []
    if a.init:
        try:
            init = read(a.init)
        except PolicyCheckpointError as exc:
            raise _Refused(f"cannot start from {a.init}: {str(exc).splitlines()[0]}") from None
        own = model.state_dict()
        taken = weights_to_take(own, init["state_dict"])
        if not taken:
            raise _Refused(f"cannot start from {a.init}: no tensor of it fits this network")
        model.load_state_dict(taken, strict=False)
        fresh = sorted({k.split(".")[0] for k in own if k not in taken})
        print(f"initialised from {a.init}: {len(taken)} of {len(own)} tensors" + (f"; new: {', '.join(fresh)}" if fresh else ""))
    lamp_info = None
    if a.lamp:
        from sdv_control.policy.readers.lamp import load as load_lamp

        try:
            lamp, lamp_extra = load_lamp(a.lamp)
        except ValueError as exc:
            raise _Refused(str(exc)) from None
        if lamp.cfg != model.lamp.cfg:
            raise _Refused(f"{a.lamp} is a lamp reader of another configuration ({lamp.cfg}, this policy: {model.lamp.cfg})")
        model.lamp.load_state_dict(lamp.state_dict())
        model.lamp.freeze()
        lamp_info = {"checkpoint": a.lamp, "command": lamp_extra.get("training", {}).get("command")}
    return fresh, lamp_info


def _parameter_groups(a: argparse.Namespace, model: Any, encoder: Any, fresh: list[str], finetune: bool) -> list[dict]:
    """The optimiser's groups: the network at --lr, modules new to a fine-tuned network at
    --fresh-lr-factor times it, a fine-tuned encoder at a tenth."""
    fast = (
        {n for n, p in model.named_parameters() if n.split(".")[0] in fresh and p.requires_grad}
        if a.fresh_lr_factor != 1.0
        else set()
    )
    params = [{"params": [p for n, p in model.named_parameters() if p.requires_grad and n not in fast], "lr": a.lr}]
    if fast:
        params.append(
            {"params": [p for n, p in model.named_parameters() if p.requires_grad and n in fast], "lr": a.lr * a.fresh_lr_factor}
        )
        print(f"learning at {a.fresh_lr_factor:g} x --lr: {', '.join(sorted({n.split('.')[0] for n in fast}))}")
    if finetune:
        encoder.train()
        encoder.embedding_space = None  # its weights change: it leaves any space it was distilled into
        params.append({"params": [p for p in encoder.parameters() if p.requires_grad], "lr": a.lr * 0.1})
    else:
        encoder.eval()
    return params


def _late_refusals(a: argparse.Namespace) -> None:
    if a.adjust_reads_speed and not a.lamp:
        raise _Refused("--adjust-reads-speed is for a policy with the lamp reader (--lamp)")
    if a.instruction_plan and a.conditioning != "memory":
        raise _Refused("--instruction-plan is for the memory policy (--conditioning memory)")
    if a.decision_boost != 1.0 and a.conditioning != "memory":
        raise _Refused("--decision-boost needs the memory policy's junction labels (--conditioning memory)")


class _Run:
    """One training run's state and its steps: the loop, validation and the checkpoints.
    Built by _train in the order the run has always drawn its random numbers in."""

    def __init__(self, a: argparse.Namespace, command_line: str, dist: Any, data: _Data):
        from sdv_language.classifier import DEFAULT_CHECKPOINT as ENCODER_CK
        from sdv_language.encoder import identity
        from sdv_language.encoder import load as load_encoder

        self.a, self.dist, self.data = a, dist, data
        self.encoder, self.vocab = load_encoder(ENCODER_CK)[:2]
        self.enc_id = identity(self.encoder, self.vocab)
        self.is_v1 = a.model == "modelv1"
        self.cond = "modelv1" if self.is_v1 else a.conditioning
        self.use_lang = a.conditioning in ("language", "memory") and not self.is_v1
        self.finetune = self.use_lang and a.nlp == "finetune"
        if self.finetune and a.conditioning == "memory":
            raise _Refused("--nlp finetune is for ModelV2; the memory policy keeps the shipped encoder frozen")
        if self.finetune and dist.enabled:
            raise _Refused("--nlp finetune runs in one process (the encoder copy is not data-parallel)")
        if a.conditioning == "memory" and not self.is_v1:
            for d in (data.ds, data.val, data.seen):
                if d is not None:
                    add_progress_labels(d, progress=d is data.ds and dist.main, plan=a.instruction_plan)
        self._embed_instructions()
        if dist.main:
            os.makedirs(a.out, exist_ok=True)
        torch.manual_seed(a.seed)  # the same initial weights on every rank
        self.model = _build_model(a)
        fresh, self.lamp_info = _start_from(a, self.model)
        self.model = self.model.to(memory_format=torch.channels_last)
        params = _parameter_groups(a, self.model, self.encoder, fresh, self.finetune)
        self.opt = torch.optim.AdamW(params, weight_decay=1e-4)
        self.steps = max(1, a.samples // a.batch)
        self.sched = torch.optim.lr_scheduler.OneCycleLR(
            self.opt, max_lr=[g["lr"] for g in params], total_steps=self.steps, pct_start=0.05
        )
        _late_refusals(a)
        self.weights = sampling_weights(
            data.train, a.light_boost, a.start_boost, a.keep_destination_stops, a.steer_boost, a.decision_boost
        )
        self.g = torch.Generator().manual_seed(a.seed + 7919 * dist.rank)
        self.rng = np.random.default_rng(self._seed_of())
        self.history: list[dict] = []
        self.step, self.best, self.wall_before = 0, float("inf"), 0.0
        self.last = os.path.join(a.out, "last.pt")
        if a.resume and os.path.exists(self.last):
            self._resume()
        self.info = self._info(command_line)

    def _seed_of(self, *k: int) -> Any:
        """One process: seeded as before; distributed: each rank its own stream of frames."""
        a = self.a
        if self.dist.enabled:
            return [a.seed, *k, self.dist.rank]
        return [a.seed, *k] if k else a.seed

    def _embed_instructions(self) -> None:
        """Every episode's instruction embedding, fixed for the run (a frozen encoder), or
        ModelV1's frozen sentence embeddings; none when the encoder is fine-tuned."""
        a, d = self.a, self.data
        self.tokens: dict[tuple[int, int], list[str]] = {}
        self.emb_train = self.emb_val = self.emb_seen = None
        self.nlp_block: Any = None
        self.nlp_info = None
        if self.use_lang and not self.finetune:
            self.emb_train = episode_embeddings(d.ds, range(len(d.ds.episodes)), self.encoder, self.vocab)
            self.emb_val = episode_embeddings(d.val, range(len(d.val.episodes)), self.encoder, self.vocab) if d.val else None
            self.emb_seen = episode_embeddings(d.seen, range(len(d.seen.episodes)), self.encoder, self.vocab) if d.seen else None
        if self.is_v1:
            from sdv_control.policy.network.modelv1_text import load_nlp

            try:
                self.nlp_block, self.nlp_info = load_nlp(a.nlp_block)
            except (ValueError, ImportError, FileNotFoundError) as exc:
                raise _Refused(f"ModelV1 needs its pre-trained NLP block: {exc} (run sdv-pretrain-modelv1-nlp)") from None
            self.emb_train = _sentence_embeddings(self.nlp_block, d.ds)
            self.emb_val = _sentence_embeddings(self.nlp_block, d.val) if d.val else None
            self.emb_seen = _sentence_embeddings(self.nlp_block, d.seen) if d.seen else None

    def _resume(self) -> None:
        from sdv_control.policy.network import modelv1 as v1

        a, last = self.a, self.last
        try:
            st = v1.load_training_state(last) if self.is_v1 else read(last)
        except PolicyCheckpointError as exc:
            raise _Refused(f"cannot resume: {exc}") from None
        self.model.load_state_dict(st["state_dict"])
        if self.model.lamp is not None:
            self.model.lamp.freeze()
        ex = st["extra"]
        if ex["training"]["samples"] != a.samples or ex["training"]["batch"] != a.batch:
            raise _Refused(
                f"cannot resume: {last} was started with --samples {ex['training']['samples']} "
                f"--batch {ex['training']['batch']}; resume with the same budget"
            )
        self.opt.load_state_dict(ex["optimizer"])
        self.sched.load_state_dict(ex["scheduler"])
        if self.finetune and "encoder_state" in ex:
            self.encoder.load_state_dict(ex["encoder_state"])
        self.step, self.best, self.history, self.wall_before = ex["step"], ex["best"], ex["history"], ex["wall_s"]
        self.rng = np.random.default_rng(self._seed_of(self.step))
        self.g.manual_seed(a.seed * 1_000_003 + self.step + 7919 * self.dist.rank)
        print(f"resumed from {last} at sample {self.step * a.batch}")

    def _info(self, command_line: str) -> dict:
        """The run's card: what it was trained on and how (stored in every checkpoint)."""
        a, d = self.a, self.data
        return {
            "command": command_line,
            "data": a.data,
            "val_data": a.val_data,
            "families": a.families,
            "train_episodes": len(d.train_eps),
            "train_frames": len(d.train),
            "heldout_episodes": len(d.held),
            "seen_val": a.seen_val_data if d.seen is not None else None,
            "val_frames": {k: len(v) for k, v in d.val_sets.items()},
            "train_towns": len({(e.meta["town"]["family"], e.meta["town"]["seed"]) for e in d.ds.episodes}),
            "agent": "modelv1" if self.is_v1 else AGENT_OF[a.conditioning],
            "conditioning": self.cond,
            "preset": a.preset,
            "parameters": parameter_count(self.model),
            "nlp": a.nlp if self.use_lang else None,
            "seg_source": a.seg_source,
            "batch": a.batch,
            "lr": a.lr,
            "samples": a.samples,
            "seed": a.seed,
            "light_boost": a.light_boost,
            "start_boost": a.start_boost,
            "keep_destination_stops": a.keep_destination_stops,
            "steer_boost": a.steer_boost,
            "decision_boost": a.decision_boost,
            "init": a.init,
            "lamp": self.lamp_info,
            "fresh_lr_factor": a.fresh_lr_factor,
            "adjust_reads_speed": a.adjust_reads_speed,
            "augment": not a.no_augment,
            "encoder_identity": self.enc_id,
            "processes": self.dist.world,
            "backend": self.dist.backend,
        }

    def token_lists(self, fs: Any, b_idx: Any) -> list[list[str]]:
        from sdv_language.tokenizer import validate

        out = []
        for i in b_idx:
            e = int(fs.episodes[i])
            key = (id(fs.ds), e)
            if key not in self.tokens:
                m = fs.ds.episodes[e].meta
                self.tokens[key] = validate(m.get("instruction_text") or m["instruction"]["text"], self.vocab)
            out.append(self.tokens[key])
        return out

    def encode(self, b: dict, fs: Any, b_idx: Any) -> Any:
        from sdv_language.encoder import batch_ids

        if not self.finetune:
            return condition_of(b, self.a.conditioning)
        ids, lengths = batch_ids(self.token_lists(fs, b_idx), self.vocab)
        return self.encoder(ids, lengths)

    def _enc_for(self, fs: Any) -> Callable[[dict], Any]:
        """Evaluation walks the set in order, so the batch indices are a running range."""
        from sdv_language.encoder import batch_ids

        state = {"s": 0}

        def f(b: dict) -> Any:
            n = len(b["speed"])
            ids, lengths = batch_ids(self.token_lists(fs, np.arange(state["s"], state["s"] + n)), self.vocab)
            state["s"] += n
            return self.encoder(ids, lengths)

        return f

    def validate_all(self) -> dict:
        d = self.data
        self.encoder.eval()
        res = {}
        for name, fs in d.val_sets.items():
            embs = self.emb_train if fs.ds is d.ds else self.emb_val if fs.ds is d.val else self.emb_seen
            res[name] = (
                evaluate_v1(self.model, fs, self.a.seg_source, embs)
                if self.is_v1
                else evaluate_heads(self.model, fs, self.a.seg_source, embs, encode=self._enc_for(fs) if self.finetune else None)
            )
        if self.finetune:
            self.encoder.train()
        return res

    def checkpoint(self, path: str, extra: dict) -> None:
        from sdv_language.encoder import identity

        if self.is_v1:
            from sdv_control.policy.network import modelv1 as v1
            from sdv_language.minilm import package_fingerprint

            v1.save(path, self.model, self.nlp_block, package_fingerprint(), extra | {"nlp_block": self.nlp_info})
            return
        ident = identity(self.encoder, self.vocab) if self.finetune else (self.enc_id if self.use_lang else None)
        save(path, self.model, ident, extra)

    def train_step(self, net: Any, run_loss: dict[str, float]) -> None:
        """One optimiser step on a batch drawn with the sampling weights."""
        from sdv_perception.augment import augment

        a, train = self.a, self.data.train
        idx = self.rng.choice(len(train), a.batch // self.dist.world, p=self.weights)
        b = batch(train, idx, a.seg_source, self.emb_train, conditioning=self.cond)
        rgb = b["rgb"].float() / 255.0
        if not a.no_augment:
            rgb = augment(rgb, self.g)
        self.model.train()
        if self.is_v1:
            p = forward_v1(net, b, rgb)
            L = losses_v1(p, b)
        else:
            x = image_tensor(rgb, b["seg"]).contiguous(memory_format=torch.channels_last)
            p = net(x, b["speed"], self.encode(b, train, idx))
            L = losses(p, b)
        self.opt.zero_grad()
        L["total"].backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 5.0)
        self.opt.step()
        self.sched.step()
        self.step += 1
        for k, v in L.items():
            run_loss[k] = 0.98 * run_loss.get(k, v.item()) + 0.02 * v.item()

    def evaluate_and_save(self, run_loss: dict[str, float], wall: float) -> None:
        """Rank 0: every validation set, the history, last.pt, and best.pt where the score
        (the unseen sets' control loss) is the best yet."""
        from sdv_language.encoder import save as save_encoder

        a = self.a
        res = self.validate_all()
        losses_ = (
            [r["control_loss"] for k, r in res.items() if k.startswith("unseen")]
            or [r["control_loss"] for r in res.values()]
            or [run_loss["total"]]
        )
        score = float(np.mean(losses_))
        self.history.append(
            {
                "samples": self.step * a.batch,
                "wall_s": round(wall, 1),
                "train_loss": {k: round(v, 4) for k, v in run_loss.items()},
                "val": res,
                "score": round(score, 4),
            }
        )
        print(
            f"\nsamples {self.step * a.batch}: "
            + "  ".join(
                f"{k}: loss {r['loss']:.3f} control {r['control_loss']:.4f} steer {r['steer_mae']:.3f} "
                f"vt {r.get('target_speed_mae_mps')} cmd {r.get('command_acc')} light {r.get('light_state_acc')}"
                + (f" decision cmd {r['decision_command_acc']} junction {r['junction_acc']}" if "junction_acc" in r else "")
                for k, r in res.items()
            ),
            flush=True,
        )
        self.best = min(self.best, score)
        extra = {
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "step": self.step,
            "best": self.best,
            "history": self.history,
            "wall_s": round(wall, 1),
            "training": self.info,
        }
        if self.finetune:
            extra["encoder_state"] = self.encoder.state_dict()
        self.checkpoint(self.last, extra)
        if score <= self.best:
            self.checkpoint(
                os.path.join(a.out, "best.pt"),
                {"history": self.history, "training": self.info, "wall_s": round(wall, 1), "samples": self.step * a.batch},
            )
            if self.finetune:
                save_encoder(
                    os.path.join(a.out, "instruction_encoder.pt"),
                    self.encoder,
                    self.vocab,
                    {"fine_tuned_with": os.path.join(a.out, "best.pt")},
                )

    def loop(self) -> dict:
        """Train to the budget (--samples, or --max-minutes on any rank), validating every
        --eval-every samples and at the end; the run's summary."""
        from tqdm import tqdm

        a, dist = self.a, self.dist
        net = dist.wrap(self.model)  # DDP averages the gradients of the ranks' shares
        t0 = time.perf_counter()
        bar = tqdm(total=self.steps, initial=self.step, desc="train", unit="step", disable=not dist.main)
        run_loss: dict[str, float] = {}
        seen_since, stopped = 0, False
        while self.step < self.steps:
            self.train_step(net, run_loss)
            seen_since += a.batch
            wall = self.wall_before + time.perf_counter() - t0
            if self.step % 10 == 0:
                bar.set_postfix(
                    loss=f"{run_loss['total']:.3f}",
                    steer=f"{run_loss['steer']:.3f}",
                    sps=f"{self.step * a.batch / max(wall, 1e-9):.0f}" if not self.wall_before else None,
                )
            bar.update(1)
            over = dist.any(bool(a.max_minutes and wall > a.max_minutes * 60))
            if not (self.step % max(1, a.eval_every // a.batch) == 0 or self.step == self.steps or over):
                continue
            if dist.main:
                self.evaluate_and_save(run_loss, wall)
            dist.barrier()  # rank 0 validates and writes the checkpoints
            if over:
                stopped = True
                break
        bar.close()
        return {
            "best_score": self.best,
            "samples": self.step * a.batch,
            "wall_s": round(self.wall_before + time.perf_counter() - t0, 1),
            "samples_per_s": round(seen_since / max(time.perf_counter() - t0, 1e-9), 1),
            "stopped_by_budget": stopped,
            "processes": dist.world,
        }


def _train(a: argparse.Namespace, command_line: str, dist: Any) -> int:
    """The run, top to bottom: the data, the run's state (embeddings, network, optimiser,
    resume), its card, the loop. A refusal is one line and exit 2."""
    try:
        run = _Run(a, command_line, dist, _load_data(a, dist))
    except _Refused as exc:
        print(f"sdv-train-policy: {exc}")
        return 2
    if dist.main:
        print(json.dumps({k: v for k, v in run.info.items() if k != "command"}))
    summary = run.loop()
    if dist.main:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
