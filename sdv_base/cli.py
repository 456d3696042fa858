"""What every sdv CLI shares: a file-system error (an output folder that cannot be
made, a name too long, a disk that is full) ends in one line and exit 2, not a
traceback (found by fuzzing the CLIs: `--out ""` and a 300-character `--out`); and ROS
discovery on this host only unless ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise, as for
the nodes (sdv-say, sdv-graph's own probe and sender, sdv-segmenter-bench discovered
across the subnet: issue 37)."""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable
from typing import Any


def one_line_errors(prog: str) -> Callable:
    def wrap(main: Callable[..., int | None]) -> Callable[..., int | None]:
        @functools.wraps(main)
        def run(*args: Any, **kwargs: Any) -> Any:
            os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            try:
                return main(*args, **kwargs)
            except OSError as exc:
                where = (
                    f" {exc.filename!r}"
                    if getattr(exc, "filename", None) not in (None, "")
                    else (" ''" if getattr(exc, "filename", None) == "" else "")
                )
                print(f"{prog}: {exc.strerror or exc}{':' + where if where else ''}", file=sys.stderr)
                return 2

        return run

    return wrap


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every sdv CLI's --help: the description as written (its paragraphs and examples
    kept), and each option's default shown where it has one and its help does not already
    say it (a default of None or False, an unset flag, has nothing to show)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or default is None
            or default is False
            or default == []
            or default is argparse.SUPPRESS
            or not action.option_strings
        ):
            return text
        shown = " ".join(map(str, default)) if isinstance(default, list | tuple) else default
        return f"{text} (default: {shown})".replace("%", "%%") if text else f"(default: {shown})"
