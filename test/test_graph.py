"""sdv-graph: the graph as separate processes, its params file shared with the launch
file, a clean stop by duration and by Ctrl-C."""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXE = os.path.join(os.path.dirname(sys.executable), "sdv-graph")
needs_exe = pytest.mark.skipif(not os.path.exists(EXE), reason="package not pip-installed in this environment")


def test_params_file_names_the_nodes_and_the_launch_file_reads_it():
    cfg = yaml.safe_load(open(os.path.join(ROOT, "config", "sdv.yaml")))
    assert {"town_sim", "segmenter", "instruction_encoder", "policy", "expert", "viewer"} <= set(cfg)
    assert all("ros__parameters" in v for v in cfg.values())
    src = open(os.path.join(ROOT, "launch", "sdv.launch.py")).read()
    tree = ast.parse(src)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    assert '"config", "sdv.yaml"' in src
    # the nodes and their parameters come from what sdv-graph builds its graph with
    assert "graph_nodes(" in src and "node_overrides(" in src and "executable=name" in src


def test_the_launch_file_takes_every_option_of_sdv_graph(monkeypatch):
    """launch/sdv.launch.py cannot run here (no launch / launch_ros wheels): what can be
    checked is that it declares an argument for every sdv-graph option."""
    import argparse

    from sdv_bench import graph

    tree = ast.parse(open(os.path.join(ROOT, "launch", "sdv.launch.py")).read())
    table = next(n.value for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "ARGUMENTS")
    declared = {ast.literal_eval(row)[0] for row in table.elts}

    class Parsed(Exception):
        pass

    def catch(self, args=None, namespace=None):
        raise Parsed(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", catch)
    with pytest.raises(Parsed) as got:
        graph.main([])
    options = {a.dest for a in got.value.args[0]._actions if a.option_strings and a.dest != "help"}
    options -= {"graph_png"}  # no launch equivalent: the ROS tools draw the graph
    assert options <= declared, f"sdv-graph options the launch file lacks: {sorted(options - declared)}"


def test_node_overrides_leave_the_params_file_alone_where_no_option_is_given():
    from sdv_bench.graph import graph_nodes, node_overrides

    assert all(v == {} for v in node_overrides().values())
    o = node_overrides(family="sparse", town_seed=1101, npcs=0, viewer_port=0, operator_public_key="/k/operator.pub")
    assert o["town_sim"] == {"town_family": "sparse", "town_seed": 1101, "npc_count": 0}
    assert o["viewer"] == {"port": 0} and o["instruction_encoder"] == {"operator_public_key": "/k/operator.pub"}
    assert graph_nodes("policy", viewer=True) == ("town_sim", "segmenter", "instruction_encoder", "policy", "viewer")


@needs_exe
def test_sdv_graph_starts_the_processes_prints_the_graph_and_stops_cleanly(tmp_path):
    from conftest import reserved_domain

    png = tmp_path / "graph.png"
    r = subprocess.run(
        [
            EXE,
            "--agent",
            "expert",
            "--duration",
            "6",
            "--domain",
            str(reserved_domain(9)),
            "--instruction",
            "turn left at the next junction",
            "--graph-png",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "/vehicle/control [sdv_interfaces/msg/VehicleControl]  expert -> town_sim" in out, out
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 300 and img.std() > 10  # the discovered graph, drawn
    assert "[instruction_encoder]" in out and "instruction: 'turn left at the next junction'" in out
    assert "Traceback" not in out and out.strip().endswith("sdv-graph: stopped")


def _expert_graph_up() -> tuple[subprocess.Popen, list[str]]:
    """sdv-graph --agent expert started, read until it printed the topic graph."""
    from conftest import reserved_domain

    p = subprocess.Popen(
        [EXE, "--agent", "expert", "--domain", str(reserved_domain(9))],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        lines.append(line)
        if line.startswith("topic graph"):
            break
    return p, lines


@needs_exe
def test_ctrl_c_stops_the_graph_with_exit_0_and_no_traceback():
    p, lines = _expert_graph_up()
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    rest, _ = p.communicate(timeout=30)
    out = "".join(lines) + rest
    assert p.returncode == 0, out
    assert "Traceback" not in out and "sdv-graph: stopped" in out


@needs_exe
def test_a_killed_sdv_graph_takes_its_nodes_with_it():
    """Found by fuzzing the CLIs: SIGKILL on sdv-graph left town_sim, segmenter and
    policy running, orphaned (they are in sessions of their own)."""
    from conftest import reserved_domain

    p = subprocess.Popen(
        [EXE, "--agent", "expert", "--domain", str(reserved_domain(9))],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not p.stdout.readline().startswith("topic graph"):
        pass
    children = [int(c) for c in open(f"/proc/{p.pid}/task/{p.pid}/children").read().split()]
    assert len(children) == 3, children
    p.kill()
    p.wait(timeout=10)
    end = time.monotonic() + 20
    alive = children
    while alive and time.monotonic() < end:
        time.sleep(0.2)
        alive = [
            c for c in children if os.path.exists(f"/proc/{c}") and open(f"/proc/{c}/stat").read().split(")")[1].split()[0] != "Z"
        ]
    for c in alive:
        os.kill(c, signal.SIGKILL)
    assert not alive, f"nodes left running after sdv-graph was killed: {alive}"


@needs_exe
def test_graph_bench_measures_the_loop_composed_and_as_processes(tmp_path):
    from conftest import reserved_domain

    exe = os.path.join(os.path.dirname(sys.executable), "sdv-graph-bench")
    r = subprocess.run(
        [
            exe,
            "--frames",
            "20",
            "--warmup",
            "5",
            "--domain",
            str(reserved_domain(14)),
            "--processes-domain",
            str(reserved_domain(3)),
            "--json",
            str(tmp_path / "g.json"),
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    res = json.loads((tmp_path / "g.json").read_text())
    # as processes, a loop whose policy and town_sim never matched (seen under load, cause
    # not found, docs/graph.md) is reported as stalled with no figures, never as figures
    kinds = ("composed",) if res["processes"]["stalled"] else ("composed", "processes")
    if res["processes"]["stalled"]:
        assert res["processes"]["frames"] == 0 and res["processes_hz"] is None
        assert all(v is None for v in res["processes"]["latency"].values())
        assert "reported as stalled" in r.stderr
    for k in kinds:
        # a figure, not a pass mark: with 5 warm-up frames a cold segmenter may still miss one
        assert res[k]["frames"] == 20 and res[f"{k}_hz"] > 0 and 0 <= res[k]["lockstep_timeouts"] <= 5
    assert res["composed"]["policy_missing_inputs"] == 0
    assert set(res["processes"]["rss_mb"]) == {"town_sim", "segmenter", "instruction_encoder", "policy"}
    for k in kinds:  # per-node figures
        lat = res[k]["latency"]
        assert set(lat) == {"segmenter", "policy", "town_sim"}
        # as processes the warm-up ends only once the probe has seen whole frames, so what
        # queued before it (CI: a backlog taken after t0 left 1 frame of 20) is not timed
        assert all(v is not None and v["frames"] >= 10 and 0 < v["mean_ms"] <= v["p95_ms"] for v in lat.values()), (k, lat)


@needs_exe
def test_graph_bench_reports_a_loop_that_never_ran_as_stalled_not_as_figures(monkeypatch, capsys):
    from conftest import reserved_domain

    from sdv_bench import graph_bench

    # no time at all for the warm-up: the probe has not spun once, so it has seen no frame
    # (0.2 s was not enough: while the instruction was being sent, frames queued for the
    # probe, and a fresh clone's first spins took 5 of them within 0.2 s)
    monkeypatch.setattr(graph_bench, "WARMUP_LIMIT_S", 0.0)
    res = graph_bench.processes(20, 5, reserved_domain(4), None)
    assert res["stalled"] is True and res["frames"] == 0 and res["hz"] is None
    assert res["latency"] == {"segmenter": None, "policy": None, "town_sim": None}
    assert "reported as stalled" in capsys.readouterr().err


def test_restart_backoff_and_giving_up():
    from sdv_bench.graph import MAX_RESTARTS, Restarts

    r = Restarts()
    assert [r.delay("segmenter", t) for t in range(MAX_RESTARTS)] == [1.0, 2.0, 4.0, 8.0, 16.0]
    assert r.delay("segmenter", MAX_RESTARTS) is None  # it cannot stay up
    assert r.delay("policy", 0.0) == 1.0  # per node
    assert Restarts(window_s=10.0).delay("x", 0.0) == 1.0
    late = Restarts(window_s=10.0)
    for t in (0.0, 1.0, 2.0):
        late.delay("x", t)
    assert late.delay("x", 100.0) == 1.0  # deaths long ago are forgotten


@needs_exe
def test_a_node_that_dies_is_restarted_and_the_graph_runs_on():
    p, lines = _expert_graph_up()
    try:
        import os

        # its own child only (another test's encoder may be running beside it)
        enc = subprocess.run(
            ["pgrep", "-P", str(p.pid), "-f", "instruction_encoder"], capture_output=True, text=True
        ).stdout.split()
        assert enc, "".join(lines)
        os.kill(int(enc[0]), signal.SIGKILL)  # one node dies
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("instruction_encoder restarted" in ln for ln in lines):
            lines.append(p.stdout.readline())
        assert any("instruction_encoder exited (-9); restarting it in 1 s" in ln for ln in lines), "".join(lines[-20:])
        while time.monotonic() < deadline and not any("instruction_encoder ready" in ln for ln in lines[-50:]):
            lines.append(p.stdout.readline())
        assert p.poll() is None  # the graph ran on
    finally:
        p.send_signal(signal.SIGINT)
        rest, _ = p.communicate(timeout=30)
    out = "".join(lines) + rest
    assert p.returncode == 0, out[-3000:]
    assert "sdv-graph: stopped" in out and "stopping the graph" not in out
