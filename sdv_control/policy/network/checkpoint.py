"""Policy checkpoints: weights, the network configuration, the segmentation class table,
the command table and the identity of the instruction encoder the policy was trained
with. Loaded with `weights_only=True`, so a crafted file cannot run code; anything that
does not match is refused in one line naming what differs."""

from __future__ import annotations

import os

import torch

from sdv_control.policy.network.model import COMMAND_CLASSES, ModelV2, PolicyConfig, agent_name
from sdv_perception.classes import CLASS_NAMES

FORMAT = "sdv-policy/1"
CHECKPOINT_DIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), "checkpoints")
DEFAULT_CHECKPOINT = os.path.join(CHECKPOINT_DIR, "policy.pt")  # ModelV2
# The main driver the node starts with and the demo drives: the memory policy.
MAIN_DRIVER = os.path.join(CHECKPOINT_DIR, "memory.pt")


def shipped_checkpoint(agent: str) -> str:
    """The shipped checkpoint of an agent: ModelV2 is policy.pt, a baseline <agent>.pt."""
    return DEFAULT_CHECKPOINT if agent in ("modelv2", "policy") else os.path.join(CHECKPOINT_DIR, f"{agent}.pt")


class PolicyCheckpointError(ValueError):
    pass


def save(path: str, model: ModelV2, encoder_identity: str | None, extra: dict | None = None) -> None:
    tmp = path + ".tmp"
    torch.save(
        {
            "format": FORMAT,
            "config": model.cfg.to_dict(),
            "class_names": list(CLASS_NAMES),
            "command_classes": list(COMMAND_CLASSES),
            "encoder_identity": encoder_identity,
            "state_dict": model.state_dict(),
            "extra": extra or {},
        },
        tmp,
    )
    os.replace(tmp, path)  # a stopped run never leaves a half-written checkpoint


def agent_of_file(ck) -> str:
    """Which agent a loaded checkpoint dict belongs to, for refusals that say so."""
    if not isinstance(ck, dict):
        return "non-sdv"
    if ck.get("format") == FORMAT:
        try:
            return agent_name(PolicyConfig.from_dict(ck["config"]))
        except (KeyError, TypeError, ValueError):
            return "malformed sdv policy"
    return {"sdv-modelv1/1": "modelv1", "sdv-modelv1-nlp/1": "ModelV1 NLP block"}.get(str(ck.get("format")), "non-sdv")


def load_file(path: str, what: str = "policy checkpoint"):
    """The object a checkpoint file holds, read with `weights_only=True` (a crafted file
    cannot run code), or PolicyCheckpointError in one line; shared by every policy loader."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise PolicyCheckpointError(f"{what} {path} does not exist") from None
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds on bad or unsafe files
        raise PolicyCheckpointError(f"cannot read {what} {path}: {str(exc).splitlines()[0]}") from None


def peek_format(path: str) -> str | None:
    """The format tag of a checkpoint file (None when unreadable: the loader says why)."""
    try:
        ck = load_file(path)
    except PolicyCheckpointError:
        return None
    return ck.get("format") if isinstance(ck, dict) else None


def peek_config(path: str) -> dict:
    """The network configuration of any sdv policy checkpoint (ModelV2 family or ModelV1)."""
    ck = load_file(path)
    if not isinstance(ck, dict) or "config" not in ck:
        raise PolicyCheckpointError(f"{path} is not an sdv policy checkpoint")
    return ck["config"]


def read(path: str) -> dict:
    ck = load_file(path)
    if isinstance(ck, dict) and ck.get("format") in ("sdv-modelv1/1", "sdv-modelv1-nlp/1"):
        raise PolicyCheckpointError(f"{path} is a {agent_of_file(ck)} checkpoint; serve it with agent modelv1")
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        kind = ck.get("format") if isinstance(ck, dict) else None
        raise PolicyCheckpointError(f"{path} is not an sdv policy checkpoint" + (f" (it is {kind!r})" if kind else ""))
    return ck


def load(path: str, class_names: tuple[str, ...] = CLASS_NAMES, agent: str | None = None) -> tuple[ModelV2, dict]:
    """(model in eval mode, checkpoint dict without the weights). `agent` (modelv2,
    noconditional, gcil, cil) refuses a checkpoint of another agent."""
    ck = read(path)
    if tuple(ck["class_names"]) != tuple(class_names):
        raise PolicyCheckpointError(
            f"{path} was trained for segmentation classes {list(ck['class_names'])}, but the segmenter uses {list(class_names)}"
        )
    if tuple(ck["command_classes"]) != COMMAND_CLASSES:
        raise PolicyCheckpointError(
            f"{path} predicts commands {list(ck['command_classes'])}, this policy reads {list(COMMAND_CLASSES)}"
        )
    try:
        cfg = PolicyConfig.from_dict(ck["config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise PolicyCheckpointError(f"{path}: bad network configuration: {exc}") from None
    if agent and agent_name(cfg) != agent:
        raise PolicyCheckpointError(f"{path} is a {agent_name(cfg)} checkpoint, not {agent}")
    model = ModelV2(cfg)
    try:
        model.load_state_dict(ck["state_dict"])
    except RuntimeError as exc:
        raise PolicyCheckpointError(f"{path}: weights do not fit the network {cfg}: {str(exc).splitlines()[0]}") from None
    model.eval()
    info = {k: v for k, v in ck.items() if k != "state_dict"}
    return model, info


def export(src: str, dst: str) -> dict:
    """A checkpoint to ship: the weights and what describes them, without the optimiser
    and schedule state that `last.pt` carries for resuming (a third of the size)."""
    model, info = load(src)
    ex = info.get("extra", {})
    keep = {k: ex[k] for k in ("training", "history", "wall_s", "samples", "step") if k in ex}
    keep["exported_from"] = os.path.basename(src)
    save(dst, model, info.get("encoder_identity"), keep)
    return keep
