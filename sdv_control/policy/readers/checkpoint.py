"""Checkpoint files of the small reader networks beside the policy (lamp.py,
landmark.py): one dict of kind, configuration, weights and extra figures, written
atomically, and read back with a one-line refusal of anything else, so a wrong file
passed as a reader is named rather than half loaded. Pure torch (no rclpy)."""

from __future__ import annotations

import os
from dataclasses import asdict
from typing import Any, Self

import torch
from torch import nn


class WidthsConfig:
    """`to_dict` / `from_dict` of a reader's frozen dataclass configuration, whose
    `widths` tuple a checkpoint stores as a list."""

    def to_dict(self) -> dict:
        d = asdict(self)  # type: ignore[call-overload]
        d["widths"] = list(d["widths"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        d = dict(d)
        d["widths"] = tuple(d["widths"])
        return cls(**d)


def save_reader(path: str, kind: str, model: nn.Module, config: dict, extra: dict) -> None:
    tmp = f"{path}.tmp"
    torch.save({"kind": kind, "config": config, "state_dict": model.state_dict(), "extra": extra}, tmp)
    os.replace(tmp, path)


def read_reader(path: str, kind: str, name: str) -> dict:
    """The checkpoint dict of a reader of `kind` ("lamp", "landmark": `name`); ValueError
    with one line for a missing, unreadable or foreign file."""
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"no {name}-reader checkpoint at {path}") from None
    except Exception as exc:  # a truncated or foreign file
        raise ValueError(f"{path} is not a readable checkpoint: {str(exc).splitlines()[0]}") from None
    if not isinstance(ck, dict) or ck.get("kind") != kind:
        got = ck.get("kind") if isinstance(ck, dict) else type(ck).__name__
        raise ValueError(f"{path} is a {got!r} checkpoint, not a {name} reader ({kind})")
    return ck
