"""How the live understanding reads a passenger's own words: the hand-written held-out set
`test/data/natural_instructions.tsv` (issue 32: 307 instructions in eleven categories, each
with the plan it means), scored per category.

    python -m sdv_language.natural_eval [--json F] [--show misread,refused]

An instruction is *handled* when it is read as meant: the same steps (direction and
place: the next junction or light, the n-th junction, the n-th turn to a side, a
landmark), the same control intent, or refused when it must be; *refused* when an
instruction meant to be followed was refused (safe, but not understood); *misread* when it
was taken with another plan than the one meant, or taken when it had to be refused (worse
than any refusal). For refusals the class of the reason is reported too.

The set is held out: nothing is trained on it and no word, template or rule is added
because of it; read it only to report.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

from sdv_base.cli import HelpFormatter

DATA = Path(__file__).resolve().parents[1] / "test" / "data" / "natural_instructions.tsv"
CATEGORIES = (
    "plain",
    "landmark",
    "ordinal_skip",
    "two_step",
    "polite_hesitant",
    "typos_casing",
    "negation",
    "self_correction",
    "must_refuse",
    "other_language",
    "control",
)
REFUSALS = ("impossible", "unknown_place", "ambiguous", "not_english", "not_instruction")


@dataclass(frozen=True)
class Row:
    category: str
    text: str
    expected: str


def read_rows(path: Path = DATA) -> list[Row]:
    """The set's rows; ValueError naming the line for one that is malformed."""
    rows = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split("\t")
        if len(parts) != 3 or parts[0] not in CATEGORIES or not valid_expected(parts[2]):
            raise ValueError(f"{path}:{n}: expected CATEGORY<TAB>TEXT<TAB>PLAN, got {line!r}")
        rows.append(Row(*parts))
    return rows


def valid_expected(expected: str) -> bool:
    if expected.startswith("intent:"):
        return expected[7:] in ("stop", "wait", "resume", "cancel")
    if expected.startswith("refuse:"):
        return expected[7:] in REFUSALS
    for step in expected.split(" ; "):
        d, _, where = step.partition("@")
        if d not in ("LEFT", "RIGHT", "STRAIGHT"):
            return False
        kind, _, k = where.partition(":")
        if not (where in ("next", "light", "landmark") or (kind in ("junction", "side") and k.isdigit())):
            return False
    return True


def reading(text: str, vocab, understander=None) -> tuple[str, str]:
    """(what the judge made of it in the set's notation, the reason when it was refused):
    the learned model when an `understander` is given, else the rule gate."""
    from .learned_gate import rule_notation
    from .understanding import understand

    if understander is not None:
        from .learned_gate import judge

        u = judge(text, understander, vocab)  # as the node judges: with the rule gate as second opinion
        if u.intent:
            return f"intent:{u.intent}", ""
        if not u.understood:
            return "refused", u.reason
        return u.extra["reading"], ""
    u = understand(text, vocab)
    if u.intent:
        return f"intent:{u.intent}", ""
    if not u.understood:
        return "refused", u.reason
    return rule_notation(u.text), ""


def refusal_class(reason: str) -> str:
    from .understanding import ONLY_ENGLISH

    r = reason.lower()
    if reason.startswith(ONLY_ENGLISH[:24]):
        return "not_english"
    if "not something i can do" in r:
        return "impossible"
    if "don't know the landmark" in r or "no such place" in r:
        return "unknown_place"
    if any(k in r for k in ("left or right", "which way", "where not to", "one at a time", "both to go")):
        return "ambiguous"
    return "not_instruction"


