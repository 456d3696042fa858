"""python -m sdv_control.policy.network.checkpoint_cli: export a checkpoint for shipping
(no optimiser state) or print its per-head validation table, for ModelV2-family and
ModelV1 checkpoints alike. Apart from the format (checkpoint.py), so that the format does
not import ModelV1 and ModelV1 can import the format."""

from __future__ import annotations

import os
import sys

from sdv_control.policy.network.checkpoint import PolicyCheckpointError, export, peek_format, read
from sdv_control.policy.network.modelv1 import export as export_v1
from sdv_control.policy.network.modelv1 import load_training_state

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
    """python -m sdv_control.policy.network.checkpoint_cli SRC DST: export SRC for shipping;
    python -m sdv_control.policy.network.checkpoint_cli --table CKPT: its validation table."""

    args = sys.argv[1:] if argv is None else argv
    if len(args) == 2 and args[0] == "--table":
        try:
            print(validation_table(args[1]))
        except PolicyCheckpointError as exc:
            print(f"table: {exc}")
            return 2
        return 0
    if len(args) != 2:
        print("usage: python -m sdv_control.policy.network.checkpoint_cli SRC.pt DST.pt | --table CKPT.pt")
        return 2
    try:
        if peek_format(args[0]) == "sdv-modelv1/1":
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
