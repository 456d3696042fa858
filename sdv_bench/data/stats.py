"""sdv-dataset-stats: what a folder of episode bags holds.

Frames per low-level command per town family (thesis Table 5.4), instruction counts by
kind (simple, building, skip-junction, ordinal, two-step), episode lengths, weathers and
the share of noisy episodes, from each bag's episode.json. With --check, every bag's
files are checked against the sha256 its episode.json holds (bags are sealed when
recorded), then opened with rosbags' own reader and each per-frame topic's message
count compared with the bag's frame count; --seal gives bags recorded before sealing
their checksums once they read through cleanly.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_data.bag_io import (
    EPISODE_FILE,
    IMAGE_TOPICS,
    PER_FRAME_TOPICS,
    BagIntegrityError,
    image_of,
    seal,
    stored_topic,
    topic_of,
    verify_bag,
    verify_checksums,
)

COMMANDS = ("LANE_FOLLOW", "LEFT", "RIGHT", "STRAIGHT", "STOP")


def check_bag(bag: Path) -> list[str]:
    """Problems found when rosbags reads the bag; [] when every per-frame count matches."""
    from rosbags.highlevel import AnyReader

    meta = json.loads((bag / EPISODE_FILE).read_text())
    problems = []
    try:
        with AnyReader([bag]) as r:
            counts: Counter = Counter()
            stamps: defaultdict[str, set] = defaultdict(set)
            for c, _, raw in r.messages():
                counts[topic_of(c)] += 1
                if topic_of(c) in ("vehicle/odometry",):
                    m: Any = r.deserialize(raw, c.msgtype)
                    stamps[topic_of(c)].add((m.header.stamp.sec, m.header.stamp.nanosec))
    except Exception as exc:  # noqa: BLE001
        return [f"rosbags cannot read it: {exc}"]
    frames = meta["frames"]
    unique = len(stamps["vehicle/odometry"])
    if unique != frames:
        problems.append(f"{unique} distinct odometry stamps, episode.json says {frames} frames")
    for t in PER_FRAME_TOPICS:
        # a camera under today's name or an older bag's (camera/rgb/compressed)
        camera = t.split("/")[1] if t in IMAGE_TOPICS else None
        names = [k for k in counts if k == t or (camera is not None and image_of(k) == camera)]
        n = sum(counts[k] for k in names)
        if n < frames:
            name = names[0] if names else stored_topic(t, True).lstrip("/")
            problems.append(f"{name}: {n} messages for {frames} frames")
    return problems


def openable(bag: Path) -> str | None:
    """None when the bag's data file opens (its summary reads), else why not. Cheap: the
    table without --check must not count a bag whose data is gone or cut off."""
    from rosbags.highlevel import AnyReader

    files = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    if not files:
        return "no .mcap or .db3 file"
    try:
        with AnyReader([bag]):
            pass
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
        return f"cannot open: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    return None


@one_line_errors("sdv-dataset-stats")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-dataset-stats", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("root", help="folder of episode bags")
    ap.add_argument("--check", action="store_true", help="check every bag's checksums, read it with rosbags and check counts")
    ap.add_argument(
        "--seal",
        action="store_true",
        help="with --check: give a bag written before bags were sealed its checksums, once every "
        "message of it deserialises and every image decodes",
    )
    ap.add_argument("--json", help="also write the figures here")
    a = ap.parse_args(argv)
    root = Path(a.root)
    if a.seal and not a.check:
        print("sdv-dataset-stats: --seal needs --check (a bag is sealed only after it was read through)", file=sys.stderr)
        return 2
    if not root.is_dir():
        print(f"sdv-dataset-stats: {root} is not a folder", file=sys.stderr)
        return 2
    fam_cmd: dict[str, Counter] = defaultdict(Counter)
    kinds: dict[str, Counter] = defaultdict(Counter)
    lengths: dict[str, list[int]] = defaultdict(list)
    weathers: dict[str, Counter] = defaultdict(Counter)
    noisy: dict[str, int] = Counter()
    bad = []
    sealed = newly_sealed = 0
    for bag in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        try:
            m = json.loads((bag / EPISODE_FILE).read_text())
        except (OSError, ValueError) as exc:
            bad.append((bag.name, f"episode.json: {exc}"))
            continue
        why = openable(bag)
        if why:  # counted only when its data can at least be opened
            bad.append((bag.name, why))
            continue
        fam = m["town"]["family"]
        fam_cmd[fam].update(m["low_level_commands"])
        kinds[fam][m["instruction"]["kind"]] += 1
        lengths[fam].append(m["frames"])
        weathers[fam][m["weather"]] += 1
        noisy[fam] += bool(m["noise"])
        if a.check:
            try:
                was_sealed = verify_checksums(bag)
            except BagIntegrityError as exc:
                bad.append((bag.name, str(exc)))
                continue
            problems = check_bag(bag)
            bad.extend((bag.name, p) for p in problems)
            sealed += was_sealed
            if a.seal and not was_sealed and not problems:
                try:
                    verify_bag(bag)
                except BagIntegrityError as exc:
                    bad.append((bag.name, str(exc)))
                    continue
                seal(bag)
                newly_sealed += 1
    report: dict[str, Any] = {}
    print(f"{'family':8} {'episodes':>8} " + " ".join(f"{c:>12}" for c in COMMANDS) + f" {'frames':>9}")
    for fam in sorted(fam_cmd):
        tot = sum(fam_cmd[fam].values())
        row = " ".join(f"{fam_cmd[fam][c]:>7} {100 * fam_cmd[fam][c] / tot:3.0f}%" for c in COMMANDS)
        print(f"{fam:8} {len(lengths[fam]):>8} {row} {tot:>9}")
    for fam in sorted(fam_cmd):
        L = np.array(lengths[fam])
        print(
            f"\n{fam}: episode length mean {L.mean():.0f} frames (min {L.min()}, median {np.median(L):.0f}, "
            f"max {L.max()}); noisy episodes {noisy[fam]}/{len(L)}"
        )
        print("  instructions: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds[fam].items())))
        print("  weathers: " + ", ".join(f"{k} {v}" for k, v in sorted(weathers[fam].items())))
        report[fam] = {
            "episodes": len(L),
            "frames_by_command": dict(fam_cmd[fam]),
            "instruction_kinds": dict(kinds[fam]),
            "length_mean": float(L.mean()),
            "length_min": int(L.min()),
            "length_max": int(L.max()),
            "noisy": noisy[fam],
            "weathers": dict(weathers[fam]),
        }
    if a.check:
        print(f"\ncheck: {len(bad)} problem(s)" + "".join(f"\n  {n}: {p}" for n, p in bad))
        print(f"sealed (checksums match): {sealed}" + (f"; newly sealed: {newly_sealed}" if a.seal else ""))
        report["sealed"], report["newly_sealed"] = sealed, newly_sealed
    elif bad:
        print(
            f"\nnot counted, {len(bad)} unreadable bag(s)"
            + "".join(f"\n  {n}: {p}" for n, p in bad)
            + "\n(--check reads every message)"
        )
    report["problems"] = bad
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
    return 1 if (a.check and bad) else 0


if __name__ == "__main__":
    raise SystemExit(main())
