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


VAL_COLUMNS = (
    ("steer_mae", "steer MAE"),
    ("throttle_mae", "throttle MAE"),
    ("brake_mae", "brake MAE"),
    ("target_speed_mae_mps", "target speed MAE m/s"),
    ("speed_mae_mps", "speed MAE m/s"),
    ("command_acc", "command acc"),
    ("light_present_acc", "light present acc"),
    ("light_state_acc", "light state acc"),
    ("limit_present_acc", "limit present acc"),
    ("limit_value_acc", "limit value acc"),
)
# the memory policy's heads: in-junction, the command on the decision frames, sides offered
MEMORY_COLUMNS = (("junction_acc", "junction acc"), ("decision_command_acc", "decision command acc"), ("sides_acc", "sides acc"))


def validation_table(path: str) -> str:
    """The per-head validation figures of a checkpoint's last evaluation, as markdown."""
    if peek_format(path) == "sdv-modelv1/1":
        from sdv_control.policy.network.modelv1 import load_training_state

        info = load_training_state(path)
    else:
        info = read(path)
    hist = info["extra"].get("history") or []
    if not hist:
        return "(no validation history in the checkpoint)"
    h = hist[-1]
    cols = VAL_COLUMNS + tuple(c for c in MEMORY_COLUMNS if any(c[0] in r for r in h["val"].values()))
    rows = [
        f"after {h['samples']:,} samples, {h['wall_s'] / 60:.1f} min",
        "",
        "| set | frames | " + " | ".join(c for _, c in cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    for name, r in h["val"].items():
        cells = [("-" if r.get(k) is None else f"{r[k]:.3f}") for k, _ in cols]
        rows.append(f"| {name} | {r['frames']} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """python -m sdv_control.policy.network.checkpoint SRC DST: export SRC for shipping;
    python -m sdv_control.policy.network.checkpoint --table CKPT: its validation table."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    if len(args) == 2 and args[0] == "--table":
        try:
            print(validation_table(args[1]))
        except PolicyCheckpointError as exc:
            print(f"table: {exc}")
            return 2
        return 0
    if len(args) != 2:
        print("usage: python -m sdv_control.policy.network.checkpoint SRC.pt DST.pt | --table CKPT.pt")
        return 2
    try:
        if peek_format(args[0]) == "sdv-modelv1/1":
            from sdv_control.policy.network.modelv1 import export as export_v1

            export_v1(*args)
        else:
            export(*args)
    except PolicyCheckpointError as exc:
        print(f"export: {exc}")
        return 2
    print(f"wrote {args[1]} ({os.path.getsize(args[1]) / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
