"""Segmenter checkpoints: weights plus the class table they were trained for."""

from __future__ import annotations

import torch

from .classes import CLASS_NAMES
from .unet import UNet

FORMAT = "sdv-segmenter/1"


class CheckpointError(ValueError):
    pass


def save(path: str, model: UNet, extra: dict | None = None, class_names: tuple[str, ...] = CLASS_NAMES) -> None:
    torch.save(
        {
            "format": FORMAT,
            "class_names": list(class_names),
            "config": model.config,
            "state_dict": model.state_dict(),
            "extra": extra or {},
        },
        path,
    )


def load(path: str, class_names: tuple[str, ...] = CLASS_NAMES, inference: bool = False) -> tuple[UNet, dict]:
    """The model (fused for CPU inference when `inference`) and the checkpoint's extra dict."""
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)  # a crafted file cannot run code
    except Exception as exc:  # noqa: BLE001
        raise CheckpointError(f"cannot read segmenter checkpoint {path}: {exc}") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an sdv segmenter checkpoint")
    if tuple(ck["class_names"]) != tuple(class_names):
        raise CheckpointError(
            f"{path} was trained for classes {list(ck['class_names'])}, but this segmenter uses {list(class_names)}"
        )
    model = UNet(**ck["config"])
    state = dict(ck["state_dict"])
    state.setdefault("logit_bias", torch.zeros(model.config["n_classes"]))  # checkpoints from before calibration
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit UNet{ck['config']}: {str(exc).splitlines()[0]}") from None
    model.eval()
    if inference:
        model.for_inference()
    return model, ck.get("extra", {})
