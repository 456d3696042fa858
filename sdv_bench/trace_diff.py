"""Compare two sdv-closed-loop traces (--trace) episode by episode: the proof that a
change of structure did not change behaviour. Prints, per episode, "same" or the first
frame where the two differ and how; exits 1 when any episode differs.

    python -m sdv_bench.trace_diff BEFORE.json AFTER.json
"""

from __future__ import annotations

import json
import sys


def first_difference(a: list, b: list) -> tuple[int, list | None, list | None] | None:
    """(frame, row in a, row in b) of the first frame that differs, None when none does."""
    for k in range(max(len(a), len(b))):
        ra = a[k] if k < len(a) else None
        rb = b[k] if k < len(b) else None
        if ra != rb:
            return k, ra, rb
    return None


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m sdv_bench.trace_diff BEFORE.json AFTER.json")
        return 2
    with open(args[0]) as f:
        before = json.load(f)
    with open(args[1]) as f:
        after = json.load(f)
    differ = 0
    for name in sorted(set(before) | set(after)):
        if name not in before or name not in after:
            print(f"{name}: only in {'AFTER' if name not in before else 'BEFORE'}")
            differ += 1
            continue
        d = first_difference(before[name], after[name])
        if d is None:
            print(f"{name}: same ({len(before[name])} frames)")
        else:
            differ += 1
            print(f"{name}: differs from frame {d[0]}: {d[1]} -> {d[2]}")
    print(f"{len(set(before) | set(after)) - differ} of {len(set(before) | set(after))} episodes the same")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