def score(rows: list[Row], vocab, understander=None) -> dict:
    from .learned_gate import same_plan

    per: dict[str, Counter] = defaultdict(Counter)
    examples: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        got, reason = reading(row.text, vocab, understander)
        c = per[row.category]
        c["n"] += 1
        if row.expected.startswith("refuse:"):
            if got == "refused":
                c["handled"] += 1
                c["refusal_class_right"] += int(refusal_class(reason) == row.expected[7:])
            else:
                c["misread"] += 1
                examples["misread"].append({"text": row.text, "expected": row.expected, "got": got})
        elif got == "refused":
            c["refused"] += 1
            examples["refused"].append({"text": row.text, "expected": row.expected, "reason": reason})
        elif same_plan(got, row.expected):
            c["handled"] += 1
        else:
            c["misread"] += 1
            examples["misread"].append({"text": row.text, "expected": row.expected, "got": got})
    total = sum(per.values(), Counter())
    categories = {
        name: dict(per[name]) | {"handled_rate": round(per[name]["handled"] / per[name]["n"], 3)}
        for name in CATEGORIES
        if name in per
    }
    everything = dict(total) | {"handled_rate": round(total["handled"] / total["n"], 3)}
    return {"categories": categories, "all": everything, "examples": dict(examples)}


def phrasing_lines(rows: list[Row]) -> list[tuple[str, str]]:
    """(ACTION, text) of every instruction of the set that asks for one way at the next
    junction, its braces escaped for the benchmark's template format."""
    out = []
    for row in rows:
        d, _, where = row.expected.partition("@")
        if where == "next" and " ; " not in row.expected:
            out.append((d, row.text.replace("{", "{{").replace("}", "}}")))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sdv_language.natural_eval", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--show", default="misread", help="comma-separated: misread, refused (default misread)")
    ap.add_argument(
        "--understanding",
        choices=("learned", "rules"),
        default="learned",
        help="the judge scored (default: learned, the node's default)",
    )
    ap.add_argument("--checkpoint", default="", help="understanding model checkpoint (default: the shipped one)")
    ap.add_argument(
        "--phrasings",
        help="write the set's one-step instructions at the next junction as an sdv-benchmark phrasings file "
        "(ACTION<TAB>TEXT) to this path and stop: the closed loop driven on a passenger's own words",
    )
    a = ap.parse_args(argv)
    if a.phrasings:
        lines = phrasing_lines(read_rows())
        Path(a.phrasings).parent.mkdir(parents=True, exist_ok=True)
        Path(a.phrasings).write_text(
            "# The held-out natural set's one-step instructions at the next junction (python -m sdv_language.natural_eval\n"
            "# --phrasings): for sdv-benchmark --suite phrasing --phrasings; evaluation only, never trained on.\n"
            + "".join(f"{d}\t{t}\n" for d, t in lines)
        )
        print(f"wrote {len(lines)} phrasings to {a.phrasings}")
        return 0
    from .classifier import DEFAULT_CHECKPOINT
    from .encoder import load

    vocab = load(DEFAULT_CHECKPOINT)[1]
    understander = None
    if a.understanding == "learned":
        from .understanding_model import DEFAULT_CHECKPOINT as UNDERSTANDING
        from .understanding_model import UnderstandingError
        from .understanding_model import load as load_understander

        try:
            understander = load_understander(a.checkpoint or UNDERSTANDING)
        except UnderstandingError as exc:
            print(f"natural_eval: {exc}", file=sys.stderr)
            return 2
    try:
        rows = read_rows()
    except (OSError, ValueError) as exc:
        print(f"natural_eval: {exc}", file=sys.stderr)
        return 2
    res = score(rows, vocab, understander) | {"understanding": a.understanding}
    print("| category | n | handled | refused | misread | refusal class right |\n|---|---|---|---|---|---|")
    for name, c in [*res["categories"].items(), ("all", res["all"])]:
        print(
            f"| {name} | {c['n']} | {c.get('handled', 0)} ({c['handled_rate']:.2f}) | {c.get('refused', 0)} | "
            f"{c.get('misread', 0)} | {c.get('refusal_class_right', '-')} |"
        )
    for kind in a.show.split(","):
        for e in res["examples"].get(kind.strip(), []):
            print(f"{kind}: {e}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
