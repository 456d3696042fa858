"""Argument types shared by the console scripts of every package.

Kept at the bottom of the import graph (it imports nothing of sdv), so that a CLI of any
layer can reject a bad value in argparse's own one line instead of failing later with a
traceback from the library the value is passed to.
"""

from __future__ import annotations

import argparse


def _int_at_least(text: str, lowest: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < lowest:
        raise argparse.ArgumentTypeError(f"must be at least {lowest}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An integer of at least 1, e.g. `--threads` (torch.set_num_threads(0) raises)."""
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    """An integer of at least 0, e.g. a seed (numpy refuses a negative one) or a count where 0 skips."""
    return _int_at_least(text, 0)


def positive_float(text: str) -> float:
    """A finite number above 0, e.g. a learning rate (torch's optimisers raise on 0, NaN
    takes the weights with it)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (0.0 < value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number above 0, got {text}")
    return value


MAX_DOMAIN_ID = 232  # the largest ROS 2 domain id on Linux (Fast DDS' port arithmetic)


def ros_domain_id(text: str) -> int:
    """A ROS domain id, 0..232 (rclpy raises on a negative one only when a node starts)."""
    value = non_negative_int(text)
    if value > MAX_DOMAIN_ID:
        raise argparse.ArgumentTypeError(f"a ROS domain id is 0..{MAX_DOMAIN_ID}, got {value}")
    return value
