"""--backend ray for sdv-collect and sdv-benchmark on a local Ray instance: the same
episodes give the same bags and the same scores as the process pool, concurrent workers
hold distinct ROS domains, bags from "another host" are shipped back whole, and a
worker that dies has its episode redone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray")
BIN = os.path.dirname(sys.executable)
needs_exe = pytest.mark.skipif(
    not os.path.exists(os.path.join(BIN, "sdv-collect")), reason="package not pip-installed in this environment"
)


def cli(name: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [os.path.join(BIN, name), *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", **(env or {})),
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def bag_facts(root: Path) -> dict:
    out = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        m = json.loads((d / "episode.json").read_text())
        out[d.name] = {k: m[k] for k in ("frames", "route", "instruction")}
        # the control answering the last frame races the episode's end, and the per-frame
        # command list follows re-offered frames: timing, in either backend; the latched
        # town description is recorded once more by a worker's later episodes
        out[d.name]["sensors"] = {
            t: n for t, n in m["message_counts"].items() if t not in ("vehicle/control", "expert/command", "sim/town")
        }
    return out


@needs_exe
def test_collect_through_ray_matches_the_process_pool_and_resumes(tmp_path):
    from conftest import reserved_domain

    from sdv_data.bag_io import verify_checksums

    common = [
        "--families",
        "dense",
        "--town-seeds",
        "0-1",
        "--episodes-per-family",
        "3",
        "--width",
        "64",
        "--height",
        "32",
        "--npcs",
        "0",
        "--workers",
        "2",
        "--noise-fraction",
        "0",
        "--domain-base",
        str(reserved_domain(11)),
    ]
    cli("sdv-collect", "--out", str(tmp_path / "pool"), *common)
    r = cli(
        "sdv-collect", "--out", str(tmp_path / "ray"), "--backend", "ray", *common, env={"SDV_RAY_SHIP_BAGS": "1"}
    )  # as if the workers ran on another host
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["backend"] == "ray" and summary["episodes_ok"] == 3
    assert len({w["domain"] for w in summary["ray_workers"]}) == 2  # concurrent workers, own domains
    assert not any(w["local"] for w in summary["ray_workers"])
    assert bag_facts(tmp_path / "pool") == bag_facts(tmp_path / "ray")
    assert all(verify_checksums(p) for p in (tmp_path / "ray").iterdir() if p.is_dir() and p.name[0] != ".")
    # resume: a complete bag is kept, a half-written one is redone
    first = sorted(p for p in (tmp_path / "ray").iterdir() if p.is_dir() and p.name[0] != ".")[0]
    (tmp_path / "ray" / ".partial").mkdir(exist_ok=True)
    first.rename(tmp_path / "ray" / ".partial" / first.name)
    r = cli("sdv-collect", "--out", str(tmp_path / "ray"), "--backend", "ray", *common)
    assert "1 to collect" in r.stdout and json.loads(r.stdout.strip().splitlines()[-1])["episodes_ok"] == 1
    assert bag_facts(tmp_path / "pool") == bag_facts(tmp_path / "ray")


@needs_exe
def test_benchmark_through_ray_scores_like_the_process_pool_and_redoes_a_dead_worker(tmp_path):
    from conftest import reserved_domain

    base = [
        "--agent",
        "expert",
        "--suite",
        "quick",
        "--episodes",
        "1",
        "--workers",
        "2",
        "--no-report",
        "--domain-base",
        str(reserved_domain(11)),
    ]
    cli("sdv-benchmark", *base, "--out", str(tmp_path / "pool"), "--json", str(tmp_path / "pool.json"))
    first = json.loads((tmp_path / "pool.json").read_text())
    victim = sorted(e["name"] for e in first["episodes"])[0]
    cli(
        "sdv-benchmark",
        *base,
        "--backend",
        "ray",
        "--out",
        str(tmp_path / "ray"),
        "--json",
        str(tmp_path / "ray.json"),
        env={"SDV_BENCH_KILL_ONCE": f"{victim}:{tmp_path / 'killed'}"},
    )
    assert (tmp_path / "killed").exists()  # an actor died and its episode was redone

    def strip(s):
        s.pop("wall_s", None)
        eps = []
        for e in s["episodes"]:
            e = {k: v for k, v in e.items() if k != "wall_s"}
            # when an asynchronous answer was heard is wall-clock timing, not a score
            e["told"] = [{k: v for k, v in t.items() if k != "frame"} for t in e.get("told", [])]
            eps.append(e)
        return {"suites": s["suites"], "episodes": sorted(eps, key=lambda e: e["name"])}

    assert strip(first) == strip(json.loads((tmp_path / "ray.json").read_text()))
