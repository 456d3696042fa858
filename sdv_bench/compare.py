"""sdv-benchmark-compare: benchmark results of several agents side by side, one table.

Reads the `--json` files that sdv-benchmark wrote and prints markdown: per agent, the
success rate and driving score of every suite, km per infraction, and beside them the
published numbers of the thesis and of Codevilla et al. 2018 as the thesis quotes them
(Tables 4.4 and 4.5; ModelV2 from Tables 5.5 and 5.6), marked as copied: they come from
CARLA Town01/Town02, another simulator with other routes, so they set the scale, not a
ranking. Then the per-cell success rates, so a reader sees where each agent wins.
Only episodes that every agent ran are compared (equal terms).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_bench.scoring.sdv1 import wilson

# (success seen, success unseen, km per infraction seen, km per infraction unseen), copied.
PUBLISHED = {
    "noconditional": (0.24, 0.30, 1.87, 1.22),
    "gcil": (0.20, 0.26, 5.76, 0.89),
    "cil": (0.88, 0.64, 2.34, 1.18),
    "modelv1": (0.72, 0.42, 1.03, 0.745),
}
# ModelV2's success rates are only in Figures 5.13/5.14; Table 5.6 gives its overall score.
PUBLISHED_MODELV2 = "overall score 94.6 seen / 32.5 unseen (Table 5.6, Town02-trained); km/infraction 3.04 / 0.95"


def _episodes(paths: list[Path]) -> tuple[dict, dict[str, dict]]:
    """The episodes of one agent, from one or more result files (runs of the same
    checkpoint on different suites)."""
    eps: dict[str, dict] = {}
    d: dict = {}
    for path in paths:
        d = json.loads(path.read_text())
        eps.update({e["name"]: e for e in d.get("episodes", []) if "not_run" not in e})
    return d, eps


def _stats(eps: list[dict]) -> dict:
    n = len(eps)
    if not n:
        return {"n": 0}
    km = sum(e.get("distance_m", 0.0) for e in eps) / 1000.0
    inf = sum(sum(e.get("infraction_counts", {}).values()) for e in eps)
    return {
        "n": n,
        "success": sum(bool(e.get("success")) for e in eps) / n,
        "score": sum(e.get("driving_score", 0.0) for e in eps) / n,
        "completion": sum(e.get("route_completion", 0.0) for e in eps) / n,
        "km_per_inf": km / max(inf, 1),
        "km_lower_bound": inf == 0,
        "ends": {
            r: sum(e.get("end_reason") == r for e in eps)
            for r in ("wrong_turn", "collision", "route_deviation", "blocked", "timeout")
        },
    }


def compare(paths: list[list[Path]], names: list[str]) -> str:
    loaded = [_episodes(p) for p in paths]
    common = set.intersection(*(set(eps) for _, eps in loaded)) if loaded else set()
    suites: dict[str, dict[str, list[str]]] = {}
    for name in sorted(common):
        ep = loaded[0][1][name]["episode"]
        suites.setdefault(ep["suite"], {}).setdefault(ep["cell"], []).append(name)
    suite_names = list(suites)
    lines = [
        f"{len(common)} episodes that every agent ran; success rate / mean driving score (x100) per suite.",
        "",
        "| agent | " + " | ".join(suite_names) + " | all | all: success 95% interval | failures: wrong turn / "
        "collision / deviation / blocked / timeout | km per infraction | "
        "published success seen / unseen (copied, CARLA) |",
        "|---|" + "---|" * (len(suite_names) + 5),
    ]
    for nm, (_, eps) in zip(names, loaded, strict=False):
        cells = []
        for s in suite_names:
            st = _stats([eps[n] for c in suites[s].values() for n in c])
            cells.append(f"{st['success']:.2f} / {100 * st['score']:.0f}")
        al = _stats([eps[n] for n in common])
        pub = PUBLISHED.get(nm.split()[0].lower())
        pub_s = (
            f"{pub[0]:.2f} / {pub[1]:.2f} (km/inf {pub[2]} / {pub[3]})"
            if pub
            else PUBLISHED_MODELV2
            if nm.lower().startswith("modelv2")
            else "-"
        )
        kpi = f"{al['km_per_inf']:.2f}" + ("+" if al["km_lower_bound"] else "")
        lo, hi = wilson(round(al["success"] * al["n"]), al["n"])
        lines.append(
            f"| {nm} | " + " | ".join(cells) + f" | {al['success']:.2f} / {100 * al['score']:.0f} | "
            f"{lo:.2f}-{hi:.2f} | {' / '.join(str(v) for v in al['ends'].values())} | {kpi} | {pub_s} |"
        )
    lines += [
        "",
        "Success rate per cell:",
        "",
        "| suite / cell | episodes | " + " | ".join(names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for s, suite_cells in suites.items():
        for c, eps_names in suite_cells.items():
            row = [f"{_stats([eps[n] for n in eps_names])['success']:.2f}" for _, eps in loaded]
            lines.append(f"| {s} / {c} | {len(eps_names)} | " + " | ".join(row) + " |")
    return "\n".join(lines)


@one_line_errors("sdv-benchmark-compare")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-benchmark-compare", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument(
        "results",
        nargs="+",
        help="NAME=FILE.json[+FILE2.json...] (the --json of sdv-benchmark; several files of one agent's runs are joined)",
    )
    ap.add_argument("--md", help="also write the table to this markdown file")
    a = ap.parse_args(argv)
    names, paths = [], []
    for r in a.results:
        name, sep, path = r.partition("=")
        if not sep:
            name, path = Path(r).stem, r
        files = [Path(f) for f in path.split("+")]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            print(f"sdv-benchmark-compare: {missing[0]} does not exist", file=sys.stderr)
            return 2
        names.append(name)
        paths.append(files)
    try:
        text = compare(paths, names)
    except (ValueError, KeyError) as exc:
        print(f"sdv-benchmark-compare: not a benchmark result: {exc}", file=sys.stderr)
        return 2
    print(text)
    if a.md:
        Path(a.md).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
