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


def tcp_port(text: str) -> int:
    """A TCP port, 0..65535 (0: any free one)."""
    value = non_negative_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 0..65535, got {value}")
    return value


def parse_range(text: str) -> list[int]:
    """'0-9' or '0,3,5' or '2' to a list of non-negative ints, or ValueError saying what
    is wrong."""
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-")
                out += list(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        out = []
    if not out or min(out) < 0:
        raise ValueError(f"bad range {text!r}; use e.g. 0-9 or 0,3,5")
    return out


def int_range(text: str) -> str:
    """An argparse type for a range of seeds or counts ('0-9', '0,3,5'): checked as it is
    parsed, so a bad one is answered with the flag's name; kept as text for parse_range."""
    try:
        parse_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text
