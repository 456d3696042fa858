"""JSON from the network, read so that no message can stop a node.

`json.loads` recurses once per nesting level: 999 bytes of `[` raised RecursionError and
killed the node that read them (issue 37's probe: the encoder, the expert, the benchmark,
the viewer). `loads` checks the size and the nesting depth first, with a scan that cannot
recurse, and raises ValueError (which every callback already handles) for anything that
is not a bounded JSON document.
"""

from __future__ import annotations

import json
from typing import Any

MAX_BYTES = 1 << 20
MAX_DEPTH = 32


def nesting_depth(text: str) -> int:
    """The deepest nesting of [ and { outside strings (a JSON document's depth)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def loads(text: str | bytes, max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH, want: type | None = dict) -> Any:
    """The document in `text`; ValueError when it is too big, too deep, not JSON, or (with
    `want`) not of that type."""
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"not UTF-8: {exc}") from None
    if len(text) > max_bytes:
        raise ValueError(f"JSON of {len(text)} bytes; at most {max_bytes}")
    depth = nesting_depth(text)
    if depth > max_depth:
        raise ValueError(f"JSON nested {depth} deep; at most {max_depth}")
    try:
        doc = json.loads(text)
    except (RecursionError, TypeError) as exc:  # ValueError passes through as it is
        raise ValueError(f"unreadable JSON: {type(exc).__name__}") from None
    if want is not None and not isinstance(doc, want):
        raise ValueError(f"expected a JSON {want.__name__}, got {type(doc).__name__}")
    return doc
