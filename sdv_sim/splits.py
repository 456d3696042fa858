"""Train / validation / test towns are disjoint seed ranges (DESIGN.md, Determinism)."""

from __future__ import annotations

TOWN_SPLITS: dict[str, range] = {
    "train": range(0, 1000),
    "val": range(1000, 1100),
    "test": range(1100, 1_000_000),
}


def split_of(town_seed: int) -> str:
    for name, r in TOWN_SPLITS.items():
        if town_seed in r:
            return name
    raise ValueError(f"town seed {town_seed} is in no split")
