"""Committed results write the README: the headline table is generated from results/,
and the README holds exactly what the files give."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sdv_bench.results import BEGIN, END, headline_table, main, strip, write_readme

ROOT = Path(__file__).resolve().parents[1]


def _episode(name: str, cell: str, ok: bool) -> dict:
    return {
        "name": name,
        "episode": {"suite": "unseen", "cell": cell},
        "end_reason": "success" if ok else "blocked",
        "end_detail": {"since_s": 3.0, "deep": {"x": 1}},
        "success": ok,
        "route_completion": 1.0 if ok else 0.5,
        "driving_score": 0.9 if ok else 0.3,
        "penalty": 0.9 if ok else 0.6,
        "distance_m": 120.0,
        "infraction_counts": {},
        "command_similarity": 0.8,
        "trajectory": [[0, 0]] * 500,
        "trace": [{"frame": 1}],
        "told": [{"understood": True}],
        "legacy": {"success": True, "end_reason": "success", "route_completion": 1.0, "driving_score": 1.0},
    }


def test_strip_keeps_the_scores_and_drops_the_traces():
    run = {"agent": "memory", "split": "test", "suites": {}, "episodes": [_episode("a", "test_towns", True)]}
    s = strip(run)
    e = s["episodes"][0]
    assert "trajectory" not in e and "trace" not in e and "told" not in e and e["told_count"] == 1
    assert e["end_detail"] == {"since_s": 3.0} and e["legacy"]["success"] and s["split"] == "test"


def test_headline_table_from_files_and_the_readme_check(tmp_path):
    (tmp_path / "results").mkdir()
    eps = [_episode(f"e{k}", "test_towns", k < 18) for k in range(20)] + [_episode("w", "heldout_weather", False)]
    (tmp_path / "results" / "r.json").write_text(json.dumps({"episodes": eps}))
    spec = {
        "rows": [
            {"label": "unseen towns", "agent": "memory", "file": "results/r.json", "suite": "unseen", "cells": ["test_towns"]}
        ]
    }
    (tmp_path / "results" / "headline.json").write_text(json.dumps(spec))
    table = headline_table(tmp_path)
    assert "| unseen towns | memory | 20 | 0.90 | 0.70-0.97 | 0.840 | [json](results/r.json) |" in table
    (tmp_path / "README.md").write_text(f"intro\n{BEGIN}\nstale\n{END}\nrest\n")
    assert not write_readme(tmp_path, check=True)
    assert main(["--root", str(tmp_path), "readme", "--check"]) == 1
    assert main(["--root", str(tmp_path), "readme"]) == 0
    assert write_readme(tmp_path, check=True) and (tmp_path / "README.md").read_text().endswith(f"{END}\nrest\n")
    (tmp_path / "README.md").write_text("no markers\n")
    assert main(["--root", str(tmp_path), "readme"]) == 2


def test_add_strips_a_benchmark_file_into_results(tmp_path, capsys):
    src = tmp_path / "run.json"
    src.write_text(json.dumps({"agent": "expert", "episodes": [_episode("a", "test_towns", True)]}))
    assert main(["--root", str(tmp_path), "add", str(src), "--name", "x"]) == 0
    assert json.loads((tmp_path / "results" / "x.json").read_text())["episodes"][0]["name"] == "a"
    assert main(["--root", str(tmp_path), "add", str(tmp_path / "missing.json"), "--name", "y"]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.skipif(not (ROOT / "results" / "headline.json").exists(), reason="no committed results")
def test_the_readmes_headline_table_is_what_the_committed_results_give():
    assert write_readme(ROOT, check=True), "README.md's headline table differs from results/: run ./run.sh sdv-results readme"
    for row in json.loads((ROOT / "results" / "headline.json").read_text())["rows"]:
        assert (ROOT / row["file"]).stat().st_size < 400_000  # results stay small
