"""Argument types shared by the console scripts of every package.

Kept at the bottom of the import graph (it imports nothing of sdv), so that a CLI of any
layer can reject a bad value in argparse's own one line instead of failing later with a
traceback from the library the value is passed to.
"""

from __future__ import annotations

import argparse


def positive_int(text: str) -> int:
    """An integer of at least 1, e.g. `--threads` (torch.set_num_threads(0) raises)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value
