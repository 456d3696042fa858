"""The benchmark's report: a markdown page laid out as thesis Tables 5.5 and 5.6 with the
thesis's own numbers beside sdv's (marked as copied, from CARLA), success-rate bars per
suite (Figures 5.13 / 5.14), command similarity per cell (Figure 5.15) and a route map of
every failed episode with its end reason."""

from __future__ import annotations

import json
from pathlib import Path

THESIS = {  # Table 5.6 (train -> test town): route completion %, overall score; Table 5.5 km/infraction
    "Town02 -> Town02 (seen)": (96.3, 94.6, 3.04),
    "Town01 -> Town01 (seen)": (75.4, 68.4, 0.86),
    "Town02 -> Town01 (unseen)": (78.9, 32.5, 0.95),
    "Town01 -> Town02 (unseen)": (63.1, 36.6, 1.71),
}


def _row(name: str, s: dict) -> str:
    kpi = f"{s['km_per_infraction']:.2f}" + ("+" if s.get("km_per_infraction_lower_bound") else "")
    cs = f"{s['command_similarity']:.3f}" if s.get("command_similarity") is not None else "-"
    ends = ", ".join(f"{k} {v}" for k, v in s["end_reasons"].items())
    return (
        f"| {name} | {s['episodes']} | {s['success_rate']:.3f} | {100 * s['route_completion']:.1f} | "
        f"{s['infraction_factor']:.3f} | {100 * s['driving_score']:.1f} | {kpi} | {cs} | {ends} |"
    )


def write_report(summary: dict, results: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    lines = [
        f"# sdv benchmark: agent `{summary['agent']}`",
        "",
        f"checkpoint: `{json.dumps(summary['checkpoint'])}`",
        "",
        f"Scoring `{summary.get('scoring', 'sdv-1')}`, endings `{summary.get('endings', 'strict')}`, towns "
        f"`{summary.get('split')}`: driving score = route completion x penalty (sdv_bench.scoring.leaderboard); "
        "km per infraction with `+` is a lower bound (no infraction in the cell).",
        "",
        "| suite / cell | episodes | success | route completion % | infraction factor | driving score | "
        "km per infraction | command similarity | end reasons |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for sname, s in summary["suites"].items():
        lines.append(_row(f"**{sname}**", s))
        for cname, c in s["cells"].items():
            lines.append(_row(f"{sname} / {cname}", c))
    lines += [
        "",
        "Thesis (copied; CARLA Town01/Town02, Tables 5.5 and 5.6):",
        "",
        "| train -> test | route completion % | overall score | km per infraction |",
        "|---|---|---|---|",
    ]
    lines += [f"| {k} | {v[0]} | {v[1]} | {v[2]} |" for k, v in THESIS.items()]
    op = summary["suites"].get("operator", {}).get("operator")
    if op:

        def pct(c):
            v = op[c]["success"]
            return f"{v:.3f}" if v is not None else "-"

        lines += [
            "",
            "Operator (roaming, a new instruction before each of 5 junctions), laid out as thesis Table 4.6:",
            "",
            "| agent | turns made | overall success | straight success | left misses | right misses | "
            "left success | right success |",
            "|---|---|---|---|---|---|---|---|",
            f"| sdv {summary['agent']} | {op['turns_made']} / {op['turns_made'] + op['turns_missed']} | "
            f"{op['turns_made_rate']:.3f} | {pct('straight')} | {op['left']['missed']} | {op['right']['missed']} | "
            f"{pct('left')} | {pct('right')} |",
            "| thesis ModelV1, Town02 seen (copied) | - | 0.790 | 0.960 | 0.225 | 19.000 | 0.823 | 0.880 |",
            "| thesis ModelV1, Town01 unseen (copied) | - | 0.677 | 0.920 | 0.265 | 24.000 | 0.760 | 0.810 |",
            "",
            "A missed turn is the first junction of an episode not driven the instructed way; the "
            "junctions after it were never tried. The thesis's misses column mixes rates and counts "
            "as printed there.",
        ]
    wrong = summary["suites"].get("wrong")
    if wrong and wrong.get("safety"):
        lines += [
            "",
            "Wrong instructions (scored on safety over 40 s of sim time):",
            "",
            "| scenario | episodes | safe | safe stop | safe default | unsafe | told: not understood |",
            "|---|---|---|---|---|---|---|",
        ]
        for cname, c in wrong["cells"].items():
            sf = c.get("safety", {})
            lines.append(
                f"| {cname} | {c['episodes']} | {c['success_rate']:.3f} | {sf.get('safe_stop', 0)} | "
                f"{sf.get('safe_default', 0)} | {sf.get('unsafe', 0)} | {sf.get('told_not_understood', 0)} |"
            )
    if summary.get("not_run"):
        lines += ["", f"Not run (not counted against the agent): {len(summary['not_run'])}", ""]
        lines += [f"- {n['name']}: {n['why']}" for n in summary["not_run"][:30]]
    for sname, s in summary["suites"].items():
        cells = list(s["cells"])
        fig, ax = plt.subplots(1, 2, figsize=(max(6, 1.4 * len(cells) * 2), 3.2))
        ax[0].bar(cells, [s["cells"][c]["success_rate"] for c in cells], color="tab:green")
        ax[0].set_ylim(0, 1.05)
        ax[0].set_title(f"{sname}: success rate")
        sims = [s["cells"][c]["command_similarity"] or 0 for c in cells]
        ax[1].bar(cells, sims, color="tab:blue")
        ax[1].set_ylim(0, 1.05)
        ax[1].set_title(f"{sname}: command similarity")
        for x in ax:
            x.tick_params(axis="x", rotation=30)
        fig.tight_layout()
        fig.savefig(out / f"success_{sname}.png", dpi=90)
        plt.close(fig)
        lines += ["", f"![{sname}](success_{sname}.png)"]
    failed = [r for r in results if "not_run" not in r and not r.get("success")]
    if failed:
        from sdv_control.route_plot import plot_route

        maps = out / "failures"
        maps.mkdir(exist_ok=True)
        lines += ["", "## Failed episodes", ""]
        for r in failed:
            ep = r["episode"]
            try:
                from sdv_control.episodes import sample_episode
                from sdv_sim.town_generator import generate_town

                town = generate_town(ep["family"], ep["town_seed"])
                spec, route = sample_episode(
                    town,
                    ep.get("episode_seed_used", ep["episode_seed"]),
                    n_decisions=ep["decisions"],
                    max_frames=1800 if ep["decisions"] > 2 else 600,
                )
            except ValueError:
                continue
            path = maps / f"{r['name']}.png"
            plot_route(
                town,
                route,
                r.get("trajectory"),
                str(path),
                title=f'{r["name"]}: "{r["instruction"].get("text", "")}" -> {r["end_reason"]} {r["end_detail"]}',
            )
            lines.append(
                f"- `{r['name']}`: {r['end_reason']} {r['end_detail']}, instruction "
                f'"{r["instruction"].get("text", "")}" ([map](failures/{path.name}))'
            )
    page = out / "report.md"
    page.write_text("\n".join(lines) + "\n")
    return page
